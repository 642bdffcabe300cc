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
