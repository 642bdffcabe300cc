"""The all-pair steered refinement of small arrays (issue 21, srp_refine.py): it finds the response's
maximum from a start a few degrees off, its sandwich variance is consistent when the phase noise is
independent across bins, and a linear array's fix carries the broadside-pull terms."""

import numpy as np

from agents.acoustic.array import ArrayConfig, mic_positions_local
from agents.acoustic.localization import localize as L
from agents.acoustic.localization.geometric import tdoa_polar_s
from agents.acoustic.localization.selection import all_pairs
from agents.acoustic.localization.srp_refine import refine_bearing
from agents.sim.acoustics import BlockRenderer, Emission, spl_to_pa

FS, NFFT = 16000.0, 1024
BAND = slice(20, 321)  # 312-5000 Hz


def _cross_spectra(mics, theta, rho, sigma_phase, rng):
    pr = all_pairs(len(mics))
    tau = tdoa_polar_s(theta, rho, mics[pr[:, 0]], mics[pr[:, 1]], 343.0) * FS  # samples
    om = 2 * np.pi * np.arange(NFFT // 2 + 1) / NFFT
    noise = rng.normal(0.0, sigma_phase, (len(pr), len(om)))
    return np.exp(-1j * om[None, :] * tau[:, None] + 1j * noise), pr


def test_refine_finds_the_maximum_and_its_variance_is_consistent():
    arr = ArrayConfig(array_id="six", n_mics=6, layout="circular", diameter_m=0.093, sample_rate_hz=16000)
    mics = mic_positions_local(arr)
    rng = np.random.default_rng(3)
    theta, rho = np.deg2rad(40.0), 1.0 / 2.0
    nees, errs = [], []
    for _ in range(200):
        G, pr = _cross_spectra(mics, theta, rho, 0.6, rng)
        th, var, coh = refine_bearing(G, BAND, NFFT, FS, mics[pr[:, 0]], mics[pr[:, 1]], 343.0,
                                      theta + np.deg2rad(3.0), rho)
        assert np.isfinite(var) and var > 0 and 0.6 < coh < 1.0
        errs.append(th - theta)
        nees.append((th - theta) ** 2 / var)
    assert abs(np.rad2deg(np.mean(errs))) < 0.1  # unbiased: the start 3 deg off is left behind
    assert 0.7 < np.mean(nees) < 1.4, np.mean(nees)  # chi-square 1 dof: mean 1 (200 trials: +-0.2 at 2 sigma)
    # no phase noise: the exact maximum, and a variance near 0
    G, pr = _cross_spectra(mics, theta, rho, 0.0, rng)
    th, var, coh = refine_bearing(G, BAND, NFFT, FS, mics[pr[:, 0]], mics[pr[:, 1]], 343.0, theta - 0.05, rho)
    assert abs(np.rad2deg(th - theta)) < 1e-3 and var < 1e-10 and coh > 0.999


def test_linear_fix_carries_the_steered_bearing_and_the_broadside_pull_terms():
    arr = ArrayConfig(array_id="lin", n_mics=4, layout="linear", spacing_m=0.05, sample_rate_hz=16000,
                      height_m=1.0)
    rng = np.random.default_rng(5)
    theta = np.deg2rad(55.0)
    src = 1.8 * np.array([np.cos(theta), np.sin(theta)])
    p = mic_positions_local(arr)
    mics = np.c_[p[:, :2], np.full(len(p), 1.0)]
    n = int(0.5 * FS)
    sig = (rng.standard_normal(n) * spl_to_pa(65.0)).astype(np.float32)
    em = Emission("s", "speech", 0.0, sig, lambda t: np.asarray(src), 1.5, static=True)
    r = BlockRenderer(mics, int(FS), [em], None, noise_spl_db=30.0, seed=5)
    x = np.concatenate([r.render(1024) for _ in range(9)], axis=1)[:, 1024:]
    frames = x.reshape(4, 8, 1024).transpose(1, 0, 2)
    why = {}
    f = L.localize_frames(frames, arr, L.LocalizerConfig(source_height_m=1.5), 0.0, source_height_m=1.5, why=why)
    assert f is not None, why
    assert f.attrs["front_back_ambiguous"] and f.attrs["steered_coherence"] > L.LINEAR_MIN_COHERENCE
    assert abs(np.rad2deg(f.z[0] - theta)) < 1.0
    # the published std holds the linear floor and the (cot-weighted) delay-scale term at least
    phi = float(f.z[0])
    c = f.attrs["steered_coherence"]
    least = np.hypot(np.deg2rad(L.LINEAR_BEARING_FLOOR_DEG),
                     L.LINEAR_SCALE_BIAS * (1 - c) / c * abs(np.cos(phi) / np.sin(phi)))
    assert np.sqrt(f.R[0, 0]) >= least - 1e-12
    assert np.sqrt(f.R[0, 0]) < np.deg2rad(5.0)  # anechoic: the floor dominates, not a huge fallback


def test_each_pair_reads_the_band_up_to_one_wavelength_over_its_baseline():
    arr = ArrayConfig(array_id="six1", n_mics=7, layout="circular", diameter_m=0.0926, center_mic=True,
                      sample_rate_hz=16000)
    mics = mic_positions_local(arr)
    pr = all_pairs(7)
    W = L.pair_band_weights(mics[pr[:, 0]], mics[pr[:, 1]], NFFT, FS, 343.0)
    f = np.arange(NFFT // 2 + 1) * FS / NFFT
    d = np.linalg.norm(mics[pr[:, 0]] - mics[pr[:, 1]], axis=1)
    for p in range(len(pr)):  # geometry as truth: the last bin read is the last one below c / baseline
        top = f[W[p] > 0].max()
        assert top <= L.REFINE_PAIR_CYCLES * 343.0 / d[p] < top + FS / NFFT
    # a diameter (9.26 cm) stops near 3.7 kHz, a centre pair (4.63 cm) reads the whole 300-5000 Hz band
    assert 3600 < f[W[np.argmax(d)] > 0].max() < 3710 and f[W[np.argmin(d)] > 0].max() > 5000


def test_band_weighted_refine_is_unbiased_and_its_variance_consistent():
    arr = ArrayConfig(array_id="six1", n_mics=7, layout="circular", diameter_m=0.0926, center_mic=True,
                      sample_rate_hz=16000)
    mics = mic_positions_local(arr)
    rng = np.random.default_rng(11)
    theta, rho = np.deg2rad(-120.0), 1.0 / 1.6
    nees, errs = [], []
    for _ in range(200):
        G, pr = _cross_spectra(mics, theta, rho, 0.6, rng)
        W = L.pair_band_weights(mics[pr[:, 0]], mics[pr[:, 1]], NFFT, FS, 343.0)
        th, var, coh = refine_bearing(G, BAND, NFFT, FS, mics[pr[:, 0]], mics[pr[:, 1]], 343.0,
                                      theta - np.deg2rad(2.0), rho, weights=W)
        assert np.isfinite(var) and var > 0 and 0.6 < coh < 1.0
        errs.append(th - theta)
        nees.append((th - theta) ** 2 / var)
    assert abs(np.rad2deg(np.mean(errs))) < 0.1
    assert 0.7 < np.mean(nees) < 1.4, np.mean(nees)  # chi-square 1 dof (200 trials: +-0.2 at 2 sigma)


def test_linear_variance_terms_match_their_formula():
    axis, theta, fit, C = 0.0, np.deg2rad(40.0), np.deg2rad(43.0), 0.6
    v = L.refined_bearing_var(1e-4, C, theta, fit, axis, sigma_scale=1.3, scale_bias=0.2, disagreement=0.5,
                              floor_deg=2.5)
    want = (1.3**2 * 1e-4 + (0.2 * (1 - C) / C / np.tan(theta)) ** 2 + 0.5 * np.deg2rad(3.0) ** 2
            + np.deg2rad(2.5) ** 2)
    assert abs(v - want) < 1e-15
    assert L.refined_bearing_var(1e-4, C, theta, fit, None, sigma_scale=1.3) == 1.3**2 * 1e-4  # planar: scale only


def test_linear_variance_grows_with_the_fit_range_beyond_1_m_only():
    axis, theta, fit, C = 0.0, np.deg2rad(40.0), np.deg2rad(43.0), 0.6
    kw = dict(sigma_scale=1.3, scale_bias=0.2, disagreement=0.5, floor_deg=2.5, range_inflation=3.0)
    base = L.refined_bearing_var(1e-4, C, theta, fit, axis, **kw)
    assert L.refined_bearing_var(1e-4, C, theta, fit, axis, range_m=0.7, **kw) == base  # curved wavefront: none
    far = L.refined_bearing_var(1e-4, C, theta, fit, axis, range_m=15.0, **kw)
    assert abs(far - base * (1.0 + 3.0 * np.log(15.0))) < 1e-15  # a flat wavefront (range bound): x 9.1
    # a planar array's refined variance does not read the range
    assert L.refined_bearing_var(1e-4, C, theta, fit, None, sigma_scale=1.3, range_m=15.0) == 1.3**2 * 1e-4
