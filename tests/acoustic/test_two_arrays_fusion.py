"""Two acoustic agents on one site, offline: each array's measurements from the live agent's path
(sim source -> Localizer -> Measurements, agents/sim/acoustic_tools.py), merged, replayed through the
fusion server, checked against the simulator's ground truth (scenario two_arrays, 4.5 m apart).

`fused`: the agents as `dps sim` configures them (range from the floor / ceiling echoes, so most fixes
are positions); `bearings`: the same arrays without room knowledge (bearings only: the fusion server
triangulates them)."""


import numpy as np
import pytest
from scipy.stats import chi2


@pytest.fixture(scope="module")
def fused(tmp_path_factory, scenario_rir_cache):
    from agents.sim.acoustic_tools import two_array_fusion

    out = tmp_path_factory.mktemp("two_arrays")
    yield two_array_fusion("two_arrays", 0, out), out


@pytest.fixture(scope="module")
def bearings(tmp_path_factory, scenario_rir_cache):
    from agents.acoustic.localization.localize import LocalizerConfig
    from agents.sim.acoustic_tools import two_array_fusion

    out = tmp_path_factory.mktemp("two_arrays_bearings")
    yield two_array_fusion("two_arrays", 0, out, cfg=LocalizerConfig()), out


def test_both_agents_accepted_and_one_track_fed_by_both(fused):
    from common.codec import read_jsonl

    r, out = fused
    assert r["replay"]["measurements_accepted"] == r["n_measurements"] and not r["replay"]["rejected"]
    agents = {m.agent for m in read_jsonl(out / "measurements.jsonl")}
    assert agents == {"array1", "array2"}
    confirmed = [t for t in read_jsonl(out / "tracks.jsonl") if t.status == "confirmed"]
    assert confirmed
    assert any(set(t.sources) >= {"array1", "array2"} for t in confirmed)


def test_bearing_pairs_triangulate_within_their_covariance(bearings):
    """Near-simultaneous bearings of the two arrays intersect at the walker; the covariance propagated
    from the two published bearing variances holds the truth at about the chi-square(2) rate."""
    tri = bearings[0]["triangulation"]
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
    assert f["median_m"] < 0.15 and f["mean_m"] < 0.25
    s = fused[0]["score"]
    assert s["nees_count"] > 100 and s["nees_mean"] < 2 * 2.0


def test_echo_ranges_make_positions_and_a_tighter_track(fused, bearings):
    """With the room's height known, a large share of the fixes carry a range (positions) and the fused
    track is closer to the walker than from bearings alone (same audio, same tracker). The walker
    speaks at his own mouth height (1.63 m), the agents assume 1.6 m and scan: about 46 % of the
    fixes are positions (about 63 % when the talker is exactly at the assumed height)."""
    from common.codec import read_jsonl

    kinds = [m.detections[0].kind for m in read_jsonl(fused[1] / "measurements.jsonl")]
    assert kinds.count("position") >= 0.4 * len(kinds)
    assert all(m.detections[0].kind == "bearing" for m in read_jsonl(bearings[1] / "measurements.jsonl"))
    assert fused[0]["fused"]["mean_m"] < 0.8 * bearings[0]["fused"]["mean_m"]
