"""Two acoustic agents on one site, offline: each array's measurements from the live agent's path
(sim source -> Localizer -> Measurements, agents/acoustic/simrun.py), merged, replayed through the
fusion server, checked against the simulator's ground truth (scenario two_arrays, 4.5 m apart)."""


import numpy as np
import pytest
from scipy.stats import chi2


@pytest.fixture(scope="module")
def fused(tmp_path_factory, scenario_rir_cache):
    from agents.acoustic.simrun import two_array_fusion

    out = tmp_path_factory.mktemp("two_arrays")
    yield two_array_fusion("two_arrays", 0, out), out


def test_both_agents_accepted_and_one_track_fed_by_both(fused):
    from common.codec import read_jsonl

    r, out = fused
    assert r["replay"]["measurements_accepted"] == r["n_measurements"] and not r["replay"]["rejected"]
    agents = {m.agent for m in read_jsonl(out / "measurements.jsonl")}
    assert agents == {"array1", "array2"}
    confirmed = [t for t in read_jsonl(out / "tracks.jsonl") if t.status == "confirmed"]
    assert confirmed
    assert any(set(t.sources) >= {"array1", "array2"} for t in confirmed)


def test_bearing_pairs_triangulate_within_their_covariance(fused):
    """Near-simultaneous bearings of the two arrays intersect at the walker; the covariance propagated
    from the two published bearing variances holds the truth at about the chi-square(2) rate."""
    tri = fused[0]["triangulation"]
    assert tri["n"] >= 30
    assert tri["median_m"] < 0.10
    nees = np.array(tri["nees"])
    assert np.mean(nees <= chi2.ppf(0.95, 2)) >= 0.85
    assert np.median(nees) < 2 * chi2.ppf(0.5, 2)


def test_fused_track_follows_the_walker(fused):
    """The fused track (bearings only: the fusion server triangulates and filters) is on the walker
    most of the time. Thresholds are loose on purpose: the benchmark reports the numbers
    (tests/benchmarks/bench_acoustic.py --fusion)."""
    f = fused[0]["fused"]
    assert f["covered"] >= 0.6 * f["n"]
    assert f["median_m"] < 0.25
    s = fused[0]["score"]
    assert s["nees_count"] > 100 and s["nees_mean"] < 2 * 2.0
