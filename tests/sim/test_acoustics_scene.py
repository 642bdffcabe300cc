"""Scenario -> acoustic rendering (render_audio, the live sim source) -> dps acoustic locate."""

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

SCEN = {
    "name": "tiny_room", "duration_s": 4.0,
    "room": {"polygon_m": [[0, 0], [4, 0], [4, 3], [0, 3]], "wall_height_m": 2.5, "rt60_s": 0.2},
    "intruders": [{"id": "p1", "path_m": [[3.2, 2.2], [3.3, 2.3]], "speed_mps": 0.1, "start_s": 0.0,
                   "colours_rgb": [[10, 10, 10], [200, 0, 0], [0, 0, 200]],
                   "voice": {"text": "hello there, anybody home", "voice": "en", "start_s": 0.5},
                   "footsteps": False}],
    "sensors": {"arrays": [{"id": "arr", "x_m": 1.2, "y_m": 1.0, "heading_rad": 0.2, "height_m": 1.2}]},
    "acoustics": {"background_snr_db": 25.0},
}


@pytest.fixture
def scenario_file(tmp_path, monkeypatch):
    monkeypatch.setenv("DPS_CACHE_DIR", str(tmp_path / "cache"))
    p = tmp_path / "tiny_room.yaml"
    p.write_text(yaml.safe_dump(SCEN))
    return p


def test_render_audio_then_locate(scenario_file, tmp_path):
    from agents.acoustic.array import load_array_yaml, site_to_sensor
    from agents.sim.acoustics import render_audio
    from agents.sim.world import World

    w = World(str(scenario_file), 0)
    out = render_audio(w, "arr", tmp_path / "out", quiet=True)
    arr = load_array_yaml(out["array"])
    assert arr.heading_rad == pytest.approx(0.2) and arr.n_mics == 32
    events = [json.loads(line) for line in open(out["events"])]
    assert [e["kind"] for e in events] == ["speech"]
    r = subprocess.run([sys.executable, "-m", "common.cli", "acoustic", "locate", str(out["wav"]), "--array",
                        str(out["array"]), "--source-height", "1.6"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    from common.codec import from_json_line

    ms = [from_json_line(line) for line in r.stdout.splitlines()]
    assert len(ms) >= 2
    for m in ms:
        p = w.people_at(m.t)[0]
        q = site_to_sensor(np.array([p.x_m, p.y_m]), arr)
        d = m.detections[0]
        b = d.z[0] if d.kind == "bearing" else np.arctan2(*site_to_sensor(d.z, arr)[::-1])
        assert abs(np.angle(np.exp(1j * (b - np.arctan2(q[1], q[0]))))) < np.deg2rad(3.0)


def test_sim_source_blocks_deterministic(scenario_file):
    from agents.sim.audio_source import SimAudioSource
    from agents.sim.source import SimSourceConfig

    import time

    t0 = time.time() + 100.0  # scenario starts in the future: the source renders from t_s = 0
    cfg = SimSourceConfig(scenario=str(scenario_file), seed=3, t0_unix=t0, sensor="arr")
    a = SimAudioSource(cfg, block=1024, pace=False)
    b = SimAudioSource(cfg, block=1024, pace=False)
    xa, ta = a.read_block()
    xb, tb = b.read_block()
    assert xa.shape == (32, 1024) and ta == tb == t0
    assert np.array_equal(xa, xb)
    _, t2 = a.read_block()
    assert t2 == pytest.approx(t0 + 1024 / 16000)


def test_emissions_footsteps_cadence_and_interferer(tmp_path):
    from agents.sim.acoustics import STEP_LENGTH_M, emissions_from_world
    from agents.sim.world import World

    sc = dict(SCEN)
    sc["intruders"] = [dict(SCEN["intruders"][0], path_m=[[0.5, 0.5], [3.5, 0.5]], speed_mps=1.3, footsteps=True,
                            voice=None)]
    sc["acoustics"] = {"background_snr_db": 20.0,
                       "interferer": {"kind": "noise", "x_m": 0.3, "y_m": 2.7, "level_db": 50.0, "start_s": 1.0}}
    p = tmp_path / "walk.yaml"
    p.write_text(yaml.safe_dump(sc))
    w = World(str(p), 1)
    em = emissions_from_world(w, 16000)
    steps = [e for e in em if e.kind == "footstep"]
    walk_s = 3.0 / (1.3 * w.speed_factors["p1"])
    assert len(steps) == pytest.approx(walk_s * 1.3 * w.speed_factors["p1"] / STEP_LENGTH_M, abs=1.5)
    xs = [e.position_fn(e.t0_s)[0] for e in steps]
    assert all(b > a for a, b in zip(xs, xs[1:]))  # footsteps advance along the path
    itf = [e for e in em if e.kind == "interferer"]
    assert len(itf) == 1 and itf[0].t0_s == 1.0 and len(itf[0].signal) == int(3.0 * 16000)
