"""End-to-end localization on simulated scenes: anechoic bearing accuracy, reverberant NEES."""

import numpy as np
import pytest
from scipy.stats import chi2

from agents.acoustic.array import ArrayConfig, mic_positions_site, site_to_sensor
from agents.acoustic.localization.localize import Localizer, LocalizerConfig
from agents.sim.acoustics import BlockRenderer, Emission, RoomAcoustics, spl_to_pa

FS = 16000


def _run(arr, x, cfg):
    loc = Localizer(arr, cfg)
    out = []
    for i in range(0, x.shape[1], 1024):
        out += loc.process(x[:, i : i + 1024], i / FS)
    return out + loc.finish()


def _scene(arr, src, z, room, seed, dur_s=1.5, noise_db=30.0):
    rng = np.random.default_rng(seed)
    mics = np.c_[mic_positions_site(arr), np.full(arr.n_mics, arr.height_m)]
    # band-limited noise bursts (speech-like on/off): 3 bursts of 0.35 s
    sig = np.zeros(int(dur_s * FS), np.float32)
    for k in range(3):
        a = int((0.1 + 0.5 * k) * FS)
        sig[a : a + int(0.35 * FS)] = rng.standard_normal(int(0.35 * FS)) * spl_to_pa(65.0)
    em = Emission("s", "speech", 0.0, sig, lambda t: np.asarray(src), z, static=True)
    r = BlockRenderer(mics, FS, [em], room, noise_spl_db=noise_db, seed=seed)
    return np.concatenate([r.render(1024) for _ in range(len(sig) // 1024 + 2)], axis=1)


def _bearing_err(fix, arr, src):
    q = site_to_sensor(np.asarray(src), arr)
    tb = np.arctan2(q[1], q[0])
    if fix.kind == "position":
        qq = site_to_sensor(fix.z, arr)
        b = np.arctan2(qq[1], qq[0])
    else:
        b = fix.z[0]
    return float(np.angle(np.exp(1j * (b - tb))))


SOURCES = [(4.5, 3.0), (1.0, 4.2), (3.9, 0.6), (0.4, 1.0), (5.2, 4.4), (2.2, 4.6)]
# the shipped scenarios' room and array placement (agents/sim/scenarios/*.yaml), sources 1.5-4 m away
SHIPPED_SOURCES = [(5.5, 3.2), (3.0, 5.4), (0.6, 1.2), (4.4, 0.8), (5.8, 5.0), (0.7, 5.2), (2.3, 0.6)]


def test_anechoic_bearing_error_below_one_degree():
    arr = ArrayConfig(x_m=2.6, y_m=2.4, heading_rad=0.5)
    errs = []
    for k, src in enumerate(SOURCES):
        fixes = _run(arr, _scene(arr, src, 1.5, None, seed=k), LocalizerConfig(source_height_m=1.5))
        assert fixes, src
        errs += [abs(_bearing_err(f, arr, src)) for f in fixes]
    assert np.rad2deg(max(errs)) < 1.0


def test_silence_gives_nothing():
    arr = ArrayConfig()
    mics = np.c_[mic_positions_site(arr), np.full(32, 1.2)]
    r = BlockRenderer(mics, FS, [], None, noise_spl_db=35.0, seed=1)
    x = np.concatenate([r.render(1024) for _ in range(40)], axis=1)
    assert _run(arr, x, LocalizerConfig()) == []


def _speech_scene(arr, src, room, seed, snr_db):
    """espeak-ng speech at the shipped scenarios' level; noise relative to the source at 2 m."""
    from agents.sim.acoustics import REF_SPL_DB, speech_signal

    mics = np.c_[mic_positions_site(arr), np.full(arr.n_mics, arr.height_m)]
    sig = speech_signal("Is anybody here? I am looking for the server room.", "en", FS, spl_to_pa(65.0))
    sig = sig[int(0.4 * FS) : int(2.4 * FS)]
    em = Emission("s", "speech", 0.1, sig, lambda t: np.asarray(src), 1.6, static=True)
    r = BlockRenderer(mics, FS, [em], room, noise_spl_db=REF_SPL_DB - snr_db, seed=seed)
    return np.concatenate([r.render(1024) for _ in range(len(sig) // 1024 + 4)], axis=1)


def published_nees(arr, room, cfg, snr_db=25.0, sources=SHIPPED_SOURCES):
    nees, dof = [], []
    for k, src in enumerate(sources):
        x = _speech_scene(arr, src, room, seed=10 + k, snr_db=snr_db)
        for f in _run(arr, x, cfg):
            if f.kind == "bearing":
                nees.append(_bearing_err(f, arr, src) ** 2 / f.R[0, 0])
                dof.append(1)
            else:
                e = f.z - np.asarray(src)
                nees.append(float(e @ np.linalg.solve(f.R, e)))
                dof.append(2)
    return np.array(nees), np.array(dof)


def test_reverberant_covariance_contains_truth_at_expected_rate(tmp_path, monkeypatch):
    """NEES of published detections (bearing: 1 dof, position: 2 dof) against simulator truth,
    in the shipped scenarios' conditions: 8 x 6 m room, speech, RT60 0.45 s, background SNR 25 dB."""
    monkeypatch.setenv("DPS_CACHE_DIR", str(tmp_path))
    arr = ArrayConfig(x_m=2.0, y_m=3.0, heading_rad=0.0)
    mics = np.c_[mic_positions_site(arr), np.full(32, arr.height_m)]
    room = RoomAcoustics((8.0, 6.0, 2.8), 0.45, mics, FS, max_order_cap=12, quiet=True)
    nees, dof = published_nees(arr, room, LocalizerConfig(source_height_m=1.6))
    assert len(nees) >= 12
    # average NEES inside the two-sided 95 % interval of chi2(sum dof) / N
    n, d = len(nees), dof.sum()
    lo, hi = chi2.ppf(0.025, d) / n, chi2.ppf(0.975, d) / n
    assert lo <= nees.mean() <= hi, (nees.mean(), lo, hi)
    # and the 95 % gate holds the truth at about the expected rate
    inside = np.mean(nees <= chi2.ppf(0.95, dof))
    assert inside >= 0.8


@pytest.mark.parametrize("strategy", ["first", "max_energy", "average", "every"])
def test_frame_strategies_and_pairings_stream(strategy):
    arr = ArrayConfig(x_m=2.6, y_m=2.4)
    src = SOURCES[0]
    x = _scene(arr, src, 1.5, None, seed=3)
    counts = {}
    for pc in (0, 5):
        fixes = _run(arr, x, LocalizerConfig(source_height_m=1.5, frame_strategy=strategy, pair_config=pc, rho=0.5))
        assert fixes
        assert max(abs(_bearing_err(f, arr, src)) for f in fixes) < np.deg2rad(1.0)
        counts[pc] = len(fixes)
    n_frames_active = sum(int(0.35 * FS) // 1024 for _ in range(3))
    if strategy == "every":
        assert counts[0] >= n_frames_active - 3
    else:
        assert counts[0] <= 6  # one per burst, or per 0.5 s window
