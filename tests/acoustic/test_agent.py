"""The acoustic agent process on a real bus: file source -> Measurements with the array pose."""

import subprocess

import numpy as np
import soundfile as sf
import yaml

from agents.acoustic.array import ArrayConfig, mic_positions_site, site_to_sensor
from agents.sim.acoustics import BlockRenderer, Emission, spl_to_pa
from common.messages import AgentStatus, Measurement
from tests.conftest import spawn, stop
from tests.spine._bus import Collector, bus_session


def test_agent_publishes_measurements_from_a_file(router, tmp_path):
    arr = ArrayConfig(array_id="ac1", x_m=1.0, y_m=2.0, heading_rad=0.3)
    mics = np.c_[mic_positions_site(arr), np.full(32, arr.height_m)]
    src = np.array([3.0, 3.5])
    rng = np.random.default_rng(0)
    sig = np.zeros(3 * 16000, np.float32)
    for k in range(4):
        a = int((0.3 + 0.6 * k) * 16000)
        sig[a : a + 6000] = rng.standard_normal(6000) * spl_to_pa(65)
    r = BlockRenderer(mics, 16000, [Emission("s", "speech", 0.0, sig, lambda t: src, 1.5, static=True)],
                      None, noise_spl_db=30.0, seed=1)
    x = np.concatenate([r.render(1024) for _ in range(len(sig) // 1024)], axis=1)
    sf.write(str(tmp_path / "a.wav"), x.T, 16000, subtype="FLOAT")
    cfg = {"agent_id": "ac1", "site": "test", "bus": router.bus(), "status_period_s": 0.5,
           "source": {"type": "file", "path": str(tmp_path / "a.wav"), "t0_unix": 1000.0, "realtime": True},
           "array": arr.model_dump(exclude_none=True), "localizer": {"source_height_m": 1.5}}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    sess = bus_session(router)
    meas = Collector(sess, "dps/test/meas/ac1")
    status = Collector(sess, "dps/test/status/ac1")
    proc = spawn(["-m", "agents.acoustic.main", "--config", str(tmp_path / "c.yaml")],
                 stdout=subprocess.DEVNULL)
    try:
        meas.wait_for(lambda m: isinstance(m, Measurement), timeout_s=30)
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus), timeout_s=30)
        assert proc.wait(30) == 0
    finally:
        stop(proc)
        sess.close()
    ms = meas.messages()
    assert len(ms) >= 3
    q = site_to_sensor(src, arr)
    tb = np.arctan2(q[1], q[0])
    for m in ms:
        assert m.agent == "ac1" and 1000.0 <= m.t < 1003.0
        assert (m.sensor.x_m, m.sensor.y_m, m.sensor.heading_rad) == (1.0, 2.0, 0.3)
        d = m.detections[0]
        b = d.z[0] if d.kind == "bearing" else np.arctan2(*site_to_sensor(d.z, arr)[::-1])
        assert abs(np.angle(np.exp(1j * (b - tb)))) < np.deg2rad(1.0)
