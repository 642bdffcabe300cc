"""Covariance consistency: on truth drawn from the tracker's own motion model the average NEES is ~dof.

Truth: constant velocity with continuous white-noise acceleration (PSD q per axis), start velocity from the
tracker's initiation prior (fusion_server.scenario.cv_paths); the full pipeline (3 sensors, clutter, 40 %
late delivery within 1 s, exact out-of-order processing, GNN). The average NEES over independent seeded runs
must lie inside the 95 % acceptance interval of "E[NEES] = 2" built from the between-run spread (samples
within one run are correlated, so a per-sample chi-square interval would be meaningless). A wrong P (here:
the tracker run with q 4x too large or 4x too small) must fall outside it, so the test can fail.
"""

import functools

import numpy as np
import pytest

from fusion_server.fuser import Fuser
from fusion_server.scenario import cv_paths, generate
from fusion_server.score import nees_interval_over_runs, score
from fusion_server.tracker_config import TrackerConfig

Q_M2PS3 = 0.1  # generator and tracker
SITE_M = (40.0, 40.0)
SEEDS = (0, 1, 2, 3)
DURATION_S = 20.0


@functools.cache  # the consistent runs are shared by the tests
def _run_nees(seed: int, q_tracker_m2ps3: float) -> float:
    cfg = TrackerConfig(q_m2ps3=q_tracker_m2ps3)
    paths = cv_paths(10, DURATION_S, np.random.default_rng(1000 + seed), Q_M2PS3, cfg.init_speed_sigma_mps,
                     site_m=SITE_M)
    sc = generate(duration_s=DURATION_S, seed=seed, paths=paths, site_m=SITE_M)
    f = Fuser(cfg)
    out = []
    for m in sc.measurements:
        r = f.ingest(m)
        out += f.track_messages(r.changed) + r.deleted
    res = score(sc.truth, out, q_m2ps3=q_tracker_m2ps3)
    assert res["nees_count"] > 1000  # the tracks were actually scored
    return res["nees_mean"]


def test_cv_paths_have_the_model_increment_statistics():
    """The generator itself: velocity increments over 1 s have variance q per axis (independent truth)."""
    _, pos = cv_paths(200, 10.0, np.random.default_rng(5), Q_M2PS3, 1.5, dt_s=0.01)
    v = np.diff(pos, axis=1) / 0.01  # secant velocities (n, K-1, 2)
    dv = v[:, 100::100] - v[:, :-100:100]  # 1 s increments
    assert np.var(dv) == pytest.approx(Q_M2PS3 * 1.0, rel=0.1)
    assert np.std(v[:, 0]) == pytest.approx(1.5, rel=0.1)


def test_average_nees_is_consistent_on_truth_from_the_tracker_motion_model():
    iv = nees_interval_over_runs([_run_nees(s, Q_M2PS3) for s in SEEDS], dof=2)
    assert iv["runs"] == len(SEEDS)
    assert iv["hi"] - iv["lo"] < 0.5  # the interval is informative
    assert iv["inside"], iv


@pytest.mark.parametrize("factor, side", [(4.0, "low"), (0.25, "high")])
def test_a_wrong_process_noise_is_detected_by_the_same_interval(factor, side):
    ok = nees_interval_over_runs([_run_nees(s, Q_M2PS3) for s in SEEDS], dof=2)
    bad = nees_interval_over_runs([_run_nees(s, Q_M2PS3 * factor) for s in SEEDS], dof=2)
    # judged with the interval of the consistent runs (the wrong runs' own spread is not the yardstick)
    assert (bad["mean"] < ok["lo"]) if side == "low" else (bad["mean"] > ok["hi"]), (bad, ok)
