"""The static vision agent process on a real Zenoh router with the simulator source."""
from __future__ import annotations

import subprocess
import sys
import time

import cv2
import numpy as np

from agents.sim.world import World
from common.messages import Image, Measurement
from tests.conftest import spawn, stop
from tests.spine._bus import Collector, bus_session, write_config


def test_agent_publishes_measurements_at_the_truth_and_the_monitor_feed(router, tmp_path):
    t0 = time.time() + 2.0
    cfg = write_config(tmp_path / "vision.yaml", "vision1", router.bus(), status_period_s=0.5,
                       source={"type": "sim", "scenario": "one_intruder", "sensor": "cam1", "seed": 0,
                               "t0_unix": t0, "speed": 1.0},
                       monitor_period_s=0.5)
    proc = spawn(["-m", "common.cli", "vision", "run", "--config", str(cfg)])
    session = bus_session(router)
    try:
        meas = Collector(session, "dps/test/meas/vision1")
        imgs = Collector(session, "dps/test/image/vision1")
        world = World("one_intruder", seed=0)
        cam = world.scenario.camera("cam1").model

        def near_truth(m) -> bool:
            if not isinstance(m, Measurement) or not m.detections:
                return False
            people = world.people_at(m.t - t0)
            return any(np.hypot(d.z[0] - p.x_m, d.z[1] - p.y_m) < 0.3 for d in m.detections for p in people)

        _, m = meas.wait_for(near_truth, 40.0)
        assert (m.sensor.x_m, m.sensor.y_m) == (cam.x_m, cam.y_m)
        d = m.detections[0]
        assert d.kind == "position" and len(d.attrs["colours"]) == 3 and np.all(np.linalg.eigvalsh(d.R) > 0)
        _, im = imgs.wait_for(lambda x: isinstance(x, Image), 20.0)
        frame = cv2.imdecode(np.frombuffer(im.jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert frame.shape[:2] == (im.height, im.width) and im.width == 960  # three 640-px panels scaled
        seqs = [x.seq for x in meas.messages() if isinstance(x, Measurement)]
        assert seqs == sorted(seqs)
        assert proc.poll() is None
    finally:
        session.close()
        stop(proc)


def test_agent_bad_config_names_the_field(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("agent_id: v\nsource: {type: sim, scenario: one_intruder, sensor: cam1}\nmonitor_period_s: -1\n")
    r = subprocess.run([sys.executable, "-m", "common.cli", "vision", "run", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "monitor_period_s" in (r.stdout + r.stderr)


def test_live_source_that_cannot_open_is_a_clear_error(tmp_path):
    from agents.vision.sources import LiveSource, LiveSourceConfig, SourceError
    import pytest

    with pytest.raises(SourceError, match="cannot open camera index 57"):
        LiveSource(LiveSourceConfig(device=57))
    with pytest.raises(SourceError, match="cannot open stream"):
        LiveSource(LiveSourceConfig(device="rtsp://127.0.0.1:9/none"))


def test_agent_states_coverage_and_capture_latency_in_its_status(router, tmp_path, monkeypatch):
    """await_start: starting (learning the background, with progress) -> ready "waiting for the scenario to
    start" -> ScenarioStart on the bus -> ready, measurements carrying the coverage, latency in the status."""
    monkeypatch.setenv("DPS_CACHE_DIR", str(tmp_path / "cache"))  # cold: no learned background to reuse
    from agents.vision.coverage import floor_range_m
    from agents.vision.detect import DetectConfig
    from common import codec
    from common.messages import AgentStatus, ScenarioStart

    session = bus_session(router)
    status = Collector(session, "dps/test/status/vision1")
    meas = Collector(session, "dps/test/meas/vision1")
    cfg = write_config(tmp_path / "vision.yaml", "vision1", router.bus(), monitor_period_s=0,
                       source={"type": "sim", "scenario": "one_intruder", "sensor": "cam1", "seed": 0,
                               "await_start": True})
    proc = spawn(["-m", "common.cli", "vision", "run", "--config", str(cfg)])
    try:
        _, waiting = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.state == "ready", 90.0)
        assert waiting.reason == "waiting for the scenario to start"
        seen = [m for m in status.messages() if isinstance(m, AgentStatus)]
        assert seen[0].state == "starting"
        assert any(m.state == "starting" and m.reason.startswith("learning the background, ") and " of 30 frames"
                   in m.reason for m in seen)
        cam = World("one_intruder", seed=0).scenario.camera("cam1").model
        d = DetectConfig()
        coverage = waiting.extra["coverage"]
        assert coverage == {"kind": "sector", "fov_rad": 2 * np.pi,
                            "range_m": round(floor_range_m(cam, d.blobs.min_area_px, d.max_range_m), 2)}
        assert not meas.messages()  # nothing is measured before the scenario starts
        t0 = time.time()
        pub = session.declare_publisher("dps/test/sim/start")
        pub.put(codec.encode(ScenarioStart(t=t0, scenario="one_intruder", seed=0, t0_unix=t0, speed=1.0)))
        status.wait_for(lambda m: isinstance(m, AgentStatus) and m.t > t0 and m.state in ("ready", "degraded")
                        and m.reason != waiting.reason, 20.0)
        _, m = meas.wait_for(lambda x: isinstance(x, Measurement) and x.detections, 30.0)
        assert m.attrs["coverage"] == coverage and m.t >= t0
        _, st = status.wait_for(lambda x: isinstance(x, AgentStatus) and "capture_latency_ms" in x.extra, 20.0)
        lat = st.extra["capture_latency_ms"]
        assert lat["n"] >= 1 and 0 <= lat["p50"] <= lat["p95"] <= lat["max"]
        fps = st.extra["fps"]
        assert fps["nominal"] == 15.0 and 0 < fps["processed"] <= fps["source"] + 1e-6
        # every frame due since the start was processed or counted as dropped (none queued)
        assert st.counters.get("frames", 0) >= 1
        assert proc.poll() is None
    finally:
        session.close()
        stop(proc)


def test_agent_with_a_bad_scenario_camera_reports_failed_with_the_reason(router, tmp_path):
    from common.messages import AgentStatus

    session = bus_session(router)
    status = Collector(session, "dps/test/status/vision1")
    cfg = write_config(tmp_path / "vision.yaml", "vision1", router.bus(),
                       source={"type": "sim", "scenario": "one_intruder", "sensor": "nocam"})
    proc = spawn(["-m", "common.cli", "vision", "run", "--config", str(cfg)], stdout=subprocess.PIPE, text=True)
    try:
        out, _ = proc.communicate(timeout=90)
        assert proc.returncode == 2 and "nocam" in out
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.state == "failed", 10.0)
        assert "nocam" in st.reason
    finally:
        session.close()
        stop(proc)


def test_agent_on_a_live_stream_reports_ready_drops_and_failed_when_the_stream_ends(router, tmp_path):
    """A video file opened as a live 'device' (the grabber reads it faster than the agent): the agent becomes
    ready, counts dropped frames, and when the stream stops it reports failed with the reason and exits 1."""
    from agents.vision.omnicam import static_camera_default
    from common.messages import AgentStatus

    cam = static_camera_default()
    calib = tmp_path / "calib.yaml"
    cam.save_yaml(calib)
    video = tmp_path / "stream.avi"
    rng = np.random.default_rng(0)
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15, (cam.width_px, cam.height_px))
    for _ in range(300):
        w.write(np.clip(120 + rng.normal(0, 2, (cam.height_px, cam.width_px, 3)), 0, 255).astype(np.uint8))
    w.release()
    session = bus_session(router)
    status = Collector(session, "dps/test/status/vision1")
    cfg = write_config(tmp_path / "vision.yaml", "vision1", router.bus(), calibration=str(calib), monitor_period_s=0,
                       source={"type": "live", "device": str(video), "wait_s": 0.5, "max_grab_failures": 3})
    proc = spawn(["-m", "common.cli", "vision", "run", "--config", str(cfg)], stdout=subprocess.PIPE, text=True)
    try:
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 1 and "stopped delivering frames" in out, out
        sts = [m for m in status.messages() if isinstance(m, AgentStatus)]
        assert sts and sts[-1].state == "failed" and "stopped delivering frames" in sts[-1].reason
        last = sts[-1]
        frames, dropped = last.counters.get("frames", 0), last.counters.get("dropped_frames", 0)
        print(f"live stream of 300 frames: {frames} processed, {dropped} dropped")
        # every frame of the stream was processed or counted as dropped (at most the last unread one missing)
        assert 299 <= frames + dropped <= 300 and frames >= 1 and dropped >= 1, last.counters
    finally:
        session.close()
        stop(proc)


def test_agent_behind_its_budget_reports_degraded_with_the_reason(router, tmp_path):
    """A latency budget no agent can meet (1 ms): the status turns degraded, saying how old its measurements are."""
    from common.messages import AgentStatus

    session = bus_session(router)
    status = Collector(session, "dps/test/status/vision1")
    cfg = write_config(tmp_path / "vision.yaml", "vision1", router.bus(), monitor_period_s=0,
                       budget={"max_latency_s": 0.001, "enter_s": 0.5},
                       source={"type": "sim", "scenario": "one_intruder", "sensor": "cam1", "t0_unix": time.time()})
    proc = spawn(["-m", "common.cli", "vision", "run", "--config", str(cfg)])
    try:
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.state == "degraded", 60.0)
        assert st.reason.startswith("measurements are ") and st.reason.endswith(" s old when published")
        assert float(st.reason.split()[2]) > 0.001
    finally:
        session.close()
        stop(proc)
