"""The codec: every message type survives msgpack and JSON Lines unchanged; bad input is refused by reason."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from common import codec
from common import messages as m

T = 1_800_000_000.0


def spd(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def samples(rng: np.random.Generator) -> list:
    return [
        m.Measurement(agent="cam0", seq=3, t=T, sensor=m.Pose2D(1.0, -2.0, 0.25),
                      detections=[m.Detection("position", rng.normal(size=2), spd(rng, 2),
                                              {"colours": [[1, 2, 3], [4, 5, 6], [7, 8, 9]]}),
                                  m.Detection("bearing", np.array([0.5]), np.array([[0.01]]), entity=None),
                                  m.Detection("relpos", rng.normal(size=2), spd(rng, 2), entity="robot")],
                      attrs={"frame": 12}, sensor_cov=spd(rng, 3)),
        m.Track(id=4, t=T, x=rng.normal(size=4), P=spd(rng, 4), status="confirmed", sources=["cam0", "mic0"],
                attrs={"speaker": "alice", "speaker_score": -41.5}),
        m.AgentStatus(agent="mic0", role="acoustic", t=T, clock=m.ClockState(True, -0.25, 0.001, "127.0.0.1:123", T),
                      rates_hz={"pub:Measurement": 10.0}, counters={"frames": 100}, rejected={"not_spd": 2},
                      extra={"latency_ms": {"p50": 1.5}}, state="degraded", reason="array1 is 4 s behind"),
        m.Event(t=T, kind="track_started", track_id=4, text="track 4 started", attrs={"x_m": 1.0}),
        m.RobotCommand(request_id="r-1", sender="operator", t=T, action="goto_track", args={"track_id": 4}),
        m.RobotReply(request_id="r-1", t=T, state="running", detail="on the way", progress=0.5, robot="robot"),
        m.GroundTruth(t=T, objects=[m.TruthObject("p1", "person", 1.0, 2.0, 0.5, -0.5, {"colours": [[9, 9, 9]]})]),
        m.Image(agent="robot", t=T, kind="closeup", jpeg=bytes(range(256)), width=16, height=16,
                attrs={"match_score": 0.9}),
        m.AudioChunk(agent="mic0", t=T, track_id=4, rate_hz=16000, pcm=b"\x01\x00" * 64),
        m.ScenarioStart(t=T, scenario="one_intruder", seed=3, t0_unix=T + 1.5, speed=2.0, source="sim"),
    ]


def equal(a, b) -> bool:
    da, db = codec.to_dict(a, json_mode=True), codec.to_dict(b, json_mode=True)
    return da == db


def test_every_message_type_round_trips_through_msgpack_and_json_lines():
    rng = np.random.default_rng(11)
    msgs = samples(rng)
    assert {type(x).TYPE for x in msgs} == set(m.MESSAGE_TYPES)
    for msg in msgs:
        back = codec.decode(codec.encode(msg), type(msg), now=T)
        assert equal(msg, back), type(msg)
        line = codec.to_json_line(msg)
        assert "\n" not in line
        assert equal(msg, codec.from_json_line(line, type(msg)))
        # JSON and msgpack carry the same field names
        assert set(msgpack.unpackb(codec.encode(msg))) == set(codec.to_dict(msg, json_mode=True))


def test_arrays_come_back_as_float64_numpy_with_exact_values():
    rng = np.random.default_rng(5)
    meas = samples(rng)[0]
    back = codec.decode(codec.encode(meas), now=T)
    for d0, d1 in zip(meas.detections, back.detections):
        assert d1.z.dtype == np.float64 and np.array_equal(d0.z, d1.z)
        assert np.array_equal(d0.R, d1.R)


def test_jsonl_file_round_trip_and_bad_line_named(tmp_path):
    msgs = samples(np.random.default_rng(1))
    path = tmp_path / "all.jsonl"
    assert codec.write_jsonl(path, msgs) == len(msgs)
    assert all(equal(a, b) for a, b in zip(msgs, codec.read_jsonl(path)))
    with open(path, "a") as fh:
        fh.write('{"type": "Track", "v": 1, "id": 1}\n')
    with pytest.raises(codec.MessageError) as e:
        list(codec.read_jsonl(path))
    assert e.value.reason == "missing_field" and f"all.jsonl:{len(msgs) + 1}" in str(e.value)


@pytest.mark.parametrize(
    "mutate, reason, field",
    [
        (lambda d: d.update(v=2), "schema_version", "v"),
        (lambda d: d.update(type="Telegram"), "unknown_type", "type"),
        (lambda d: d.update(extra=1), "unknown_field", "extra"),
        (lambda d: d.pop("t"), "missing_field", "t"),
        (lambda d: d.update(t="noon"), "wrong_type", "t"),
        (lambda d: d.update(t=math.inf), "non_finite", "t"),
        (lambda d: d.update(seq=True), "wrong_type", "seq"),
        (lambda d: d["detections"][0].update(z=[1.0]), "bad_shape", "detections[0].z"),
        (lambda d: d["detections"][0].update(R=[[1.0, 0.5], [0.4, 1.0]]), "not_spd", "detections[0].R"),
        (lambda d: d["detections"][0].update(R=[[0.0, 0.0], [0.0, 0.0]]), "not_spd", "detections[0].R"),
        (lambda d: d["detections"][1].update(z=[4.0]), "bad_value", "detections[1].z"),
        (lambda d: d["detections"][0].update(kind="smell"), "unknown_kind", "detections[0].kind"),
        (lambda d: d["attrs"].update(energy=math.nan), "non_finite", "attrs.energy"),
        (lambda d: d.update(sensor_cov=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "not_spd", "sensor_cov"),
        (lambda d: d["sensor"].update(x_m=None), "wrong_type", "sensor.x_m"),
    ],
)
def test_measurement_rejections_name_reason_and_field(mutate, reason, field):
    d = codec.to_dict(samples(np.random.default_rng(2))[0])
    mutate(d)
    with pytest.raises(codec.MessageError) as e:
        codec.from_dict(d, now=T)
    assert (e.value.reason, e.value.field) == (reason, field), str(e.value)
    assert e.value.reason in codec.REASONS


def test_limits_time_skew_size_and_expected_type():
    msg = samples(np.random.default_rng(3))[1]
    data = codec.encode(msg)
    with pytest.raises(codec.MessageError, match="time_out_of_range"):
        codec.decode(data, now=T + 3600)
    assert codec.decode(data, limits=codec.FILE_LIMITS, now=T + 1e9).id == 4  # files: no time check
    with pytest.raises(codec.MessageError, match="oversized"):
        codec.decode(data, limits=codec.Limits(max_payload_bytes=len(data) - 1), now=T)
    with pytest.raises(codec.MessageError, match="unexpected_type"):
        codec.decode(data, m.Measurement, now=T)
    for junk in (b"", b"\xc1", b"\x92\x01", msgpack.packb([1, 2]), msgpack.packb({1: 2})):
        with pytest.raises(codec.MessageError) as e:
            codec.decode(junk, now=T)
        assert e.value.reason == "malformed"


@pytest.mark.parametrize(
    "index, mutate, field",
    [
        (2, lambda d: d.update(state="sleepy"), "state"),  # AgentStatus
        (9, lambda d: d.update(speed=0.0), "speed"),  # ScenarioStart
        (9, lambda d: d.update(speed=1e9), "speed"),
    ],
)
def test_status_state_and_scenario_start_refuse_values_outside_their_set(index, mutate, field):
    d = codec.to_dict(samples(np.random.default_rng(4))[index])
    mutate(d)
    with pytest.raises(codec.MessageError) as e:
        codec.from_dict(d, now=T)
    assert (e.value.reason, e.value.field) == ("bad_value", field), str(e.value)
