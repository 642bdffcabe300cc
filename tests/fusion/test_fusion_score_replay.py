"""GOSPA against Stone Soup's GOSPAMetric; scoring and replay commands end to end on files."""

import datetime
import json
import subprocess
import sys

import numpy as np
import pytest

from common.codec import read_jsonl, write_jsonl
from fusion_server.scenario import generate
from fusion_server.score import gospa, one_line, score, score_files
from tests.conftest import ROOT, child_env


def _stonesoup_gospa(X, Y, c, p):
    from stonesoup.metricgenerator.ospametric import GOSPAMetric
    from stonesoup.types.state import State

    ts = datetime.datetime(2026, 1, 1)
    m = GOSPAMetric(c=c, p=p)
    truth = [State(np.array([[x], [y]]), timestamp=ts) for x, y in X]
    est = [State(np.array([[x], [y]]), timestamp=ts) for x, y in Y]
    res, _ = m.compute_gospa_metric(est, truth)
    return res.value


@pytest.mark.parametrize("seed", range(8))
def test_gospa_matches_stonesoup(seed):
    rng = np.random.default_rng(seed)
    n, m = rng.integers(0, 6), rng.integers(0, 6)
    X = rng.uniform(0, 4, size=(n, 2))
    Y = np.concatenate([X[: min(n, m)] + rng.normal(0, 0.8, size=(min(n, m), 2)),
                        rng.uniform(0, 4, size=(m - min(n, m), 2))])
    for c, p in [(2.0, 2.0), (1.0, 1.0), (3.0, 2.0)]:
        ours = gospa(X, Y, c, p)
        ref = _stonesoup_gospa(X, Y, c, p)
        assert ours["distance"] == pytest.approx(ref["distance"], rel=1e-9, abs=1e-12)
        assert ours["localisation"] == pytest.approx(ref["localisation"], rel=1e-9, abs=1e-12)
        assert ours["missed"] * c**p / 2 == pytest.approx(ref["missed"], rel=1e-9, abs=1e-12)
        assert ours["false"] * c**p / 2 == pytest.approx(ref["false"], rel=1e-9, abs=1e-12)


def test_score_of_truth_itself_is_perfect():
    from common.messages import Track

    sc = generate(3, 5.0, seed=1)
    tracks = []
    for g in sc.truth:
        for k, o in enumerate(g.objects):
            tracks.append(Track(id=k + 1, t=g.t, x=np.array([o.x_m, o.y_m, o.vx_mps, o.vy_mps]),
                                P=np.eye(4) * 0.01, status="confirmed"))
    res = score(sc.truth, tracks)
    assert res["gospa_mean_m"] < 1e-9 and res["track_switches"] == 0
    assert res["missed_track_s"] == 0 and res["false_track_s"] == 0
    # one missing track -> missed term c^2/2 per time
    res2 = score(sc.truth, [t for t in tracks if t.id != 1])
    assert res2["gospa_mean_m"] == pytest.approx(np.sqrt(2.0), rel=1e-9)
    assert res2["missed_track_s"] == pytest.approx(5.0, abs=0.11)


def test_truth_of_the_robot_alone_does_not_read_as_no_intruder():
    """A live run's truth file also holds the robot agent's own pose (source 'robot', no person): between the
    simulator's messages it must not count every intruder track as false; a perfect track stays perfect."""
    from common.messages import GroundTruth, Track, TruthObject

    sc = generate(2, 5.0, seed=3)
    tracks = [Track(id=k + 1, t=g.t, x=np.array([o.x_m, o.y_m, o.vx_mps, o.vy_mps]), P=np.eye(4) * 0.01,
                    status="confirmed") for g in sc.truth for k, o in enumerate(g.objects)]
    robot = [GroundTruth(t=g.t + 0.05, objects=[TruthObject("robot", "robot", 0.5, 0.5)], source="robot")
             for g in sc.truth]
    sim = [GroundTruth(t=g.t, objects=g.objects, source="sim") for g in sc.truth]
    res = score(sim + robot, tracks)
    assert res["gospa_mean_m"] < 1e-9 and res["false_track_s"] == 0
    assert res["n_times"] == len(sim)


def _dps(*args):
    return subprocess.run([sys.executable, "-m", "common.cli", *args], cwd=ROOT, env=child_env(),
                          capture_output=True, text=True, timeout=120)


def test_replay_is_deterministic_and_scores(tmp_path):
    sc = generate(4, 10.0, seed=3)
    meas, truth = tmp_path / "meas.jsonl", tmp_path / "truth.jsonl"
    write_jsonl(meas, sc.measurements)
    write_jsonl(truth, sc.truth)
    with open(meas, "a") as fh:  # garbage lines are counted, not fatal
        fh.write("{not json\n")
        fh.write('{"type": "Measurement", "v": 1, "agent": "x"}\n')
    outs = []
    for k in range(2):
        out = tmp_path / f"tracks{k}.jsonl"
        r = _dps("fusion", "replay", str(meas), "--out", str(out), "--events", str(tmp_path / f"ev{k}.jsonl"))
        assert r.returncode == 0, r.stderr
        summary = json.loads(r.stdout)
        assert summary["rejected"]["malformed"] == 1 and summary["rejected"]["missing_field"] == 1
        outs.append(out.read_bytes())
    assert outs[0] == outs[1] and len(outs[0]) > 1000
    assert (tmp_path / "ev0.jsonl").read_bytes() == (tmp_path / "ev1.jsonl").read_bytes()
    r = _dps("score", "--truth", str(truth), "--tracks", str(tmp_path / "tracks0.jsonl"), "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["gospa_mean_m"] < 1.2 and set(res["rmse_m"]) == {"p0", "p1", "p2", "p3"}
    assert res == json.loads(json.dumps(score_files(str(truth), str(tmp_path / "tracks0.jsonl"))))
    assert "GOSPA" in one_line(res)
    r = _dps("score", "--truth", str(truth), "--tracks", str(tmp_path / "tracks0.jsonl"))
    assert "GOSPA mean" in r.stdout
    tracks = list(read_jsonl(tmp_path / "tracks0.jsonl"))
    assert {t.status for t in tracks} >= {"confirmed"}


def test_example_config_loads_and_cli_help(tmp_path):
    from common.config import load_config
    from fusion_server.service import FusionConfig

    cfg = load_config(ROOT / "deploy" / "fusion.yaml", FusionConfig)
    assert cfg.tracker.window_s == 3.0 and cfg.publish_rate_hz == 10.0
    minimal = tmp_path / "fusion.yaml"
    minimal.write_text("agent_id: fusion\nsite: s1\n")
    assert load_config(minimal, FusionConfig).tracker.motion == "cv"
    bad = tmp_path / "fusion-bad.yaml"
    bad.write_text("agent_id: fusion\ntracker: {window_s: -1, colour: 3}\n")
    r = _dps("fusion", "run", "--config", str(bad))
    assert r.returncode == 2 and "window_s" in r.stderr and "colour" in r.stderr
    for args in (("fusion", "--help"), ("fusion", "replay", "--help"), ("score", "--help")):
        r = _dps(*args)
        assert r.returncode == 0 and "usage" in r.stdout
