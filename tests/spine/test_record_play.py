"""``dps record`` and ``dps play`` (MCAP): a simulated run recorded from a real router by a real recorder process,
opened with the official ``mcap`` reader (every channel typed, images as foxglove.CompressedImage, undecodable
samples counted and not written), played into a fresh fusion server that gives the same tracks; the
simulator's ``--record`` MCAP replays offline exactly like its JSON Lines; the writer's rolling, retention and
bounds."""

from __future__ import annotations

import base64
import json
import re
import subprocess
import sys
import time
from collections import Counter

import cv2
import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from common import codec
from common.messages import (AgentStatus, AudioChunk, ClockState, Detection, Event, GroundTruth, Image, Measurement,
                             MESSAGE_TYPES, Pose2D, RobotCommand, RobotReply, ScenarioStart, Track, TruthObject)
from common.recording import schemas as S
from common.recording.mcap_reader import read_recording
from common.recording.mcap_writer import McapRecorder
from tests.conftest import child_env, spawn, stop
from tests.spine._bus import Collector, bus_session

SITE = "simtest"
SITE_ROOT = f"dps/{SITE}"


# ----------------------------------------------------------------------------------------------- helpers
def _errors(v, s: dict, path: str = "$") -> list[str]:
    """Where value ``v`` breaks JSON schema ``s`` (the keywords our schemas use), as a list of paths."""
    if "anyOf" in s:
        return [] if any(not _errors(v, x, path) for x in s["anyOf"]) else [f"{path}: matches no anyOf branch"]
    if "const" in s and v != s["const"]:
        return [f"{path}: {v!r} != const {s['const']!r}"]
    t = s.get("type")
    simple = {"number": lambda x: isinstance(x, (int, float)) and not isinstance(x, bool),
              "integer": lambda x: isinstance(x, int) and not isinstance(x, bool),
              "string": lambda x: isinstance(x, str), "boolean": lambda x: isinstance(x, bool),
              "null": lambda x: x is None}
    if t in simple:
        return [] if simple[t](v) else [f"{path}: {v!r} is not {t}"]
    if t == "array":
        if not isinstance(v, list):
            return [f"{path}: not an array"]
        return [e for i, x in enumerate(v) for e in _errors(x, s.get("items", {}), f"{path}[{i}]")]
    if t == "object":
        if not isinstance(v, dict):
            return [f"{path}: not an object"]
        errs = [f"{path}.{k}: required" for k in s.get("required", []) if k not in v]
        props = s.get("properties", {})
        extra = s.get("additionalProperties", True)
        for k, x in v.items():
            if k in props:
                errs += _errors(x, props[k], f"{path}.{k}")
            elif extra is False:
                errs.append(f"{path}.{k}: not in the schema")
            elif isinstance(extra, dict):
                errs += _errors(x, extra, f"{path}.{k}")
        return errs
    return []


def _jpeg() -> bytes:
    img = np.zeros((24, 32, 3), np.uint8)
    img[:, 16:] = (0, 0, 255)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def _one_of_each(t: float) -> list:
    """One message of every DPS type (what a site publishes), with the key it goes on."""
    jpeg = _jpeg()
    return [
        (f"{SITE_ROOT}/meas/cam9", Measurement(agent="cam9", seq=1, t=t, sensor=Pose2D(1.0, 2.0, 0.5),
                                                detections=[Detection("bearing", np.array([0.3]), np.eye(1) * 0.01)],
                                                sensor_cov=np.eye(3) * 0.1)),
        (f"{SITE_ROOT}/tracks", Track(id=7, t=t, x=np.array([1.0, 2.0, 0.1, 0.0]), P=np.eye(4) * 0.2,
                                      status="confirmed", sources=["cam9"], entity=None)),
        (f"{SITE_ROOT}/status/cam9", AgentStatus(agent="cam9", role="vision", t=t,
                                                 clock=ClockState(synced=True, offset_s=0.001, delay_s=0.002))),
        (f"{SITE_ROOT}/events", Event(t=t, kind="track_confirmed", track_id=7, text="track 7 confirmed")),
        (f"{SITE_ROOT}/robot/rob1/cmd", RobotCommand(request_id="r1", sender="guard1", t=t, action="goto_track",
                                                     args={"track_id": 7})),
        (f"{SITE_ROOT}/robot/rob1/reply", RobotReply(request_id="r1", t=t, state="accepted", robot="rob1")),
        (f"{SITE_ROOT}/truth", GroundTruth(t=t, objects=[TruthObject("p1", "person", 1.0, 2.0)], source="x")),
        (f"{SITE_ROOT}/image/cam9", Image(agent="cam9", t=t, kind="thumbnail", jpeg=jpeg, width=32, height=24)),
        (f"{SITE_ROOT}/audio/array9", AudioChunk(agent="array9", t=t, track_id=7, rate_hz=16000,
                                                 pcm=np.arange(160, dtype="<i2").tobytes())),
        (f"{SITE_ROOT}/sim/start", ScenarioStart(t=t, scenario="x", seed=1, t0_unix=t + 1.0)),
    ]


def _short_scenario(tmp_path):
    from agents.sim.scenario import load_scenario

    sc = load_scenario("one_intruder").model_dump()
    sc.update(name="short_walk", duration_s=3.0, site=SITE)
    sc["intruders"][0]["start_s"] = 0.0
    f = tmp_path / "short_walk.yaml"
    f.write_text(yaml.safe_dump(sc))
    return f


def _fusion(router, tmp_path, agent_id: str) -> subprocess.Popen:
    cfg = tmp_path / f"{agent_id}.yaml"
    cfg.write_text(yaml.safe_dump({"agent_id": agent_id, "site": SITE, "bus": router.bus(), "status_period_s": 0.3}))
    return spawn(["-m", "common.cli", "fusion", "run", "--config", str(cfg)], stdout=subprocess.DEVNULL,
                 stderr=subprocess.DEVNULL)


def _ready(collector: Collector, agent: str, timeout_s: float = 30.0) -> None:
    collector.wait_for(lambda m: isinstance(m, AgentStatus) and m.agent == agent and m.state == "ready", timeout_s)


def _states(tracks: list) -> dict:
    """Track id (renumbered by first appearance) -> {update time: (x, P)} of every tentative/confirmed state."""
    ids: dict[int, int] = {}
    out: dict[int, dict[float, tuple]] = {}
    for tr in tracks:
        if tr.status not in ("tentative", "confirmed"):
            continue
        k = ids.setdefault(tr.id, len(ids))
        out.setdefault(k, {})[tr.t] = (tr.x, tr.P)
    return out


# ----------------------------------------------------------------------------------------------- end to end
def test_record_a_sim_run_then_play_it_into_a_fresh_fusion_server(router, tmp_path):
    rec_dir, sim_rec = tmp_path / "rec", tmp_path / "simrec"
    scen = _short_scenario(tmp_path)
    session = bus_session(router)
    procs: list[subprocess.Popen] = []
    try:
        status = Collector(session, f"{SITE_ROOT}/status/*")
        fusion1 = _fusion(router, tmp_path, "fusion1")
        procs.append(fusion1)
        recorder = spawn(["-m", "common.cli", "record", "--site", SITE, "--connect", router.endpoint, "--insecure",
                          "--out", str(rec_dir), "--progress-s", "1"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(recorder)
        _ready(status, "recorder")
        _ready(status, "fusion1")
        # every other kind of message a site publishes, and samples that are no message at all
        t = time.time()
        extra = _one_of_each(t)
        for key, msg in extra:
            if key.endswith(("/meas/cam9", "/tracks")):
                continue  # (these two would enter the fusion server's tracks; the run itself brings them)
            session.put(key, codec.encode(msg))
        session.put(f"{SITE_ROOT}/image/junk", b"\x00not msgpack")
        bad = codec.to_dict(extra[0][1])
        bad["t"] = float("nan")
        import msgpack

        session.put(f"{SITE_ROOT}/meas/junk", msgpack.packb(bad, use_bin_type=True))
        sim = spawn(["-m", "common.cli", "sim", "--scenario", str(scen), "--seed", "3", "--connect", router.endpoint,
                     "--exit-at-end", "--agents", "acoustic", "--agent-module", "acoustic=tests.sim.sim_probe_agent",
                     "--workdir", str(tmp_path / "work"), "--record", str(sim_rec)],
                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(sim)
        sim_out, _ = sim.communicate(timeout=90)
        assert sim.returncode == 0, sim_out
        time.sleep(0.5)  # (the last tracks reach the recorder)
        assert stop(recorder) == 0
        rec_out = recorder.stdout.read()
        assert stop(fusion1) == 0
    finally:
        for p in procs:
            stop(p)
    assert re.search(r"recorded \d+ messages", rec_out), rec_out
    files = sorted(rec_dir.glob("dps-*.mcap"))
    assert len(files) == 1, (files, rec_out)

    # -- the file, through the official reader: every channel typed, every message conforming to its schema
    with open(files[0], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        channels = {ch.topic: ch for ch in summary.channels.values()}
        schema_of = {}
        for topic, ch in channels.items():
            assert ch.schema_id != 0 and ch.schema_id in summary.schemas, topic
            sc = summary.schemas[ch.schema_id]
            assert sc.encoding == "jsonschema" and ch.message_encoding == "json", topic
            schema_of[topic] = (sc.name, json.loads(sc.data))
        bad_msgs, images = [], []
        for sc, ch, msg in reader.iter_messages():
            doc = json.loads(msg.data)
            bad_msgs += [f"{ch.topic}: {e}" for e in _errors(doc, schema_of[ch.topic][1])]
            if sc.name == S.FOXGLOVE_COMPRESSED_IMAGE:
                images.append(doc)
        assert not bad_msgs, bad_msgs[:10]
    names = {topic: name for topic, (name, _) in schema_of.items()}
    for key, msg in extra:
        if not key.endswith(("/meas/cam9", "/tracks")):
            assert names[key] == f"dps.{type(msg).TYPE}", (key, names)
    assert names[f"{SITE_ROOT}/meas/array1"] == "dps.Measurement"
    assert names[f"{SITE_ROOT}/tracks"] == "dps.Track"
    assert names[f"{SITE_ROOT}/tracks/scene"] == "foxglove.SceneUpdate"
    assert names[f"{SITE_ROOT}/image/cam9/compressed"] == "foxglove.CompressedImage"
    assert names[f"{SITE_ROOT}/status/recorder"] == "dps.AgentStatus"
    assert len(images) == 1 and images[0]["format"] == "jpeg"
    assert base64.b64decode(images[0]["data"]) == _jpeg()  # the JPEG itself, decodable as an image
    assert cv2.imdecode(np.frombuffer(base64.b64decode(images[0]["data"]), np.uint8), cv2.IMREAD_COLOR).shape == \
        (24, 32, 3)
    # undecodable samples: counted by reason, never written
    assert f"{SITE_ROOT}/image/junk" not in channels and f"{SITE_ROOT}/meas/junk" not in channels
    rejected = json.loads(meta["dps.recorder"]["rejected"])
    assert rejected.get("malformed", 0) >= 1 and rejected.get("non_finite", 0) >= 1, rejected
    print("\nrecorded channels:\n" + "\n".join(f"  {t:40s} {n}" for t, n in sorted(names.items())))

    # -- log time = arrival, publish time = the message's own t
    counts: Counter = Counter()
    recorded = list(read_recording(files[0], counts))
    assert not counts, counts
    meas = [r for r in recorded if isinstance(r.msg, Measurement) and r.msg.agent == "array1"]
    assert len(meas) >= 10
    for r in meas:
        assert r.publish_time_ns == round(r.msg.t * 1e9)
        assert 0 <= r.log_time_ns - r.publish_time_ns < 2e9  # arrived after capture, on one machine's clock
    rec_tracks = [r.msg for r in recorded if isinstance(r.msg, Track)]
    want = _states(rec_tracks)
    assert want and any(tr.status == "confirmed" for tr in rec_tracks), rec_tracks[:3]

    # -- play the measurements into a fresh fusion server: the same tracks
    session = bus_session(router)
    procs = []
    try:
        status = Collector(session, f"{SITE_ROOT}/status/*")
        tracks = Collector(session, f"{SITE_ROOT}/tracks")
        fusion2 = _fusion(router, tmp_path, "fusion2")
        procs.append(fusion2)
        _ready(status, "fusion2")
        play = spawn(["-m", "common.cli", "play", str(files[0]), "--connect", router.endpoint, "--insecure",
                      "--key-prefix", f"{SITE_ROOT}/meas/", "--restamp", "--progress-s", "0.5"],
                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(play)
        t_play = time.monotonic()
        play_out, _ = play.communicate(timeout=60)
        play_s = time.monotonic() - t_play
        assert play.returncode == 0, play_out
        time.sleep(0.5)
    finally:
        session.close()
        for p in procs:
            stop(p)
    shift = float(re.search(r"shifted by ([+-][0-9.]+) s", play_out).group(1))
    n_played = int(re.search(r"played (\d+) messages", play_out.splitlines()[-1]).group(1))
    assert n_played == len([r for r in recorded if r.topic.startswith(f"{SITE_ROOT}/meas/")]), play_out
    assert re.search(rf"^played \d+/{n_played} messages", play_out, re.M), play_out  # progress lines
    span_s = (meas[-1].log_time_ns - meas[0].log_time_ns) / 1e9
    assert play_s >= span_s  # 1x: relative timing kept (never faster than recorded)
    got = _states([tr for tr in tracks.messages() if isinstance(tr, Track)])
    got = {k: {t - shift: s for t, s in v.items()} for k, v in got.items()}
    assert set(got) == set(want), (sorted(got), sorted(want))
    for k in want:
        assert set(got[k]) == set(want[k]), k  # the same update times (shifted exactly: Restamp)
        for t_upd, (x, P) in want[k].items():
            # the fusion server is exact under any arrival order within its window (tests/fusion/test_fusion_oosm:
            # 1e-9); the replay feeds it the same measurements with the same time differences
            np.testing.assert_allclose(got[k][t_upd][0], x, rtol=0, atol=1e-9)
            np.testing.assert_allclose(got[k][t_upd][1], P, rtol=0, atol=1e-9)

    # -- the simulator's own --record: MCAP beside JSON Lines, and dps fusion replay reads both the same
    from fusion_server.replay import replay_file

    assert (sim_rec / "recording.mcap").exists() and (sim_rec / "measurements.jsonl").exists()
    s_jsonl = replay_file(sim_rec / "measurements.jsonl", tmp_path / "a.jsonl")
    s_mcap = replay_file(sim_rec / "recording.mcap", tmp_path / "b.jsonl")
    assert s_jsonl == s_mcap and s_mcap["measurements_accepted"] >= 10, (s_jsonl, s_mcap)
    assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes() != b""


# ----------------------------------------------------------------------------------------------- the writer
def test_every_message_type_has_a_schema_its_messages_conform_to():
    t = time.time()
    samples = _one_of_each(t)
    assert {type(m).TYPE for _, m in samples} == set(MESSAGE_TYPES) == set(S.MESSAGE_SCHEMAS)
    for _, msg in samples:
        doc = codec.to_dict(msg, json_mode=True)
        assert _errors(doc, S.MESSAGE_SCHEMAS[type(msg).TYPE]) == [], type(msg).TYPE
        broken = dict(doc, t="yesterday")
        assert _errors(broken, S.MESSAGE_SCHEMAS[type(msg).TYPE]), type(msg).TYPE  # the check can fail
    tr = samples[1][1]
    assert _errors(S.track_view(tr), S.FOXGLOVE_SCHEMAS[S.FOXGLOVE_SCENE_UPDATE]) == []
    ent = S.track_view(tr)["entities"][0]
    assert ent["frame_id"] == "site" and ent["spheres"][0]["pose"]["position"] == {"x": 1.0, "y": 2.0, "z": 0.0}
    assert ent["spheres"][0]["size"]["x"] == pytest.approx(2 * np.sqrt(0.2))
    gone = S.track_view(Track(id=7, t=t, x=tr.x, P=tr.P, status="deleted"))
    assert gone["deletions"] == [{"timestamp": S.foxglove_time(t), "type": 0, "id": "track-7"}]


def _meas(k: int, t0: float) -> Measurement:
    rng = np.random.default_rng(k)
    return Measurement(agent="cam1", seq=k, t=t0 + 0.01 * k, sensor=Pose2D(0, 0, 0),
                       detections=[Detection("position", rng.normal(0, 1, 2), np.eye(2))],
                       attrs={"pad": rng.bytes(600).hex()})  # (incompressible: sizes grow as written)


def test_files_roll_by_size_and_retention_keeps_the_newest(tmp_path):
    t0 = time.time()
    rec = McapRecorder(tmp_path, prefix="site", split_bytes=64 * 1024, keep_files=3)
    for k in range(1000):
        assert rec.put("dps/x/meas/cam1", _meas(k, t0))
    rec.close()
    left = sorted(tmp_path.glob("site-*.mcap"))
    assert len(rec.files) >= 8 and len(left) == 3 and left == rec.files[-3:]
    assert rec.deleted == rec.files[:-3]
    seqs = [r.msg.seq for f in left for r in read_recording(f)]
    assert seqs == list(range(seqs[0], 1000))  # the newest messages, every one of them, in order
    for f in left[:-1]:
        assert f.stat().st_size < 64 * 1024 + 64 * 1024 // 8 + 4096  # at most one chunk over the split size


def test_retention_by_total_size_and_split_by_duration(tmp_path):
    t0 = time.time()
    rec = McapRecorder(tmp_path / "a", split_bytes=32 * 1024, retention_bytes=100 * 1024)
    for k in range(800):
        rec.put("dps/x/meas/cam1", _meas(k, t0))
    rec.close()
    left = list((tmp_path / "a").glob("*.mcap"))
    assert len(rec.deleted) >= 5 and sum(f.stat().st_size for f in left) <= 100 * 1024 + 32 * 1024
    rec = McapRecorder(tmp_path / "b", split_s=0.15)
    for k in range(30):
        rec.put("dps/x/meas/cam1", _meas(k, t0))
        time.sleep(0.02)
    rec.close()
    assert 3 <= len(rec.files) <= 6, rec.files  # 0.6 s in files of 0.15 s
    assert [r.msg.seq for f in rec.files for r in read_recording(f)] == list(range(30))


def test_bounded_queue_drops_and_counts_and_a_cut_file_reads_to_the_cut(tmp_path):
    rec = McapRecorder(tmp_path, name="small.mcap", queue_max_bytes=10)
    assert not rec.put("dps/x/meas/cam1", _meas(0, time.time()))  # larger than the whole queue
    rec.close()
    assert rec.stats()["dropped_queue_full"] == 1
    rec = McapRecorder(tmp_path, name="cut.mcap", chunk_bytes=16 * 1024)
    for k in range(200):
        rec.put("dps/x/meas/cam1", _meas(k, time.time()))
    rec.close()
    data = (tmp_path / "cut.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])  # killed mid-file: no summary, half a chunk
    counts: Counter = Counter()
    seqs = [r.msg.seq for r in read_recording(tmp_path / "cut.mcap", counts)]
    assert counts["truncated"] == 1 and 0 < len(seqs) < 200 and seqs == list(range(len(seqs)))


def test_play_refuses_a_file_that_is_not_mcap(tmp_path):
    f = tmp_path / "m.jsonl"
    f.write_text("{}\n")
    r = subprocess.run([sys.executable, "-m", "common.cli", "play", str(f)], capture_output=True, text=True,
                       env=child_env(), timeout=60)
    assert r.returncode == 2 and "not an MCAP file" in r.stderr, r.stderr


def test_record_and_play_on_a_secured_bus(tmp_path):
    """With the site PKI: the recorder joins the TLS router with its own certificate (role recorder) and gets the
    images other readers are denied; the player (role player) republishes them to the monitor."""
    from common import acl, pki
    from common.bus import BusConfig, open_session
    from tests.conftest import free_port, wait_tcp, wait_until

    d = tmp_path / "pki"
    pki.init(d)
    for name, roles in {"router": ["router"], "cam1": ["vision"], "recorder": ["recorder"], "player": ["player"],
                        "monitor": ["monitor"]}.items():
        pki.issue(d, name, roles, known_roles=set(acl.ROLES))
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = spawn(["-m", "common.cli", "router", "--pki", str(d), "--site", SITE, "--listen", endpoint],
                   stdout=subprocess.DEVNULL)
    procs = [router]
    try:
        wait_tcp(port)
        cam = open_session(BusConfig(**pki.client_bus(d, "cam1", endpoint)))
        rec_dir = tmp_path / "rec"
        recorder = spawn(["-m", "common.cli", "record", "--pki", str(d), "--connect", endpoint, "--site", SITE,
                          "--out", str(rec_dir)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(recorder)
        wait_until(lambda: list(rec_dir.glob("*.mcap")), 30, "the recorder's first file (its own status)")
        time.sleep(1.0)  # (its subscriptions reach the router)
        t = time.time()
        sent = [(k.replace("cam9", "cam1"), m) for k, m in _one_of_each(t) if k.endswith(("/meas/cam9", "/image/cam9"))]
        for key, msg in sent:
            msg.agent = "cam1"
            cam.put(key, codec.encode(msg))
        time.sleep(1.0)
        assert stop(recorder) == 0
        out = recorder.stdout.read()
        (f,) = sorted(rec_dir.glob("*.mcap"))
        got = {r.topic: r.msg for r in read_recording(f)}
        for key, msg in sent:
            assert key in got and type(got[key]) is type(msg), (key, sorted(got), out[-2000:])
        assert got[f"{SITE_ROOT}/image/cam1"].jpeg == _jpeg()
        monitor = open_session(BusConfig(**pki.client_bus(d, "monitor", endpoint)))
        inbox = Collector(monitor, f"{SITE_ROOT}/meas/*")  # (the router refuses a subscription wider than the
        images = Collector(monitor, f"{SITE_ROOT}/image/*")  # role's grants, such as dps/<site>/**)
        time.sleep(1.0)
        play = spawn(["-m", "common.cli", "play", str(f), "--pki", str(d), "--connect", endpoint, "--restamp",
                      "--key-prefix", f"{SITE_ROOT}/meas/", "--key-prefix", f"{SITE_ROOT}/image/"],
                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(play)
        play_out, _ = play.communicate(timeout=60)
        assert play.returncode == 0, play_out
        wait_until(lambda: inbox.messages() and images.messages(), 10, "the replayed messages")
        assert isinstance(inbox.messages()[0], Measurement), play_out
        img = images.messages()[0]
        assert img.jpeg == _jpeg() and abs(img.t - time.time()) < 10  # restamped to now
        cam.close()
        monitor.close()
    finally:
        for p in procs:
            stop(p)
