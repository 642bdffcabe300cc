"""The live agent's path on the simulator: SimAudioSource (the sim source the agent renders with,
unpaced) -> Localizer with the agent's default config -> fixes, against the World's ground truth.

This is the path where the published bearing covariance was too small (mean NEES ~6-15 in
``dps sim`` recordings of one_intruder while static-source tests passed): fixes were stamped with
the first frame of their window, so a walker's bearing lagged the stamp by up to half the window.
"""

import time

import numpy as np
import pytest
from scipy.stats import chi2

from agents.acoustic.localization.localize import Localizer, LocalizerConfig
from agents.acoustic.localization.timing import window_time

SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def live_runs(tmp_path_factory, scenario_rir_cache):
    """{seed: (fixes, world, source)} for one_intruder, scenario time 0 at t0."""
    from agents.sim.audio_source import SimAudioSource
    from agents.sim.source import SimSourceConfig
    from agents.sim.world import World

    runs = {}
    t0 = time.time() + 1e4  # in the future: the source renders from scenario time 0
    for seed in SEEDS:
        cfg = SimSourceConfig(scenario="one_intruder", seed=seed, t0_unix=t0, sensor="array1")
        src = SimAudioSource(cfg, block=1024, pace=False)
        loc = Localizer(src.array, LocalizerConfig())
        fixes = []
        while True:
            x, t = src.read_block()
            if x is None:
                break
            fixes += loc.process(x, t)
        fixes += loc.finish()
        for f in fixes:
            f.t -= t0
        runs[seed] = (fixes, World("one_intruder", seed), src)
    yield runs


def _nees(fix, world, array):
    """NEES of a fix against the nearest person at the fix time (bearing 1 dof, position 2)."""
    xy0 = np.array([array.x_m, array.y_m])
    if fix.kind == "bearing":
        best = None
        for p in world.people_at(fix.t):
            tb = np.arctan2(p.y_m - xy0[1], p.x_m - xy0[0]) - array.heading_rad
            e = float(np.angle(np.exp(1j * (fix.z[0] - tb))))
            best = e if best is None or abs(e) < abs(best) else best
        return best**2 / fix.R[0, 0], 1
    e = min((fix.z - [p.x_m, p.y_m] for p in world.people_at(fix.t)), key=lambda d: np.hypot(*d))
    return float(e @ np.linalg.solve(fix.R, e)), 2


def test_live_path_nees_inside_95_percent_interval(live_runs):
    nees, dof = [], []
    for fixes, world, src in live_runs.values():
        for f in fixes:
            n, d = _nees(f, world, src.array)
            nees.append(n)
            dof.append(d)
    nees, dof = np.array(nees), np.array(dof)
    assert len(nees) >= 60
    n, d = len(nees), dof.sum()
    lo, hi = chi2.ppf(0.025, d) / n, chi2.ppf(0.975, d) / n
    assert lo <= nees.mean() <= hi, (nees.mean(), lo, hi)
    assert np.mean(nees <= chi2.ppf(0.95, dof)) >= 0.85


def test_footstep_fixes_stamped_at_the_direct_sound(live_runs):
    """A fix made of one footstep is stamped within 20 ms after its direct sound reaches the array
    (the first-frame stamp was up to 64 ms early, the power centroid of the whole band ~30 ms late)."""
    dts = []
    for fixes, _world, src in live_runs.values():
        a, org = src.array, src.renderer.origin
        ems = src.renderer.emissions
        speech = [(e.t0_s, e.t1_s(a.sample_rate_hz)) for e in ems if e.kind == "speech"]
        for f in fixes:
            if any(t0 - 0.5 < f.t < t1 + 0.5 for t0, t1 in speech):
                continue
            steps = [e for e in ems if e.kind == "footstep" and abs(e.t0_s - f.t) < 0.2]
            if len(steps) != 1:
                continue
            e = steps[0]
            xy = np.asarray(e.position_fn(e.t0_s)) + org
            slant_m = np.sqrt((xy[0] - a.x_m) ** 2 + (xy[1] - a.y_m) ** 2 + (a.height_m - e.z_m) ** 2)
            dts.append(f.t - (e.t0_s + slant_m / a.sound_speed_mps))
    dts = np.array(dts)
    assert len(dts) >= 40
    assert np.all((dts > -0.002) & (dts < 0.020)), np.round(dts * 1000, 1)


def test_window_time_of_a_click_and_of_two_bursts():
    """window_time: a broadband click under a longer low-frequency thud stamps the click; two
    equal bursts 0.3 s apart stamp midway with a 0.15 s spread."""
    fs, N = 16000, 1024
    rng = np.random.default_rng(4)
    x = np.zeros((1, 4, 3 * N))
    i0 = 700
    x[..., i0 : i0 + 48] += rng.standard_normal((4, 48))  # 3 ms click
    t = np.arange(800) / fs
    x[..., i0 : i0 + 800] += 3.0 * np.sin(2 * np.pi * 90 * t) * np.exp(-t / 0.02)  # 90 Hz thud
    frames = x[0].reshape(4, 3, N).transpose(1, 0, 2)
    tf = np.arange(3) * N / fs
    tw, sw = window_time(tf, frames, fs, (150.0, 7500.0))
    assert abs(tw - (i0 + 24) / fs) < 0.004 and sw < 0.004
    y = np.zeros((4, 12 * N))
    for a in (2000, 2000 + int(0.3 * fs)):
        y[:, a : a + 1600] = rng.standard_normal((4, 1600))
    frames = y.reshape(4, 12, N).transpose(1, 0, 2)
    tw, sw = window_time(np.arange(12) * N / fs, frames, fs, (150.0, 7500.0))
    assert tw == pytest.approx((2000 + 800) / fs + 0.15, abs=0.005)
    assert sw == pytest.approx(0.15, rel=0.05)


def test_dropped_audio_does_not_shift_later_stamps():
    """Blocks after a gap in capture time are framed from their own time (with hop < frame length
    the leftover of the previous block used to carry the old time across the gap)."""
    from agents.acoustic.array import ArrayConfig, mic_positions_site
    from agents.sim.acoustics import BlockRenderer, Emission, spl_to_pa

    fs = 16000
    arr = ArrayConfig(x_m=2.0, y_m=2.0)
    rng = np.random.default_rng(2)
    sig = np.zeros(int(2.0 * fs), np.float32)
    onsets = (0.1, 0.7, 1.3)
    for a in onsets:
        sig[int(a * fs) : int((a + 0.3) * fs)] = rng.standard_normal(int(0.3 * fs)) * spl_to_pa(65.0)
    src_xy = np.array([4.0, 3.0])
    em = Emission("s", "speech", 0.0, sig, lambda t: src_xy, 1.5, static=True)
    mics = np.c_[mic_positions_site(arr), np.full(arr.n_mics, arr.height_m)]
    x = BlockRenderer(mics, fs, [em], None, noise_spl_db=30.0, seed=1).render(len(sig))
    loc = Localizer(arr, LocalizerConfig(source_height_m=1.5, hop=512))
    fixes = []
    for k in range(0, x.shape[1] // 1024):
        if k in (8, 9, 28):  # dropped blocks: 0.51-0.64 s and 1.79-1.86 s never arrive
            continue
        fixes += loc.process(x[:, k * 1024 : (k + 1) * 1024], k * 1024 / fs)
    fixes += loc.finish()
    assert loc.gaps == 2
    delay_s = np.hypot(*(src_xy - [arr.x_m, arr.y_m])) / 343.0
    centres = np.array(onsets) + 0.15 + delay_s
    assert len(fixes) == 3
    for f, c in zip(fixes, centres):
        assert abs(f.t - c) < 0.01, (f.t, c)
