"""Bad input on the real bus: each kind is rejected with its reason counted, valid messages in between all
arrive, and the receiver keeps running."""

from __future__ import annotations

import json
import time

import msgpack
import numpy as np
import zenoh

from common import codec
from common.messages import AgentStatus, Detection, Measurement, Pose2D
from tests.conftest import stop
from tests.spine._bus import Collector, bus_session, start_probe, write_config


def valid(seq: int) -> bytes:
    return codec.encode(Measurement(agent="evil", seq=seq, t=time.time(), sensor=Pose2D(0.0, 0.0, 0.0),
                                    detections=[Detection("position", np.array([1.0, 2.0]), np.eye(2) * 0.1)]))


def with_changes(base_seq: int, **changes) -> bytes:
    d = msgpack.unpackb(valid(base_seq))
    for path, value in changes.items():
        node = d
        *parents, leaf = path.split("__")
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        node[leaf] = value
    return msgpack.packb(d, use_bin_type=True)


def bad_payloads() -> list[tuple[str, bytes]]:
    rng = np.random.default_rng(2026)
    good = valid(0)
    return [
        ("malformed", rng.bytes(300)),  # random bytes
        ("malformed", good[: len(good) // 2]),  # truncated msgpack
        ("wrong_type", with_changes(0, seq="seven")),
        ("wrong_type", with_changes(0, sensor__x_m="east")),
        ("non_finite", with_changes(0, detections__0__z=[float("nan"), 1.0])),
        ("not_spd", with_changes(0, detections__0__R=[[1.0, 0.0], [0.0, -1.0]])),
        ("not_spd", with_changes(0, detections__0__R=[[1.0, 2.0], [0.0, 1.0]])),
        ("bad_shape", with_changes(0, detections__0__R=[[1.0, 0.0, 0.0]])),
        ("time_out_of_range", with_changes(0, t=time.time() + 365 * 86400.0)),
        ("oversized", b"\x00" * (50 * 1024 * 1024)),
        ("schema_version", with_changes(0, v=99)),
        ("unknown_kind", with_changes(0, detections__0__kind="telepathy")),
        ("missing_field", msgpack.packb({"type": "Measurement", "v": 1, "agent": "evil"})),
    ]


def test_every_bad_payload_is_counted_by_reason_and_good_ones_all_arrive(router, tmp_path):
    out = tmp_path / "rx.jsonl"
    cfg = write_config(tmp_path / "rx.yaml", "rx", router.bus(), status_period_s=0.2)
    bad = bad_payloads()  # before the receiver starts, so a failure here leaves no process behind
    rx = start_probe(cfg, "receive", "--out", str(out))
    try:
        with bus_session(router) as s:
            status = Collector(s, "dps/test/status/rx")
            # BLOCK: the sender waits instead of dropping what follows the 50 MB payload in its own queue
            pub = s.declare_publisher("dps/test/meas/evil", congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(1.0)  # let the route to the receiver settle
            seq = 0
            for _, payload in bad:
                seq += 1
                pub.put(valid(seq))
                pub.put(payload)
            seq += 1
            pub.put(valid(seq))
            expected: dict[str, int] = {}
            for reason, _ in bad:
                expected[reason] = expected.get(reason, 0) + 1
            _, st = status.wait_for(
                lambda m: isinstance(m, AgentStatus) and sum(m.rejected.values()) >= len(bad), timeout_s=30)
            assert st.rejected == expected
            assert rx.poll() is None, "the receiver died"
        got = sorted(json.loads(line)["seq"] for line in out.read_text().splitlines())
        assert got == list(range(1, seq + 1)), "a valid message was lost among the bad ones"
    finally:
        stop(rx)
