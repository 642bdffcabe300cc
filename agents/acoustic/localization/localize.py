"""The static acoustic agent's localization chain, block in -> fixes out (002 section 4.1).

block (n_mics, n) -> frames -> adaptive activity -> frame strategy (first / max-energy / average /
every) -> MCSP cross-spectra (002 Eq. 4-5) -> direction pass: quarter-circle chords all around
the ring, steered sum of their GCCs (no front/back ambiguity; skipped when a recent fix gives the
direction) -> the 16 microphones facing it -> pairs (default all 120 pairs of the 16; the paper's
Table 1 configurations 1-8 selectable) -> steered search, then each pair's peak picked near its
predicted lag with sub-sample interpolation -> Gauss-Newton on the hyperbolae in (bearing, inverse
range, common delay scale) -> Fisher covariance with the delay scale marginalised -> 'position'
when the range is observable, else 'bearing'. Method 'nn' replaces the geometric estimate with the
network on the paper's 8 delays and uses the network's validated error statistics.

Why all pairs by default: in reverberant simulations the 8 disjoint pairs of Table 1 leave about
2-4 degrees of bearing error at RT60 0.6 s (they see each microphone once); all pairs of the same
16 microphones bring it to SRP-PHAT's level (tests/benchmarks/bench_acoustic.py, column ours-8).

``Localizer`` is the thin stateful wrapper (noise floor, frame remainder, pending window, last
bearing); ``localize_frames`` is the pure per-localization function. The Localizer stamps each fix
with the time its averaged bearing belongs to and adds the source's bearing motion over the window
to R (agents/acoustic/localization/timing.py); blocks after a gap in capture time restart the framing.

Any other array (issue 21; selection.py ``selection_mode``): below 8 microphones every pair, one
steered search all around; otherwise a first steered search on every pair gives the direction and
the pairs informative for it are searched +-20 deg around it. The covariance then comes from the
data (covariance.py ``coherence``), and the published bearing is the maximum of the all-pair steered
response near the fit (each pair read up to one wavelength over its baseline), with the sandwich variance
of its curvature (srp_refine.py; REFINE_* below); no fix when the response has no maximum there; a
linear array adds the broadside pull of reverberation to it and gives no fix below LINEAR_MIN_COHERENCE.
A linear array hears a source and its mirror image across the array axis alike: its fixes are
'bearing' fixes in the half-plane CCW of the axis from mic 0 toward the last microphone (for
``layout: linear``, y >= 0 of the sensor frame: the "front"), with
``attrs["front_back_ambiguous"] = True`` and ``attrs["mirror_bearing_rad"]`` the other hypothesis
(sensor frame). A localization that cannot give a fix says why (``Localizer.no_fix`` counts the
reasons: incoherent, inconsistent delays, bearing unobservable, numerical failure); nothing raises.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from collections import Counter

from agents.acoustic.array import (ArrayConfig, aperture_m, linear_axis_rad, mic_angles_rad, mic_positions_local,
                                   mic_positions_sensor, rotation, sensor_to_site, site_to_sensor)
from agents.acoustic.localization import covariance as cov
from agents.acoustic.localization import range_cues as rc
from agents.acoustic.localization.activity import NoiseFloor, frame_energy_db
from agents.acoustic.localization.geometric import jacobian_polar, solve_polar, tdoa_polar_s
from agents.acoustic.localization.mcsp import (MCSPParams, averaged_cross_spectra, mcsp_gcc, pair_max_delay_samples,
                                               pick_delays, spectra, steering_matrix)
from agents.acoustic.localization.selection import (all_pairs, informative_pairs, is_paper_ring, pair_indices,
                                                    select_facing_bearing, select_facing_energy, selection_mode)
from agents.acoustic.localization.srp_refine import refine_bearing
from agents.acoustic.localization.timing import (add_bearing_var, add_range_var, bearing_rate, motion_bearing_var,
                                                 range_rate, window_time)
from agents.acoustic.settings import LocalizerConfig  # noqa: F401  (re-exported)


@dataclass
class Fix:
    """One localization. kind 'position': z=[x_m, y_m] site frame, R 2x2 m^2; kind 'bearing':
    z=[angle_rad] sensor frame (CCW from heading, wrapped), R 1x1 rad^2."""

    t: float
    kind: str
    z: np.ndarray
    R: np.ndarray
    attrs: dict = field(default_factory=dict)


# Arrays other than the paper's ring (issue 21): the bearing of the all-pair steered response (srp_refine.py)
# and its variance. Calibrated by tests/benchmarks/calibrate_localization.py on seeded pyroomacoustics rooms that
# are NOT the benchmark's (7 x 4.5 x 2.8 m at RT60 0.4 / 0.7 s and 5.5 x 6 x 3.2 m at 0.35 / 0.55 s, seeds 5000+
# and 7000+, 16 talkers per room and RT60, bench_real_localization's talkers and dry speech): the band (speech
# above 5 kHz is mostly sensor noise under PHAT; below 300 Hz the diffuse field); each pair's own band
# (REFINE_PAIR_CYCLES); the scale of the sandwich variance that centres the NEES per dof of the three planar
# arrays on 1 there (0.75-1.28 over arrays and rooms at 1.45); the linear array's terms (below).
REFINE_BAND_HZ = (300.0, 5000.0)
REFINE_SIGMA_SCALE = 1.45
# Each pair reads the band only up to REFINE_PAIR_CYCLES c / |baseline| (the frequency of one wavelength over
# its baseline): above it a long pair's phase wraps more than once over its delay range and a reverberant side
# lobe competes with the source; its short neighbours carry those frequencies (pair_band_weights). On the
# calibration rooms it brings the 7-capsule arrays' median / mean error from 1.02 / 1.25 deg to 0.79 / 1.03
# (respeaker6p1; SRP-PHAT 1.10 / 1.32) and from 0.98 / 1.20 to 0.84 / 1.04 (minidsp_uma8; SRP-PHAT 1.10 / 1.43),
# and leaves the 4-capsule square (no pair longer than c / 5 kHz) as it was.
REFINE_PAIR_CYCLES = 1.0
# A linear array measures cos(angle from its axis) times a delay scale that reverberation shrinks (the diffuse
# field's GCC peaks at lag 0: broadside): LINEAR_SIGMA_SCALE^2 x the sandwich variance, + (LINEAR_SCALE_BIAS
# (1 - C) / C cot(phi))^2 with C the steered response's mean coherence, + LINEAR_DISAGREEMENT x (fit bearing -
# steered bearing)^2, + LINEAR_BEARING_FLOOR_DEG^2, all x (1 + LINEAR_RANGE_INFLATION ln(r_fit / 1 m)) for a fit
# range r_fit beyond 1 m (refined_bearing_var); below LINEAR_MIN_COHERENCE no fix. The fit's range reads the
# wavefront's curvature: a flat one (r_fit at the 15 m bound for talkers 1.2-2.2 m away) is a field where the
# reverberant part outweighs the direct sound, and there the calibration rooms' errors were twice the claims
# without the term (NEES/dof 2.0 for r_fit > 5 m, 0.15-0.4 below 1 m). Calibrated (calibrate_localization.py
# fit_linear, 32 talkers per room and RT60) for what the benchmark floor asks of one 8-talker run: the largest
# fraction of 800 seeded 8-talker draws from the calibration rooms (one room, 4 talkers per RT60) whose NEES per
# dof lies in [0.5, 2], ties to the smaller median sigma: 97.8 % (5/50/95 % of the draws' NEES/dof
# 0.62/1.07/1.64), against 94.6 % without the range term and 91.5 % for the previous calibration (worst cell
# |log NEES|, the planar 1.45 scale, a 1.5 deg floor that held broadside fixes at sigma 1.7 deg for errors of
# 0.2-0.8 deg). Even an exact Gaussian claim passes only ~82 % of 8-talker runs when a talker's blocks share one
# error (the mean of chi-square 8 dof / 8): the run's sample size, not the claim.
LINEAR_MIN_COHERENCE = 0.45
LINEAR_SIGMA_SCALE = 0.8
LINEAR_SCALE_BIAS = 0.1
LINEAR_DISAGREEMENT = 0.0
LINEAR_BEARING_FLOOR_DEG = 0.5
LINEAR_RANGE_INFLATION = 3.0
_THETA_GRID = np.deg2rad(np.arange(-180.0, 180.0, 1.0))
_RHO_GRID = np.array([0.0, 0.25, 0.5, 1.0])


@functools.lru_cache(maxsize=8)
def _ring_pairs(n_mics: int) -> np.ndarray:
    """(n_mics, 2) pairs (k, k + n/4): quarter-circle chords in every orientation."""
    k = np.arange(n_mics)
    return np.stack([k, (k + n_mics // 4) % n_mics], axis=1)


def array_mode(array: ArrayConfig, cfg: LocalizerConfig) -> str:
    """The selection rule for this array (selection.selection_mode): facing_half, informative or all."""
    return selection_mode(cfg.mic_selection, array.n_mics,
                          is_paper_ring(array.n_mics, array.positions_m is not None, array.layout, array.center_mic))


def _steering_key(array: ArrayConfig, pairs: np.ndarray, dz: float) -> tuple:
    return (array.sample_rate_hz, array.sound_speed_mps, mic_positions_local(array).tobytes(),
            np.ascontiguousarray(pairs).tobytes(), round(dz, 3))


def _steering_lags(array: ArrayConfig, pr: np.ndarray, dz: float, theta_rad=None, rho_inv_m=None) -> np.ndarray:
    """Predicted lags (samples) of the pairs pr (P, 2): (n_theta, n_rho, P) on the hypothesis grid, or
    (P,) of one hypothesis (theta_rad, rho_inv_m)."""
    mics = mic_positions_local(array)
    th = _THETA_GRID[:, None] if theta_rad is None else theta_rad
    rh = _RHO_GRID[None, :] if rho_inv_m is None else rho_inv_m
    return tdoa_polar_s(th, rh, mics[pr[:, 0]], mics[pr[:, 1]], array.sound_speed_mps, dz) * array.sample_rate_hz


# sparse steered-response operators, least recently used dropped first: one per (16 selected
# mics, pairing, emitter height, lag grid), ~3 MB each for the 120 pairs (2 weights per pair and
# hypothesis), so at most 64 (a walker circling the array at two heights)
_STEER_CACHE: OrderedDict = OrderedDict()
STEER_CACHE_MAX = 64


def _steering_operator(array: ArrayConfig, pairs: np.ndarray, dz: float, lags: np.ndarray):
    """Sparse steered-response operator (mcsp.steering_matrix) of the (theta, rho) grid, rows
    theta-major like ``_steering_lags``; cached per pairs and lag grid."""
    key = (_steering_key(array, pairs, dz), float(lags[0]), len(lags))
    A = _STEER_CACHE.get(key)
    if A is None:
        tau = _steering_lags(array, pairs, dz)
        A = steering_matrix(tau.reshape(-1, tau.shape[-1]), lags)
        _STEER_CACHE[key] = A
        while len(_STEER_CACHE) > STEER_CACHE_MAX:
            _STEER_CACHE.popitem(last=False)
    else:
        _STEER_CACHE.move_to_end(key)
    return A


def _band_slice(band_hz: tuple[float, float], nfft: int, fs: float) -> slice:
    """The rfft bins of band_hz (Hz) for nfft at fs."""
    lo = max(1, int(np.floor(band_hz[0] * nfft / fs)))
    return slice(lo, min(nfft // 2, int(np.ceil(band_hz[1] * nfft / fs))) + 1)


def _refine_cross_spectra(frames: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Frame-averaged cross-spectra (P, F) for the steered refinement: Hann-windowed frames plus the frames
    straddling each consecutive two (50 % overlap, Welch), which halves the periodogram's scatter of
    rectangular, disjoint frames. frames: (k, n_mics, N)."""
    N = frames.shape[-1]
    fr = frames.astype(np.float32)
    if fr.shape[0] > 1:
        fr = np.concatenate([fr, np.concatenate([fr[:-1, :, N // 2:], fr[1:, :, : N // 2]], axis=-1)])
    X, _ = spectra(fr * np.hanning(N).astype(np.float32))
    return averaged_cross_spectra(X, pairs)


def pair_band_weights(ma: np.ndarray, mb: np.ndarray, nfft: int, fs: float, c: float) -> np.ndarray | None:
    """(P, F) weights of the steered refinement: 1 where the bin's frequency is at most REFINE_PAIR_CYCLES c /
    |m_a - m_b| (the pair's own band), else 0; None without the limit (inf). ma, mb: (P, 2 or 3) m; c m/s."""
    if not np.isfinite(REFINE_PAIR_CYCLES):
        return None
    d = np.linalg.norm(np.asarray(ma, dtype=np.float64) - np.asarray(mb, dtype=np.float64), axis=1)
    f = np.arange(nfft // 2 + 1) * fs / nfft
    return (f[None, :] <= REFINE_PAIR_CYCLES * c / np.maximum(d, 1e-9)[:, None]).astype(np.float64)


def _wrap(a: float) -> float:
    return float(np.angle(np.exp(1j * a)))


def localize_frames(
    frames: np.ndarray,
    array: ArrayConfig,
    cfg: LocalizerConfig,
    t: float,
    nn_model=None,
    source_height_m: float | None = None,
    feature_pair_config: int | None = None,
    theta_hint_rad: float | None = None,
    source_class: str | None = "voiced",
    why: dict | None = None,
) -> Fix | None:
    """Localize one source from (k, n_mics, N) microphone-ordered frames (k > 1 averages).

    Returns a Fix stamped ``t`` or None when the pairs are incoherent (GCC peak below min_peak).
    feature_pair_config: also return the network input (8 delays of that Table 1 configuration,
    s) in ``attrs['nn_delays']`` (training data generation). theta_hint_rad: a recent bearing
    (sensor frame) of the same segment; selects the 16 mics directly (skips the ring pass).
    source_class: 'voiced' (emitter at cfg.source_height_m), 'impulsive' (cfg.impulsive_height_m)
    or None (unknown: source_height_m for the geometry, no echo range). source_height_m, when
    given, overrides the class height (the class is then known). why: a dict that receives
    ``reason`` when no fix is returned.
    """
    def no_fix(reason: str) -> None:
        if why is not None:
            why["reason"] = reason
        return None

    mode = array_mode(array, cfg)
    axis = linear_axis_rad(array) if mode != "facing_half" else None
    fs = float(array.sample_rate_hz)
    c = array.sound_speed_mps
    if source_height_m is not None:
        h, h_std = source_height_m, cfg.source_height_std_m
    elif source_class == "impulsive":
        h, h_std = cfg.impulsive_height_m, cfg.impulsive_height_std_m
    else:
        h, h_std = cfg.source_height_m, cfg.source_height_std_m
    height_known = source_height_m is not None or source_class in ("voiced", "impulsive")
    dz = h - array.height_m
    mics = mic_positions_sensor(array) if mode == "facing_half" else mic_positions_local(array)
    use_echo = (cfg.range_cue == "echo" and cfg.ceiling_height_m is not None and height_known and axis is None
                and mics.shape[1] == 2)
    dzk = rc.image_dz_m(h, array.height_m, cfg.ceiling_height_m) if use_echo else np.zeros(0)
    use_echo = use_echo and dzk.size > 0
    echo_span = (rc.max_echo_lag_samples(cfg.range_min_m, dz, dzk,
                                         array.diameter_m if mode == "facing_half" else aperture_m(array), c, fs)
                 if use_echo else 0.0)
    params = MCSPParams(cfg.rho, frames.shape[-1], (cfg.band_low_hz, cfg.band_high_hz),
                        average_spectrum=cfg.average_spectrum)
    energy = np.mean(frames.astype(np.float64) ** 2, axis=(0, 2))
    if not np.all(np.isfinite(energy)):
        return no_fix("non-finite samples")
    if not energy.min() > 0.0:
        return no_fix("a silent microphone (all-zero channel)")
    selected = (select_facing_energy(energy, array.n_mics // 2) if mode == "facing_half"
                else np.arange(array.n_mics))
    X, nfft = spectra(frames.astype(np.float32))
    sigma0 = cfg.tdoa_sigma_floor_samples / fs
    # passes: 'ring' = quarter-circle chords all around the ring (every orientation, no side
    # ambiguity) find the direction; 'near' = the configured pairs of the 16 facing it, searched
    # +-20 deg around it; 'full' = the configured pairs, full-circle search (no re-selection, or
    # a recent bearing given as hint selects the 16)
    if mode != "facing_half":
        passes = _any_array_passes(mode, theta_hint_rad, cfg.reselect_by_bearing)
    elif not cfg.reselect_by_bearing:
        passes = ["full"]
    elif theta_hint_rad is not None:
        selected = select_facing_bearing(mic_angles_rad(array), theta_hint_rad, array.n_mics // 2)
        passes = ["full"]
    else:
        passes = ["ring", "near"]
    fit = delays = peak = pairs = None
    second = (0.0, 0.0)
    ring_theta = 0.0
    any_pairs = all_pairs(array.n_mics)
    if mode == "informative" and passes == ["full"] and theta_hint_rad is not None:
        any_pairs = informative_pairs(mics, any_pairs, theta_hint_rad, cfg.informative_min_fraction)
    for kind in passes:
        pcfg = -1 if kind == "ring" else cfg.pair_config
        if mode != "facing_half":
            pairs = any_pairs
        else:
            pairs = _ring_pairs(array.n_mics) if kind == "ring" else pair_indices(selected, pcfg)
        ma, mb = mics[pairs[:, 0]], mics[pairs[:, 1]]
        lim = pair_max_delay_samples(mics, pairs, fs, c)
        cc, lags, lim_m = mcsp_gcc(X, nfft, pairs, lim, fs, params, average=True,
                                   lag_span_samples=0.0 if kind == "ring" else echo_span)
        cc = cc[0]
        theta0 = None
        if cfg.steered_search:
            # hypotheses (theta, rho): the sum of the pairs' GCC at their predicted lags
            A = _steering_operator(array, pairs, dz, lags)
            idx = np.arange(len(_THETA_GRID))
            if kind == "near":
                idx = np.flatnonzero(np.abs(np.angle(np.exp(1j * (_THETA_GRID - ring_theta)))) <= np.deg2rad(20.0))
                rows = (idx[:, None] * len(_RHO_GRID) + np.arange(len(_RHO_GRID))[None, :]).reshape(-1)
                score = (A[rows] @ cc.reshape(-1)).reshape(len(idx), len(_RHO_GRID))
            else:
                score = (A @ cc.reshape(-1)).reshape(len(idx), len(_RHO_GRID))
            it, ir = np.unravel_index(int(np.argmax(score)), score.shape)
            it = int(idx[it])
            theta0 = float(_THETA_GRID[it])
            if mode != "facing_half" and kind in ("coarse", "full"):
                second = second_peak(score.max(axis=1), it, axis)
            tau = _steering_lags(array, pairs, dz, _THETA_GRID[it], _RHO_GRID[ir])
            delays, peak = pick_delays(cc, lags, lim_m, fs, tau, cfg.pick_halfwidth_samples)
        else:
            delays, peak = pick_delays(cc, lags, lim_m, fs)
        if kind == "coarse":  # every pair found the direction: keep the pairs informative for it
            ring_theta = theta0 if theta0 is not None else solve_polar(
                delays, sigma0, ma, mb, c, cfg.range_min_m, cfg.range_max_m, None, dz_m=dz).theta_rad
            any_pairs = informative_pairs(mics, any_pairs, ring_theta, cfg.informative_min_fraction)
            continue
        if kind == "ring" and theta0 is not None:  # the steered bearing is enough to pick the 16
            ring_theta = theta0
            selected = select_facing_bearing(mic_angles_rad(array), ring_theta, array.n_mics // 2)
            continue
        fit = solve_polar(delays, sigma0, ma, mb, c, cfg.range_min_m, cfg.range_max_m, theta0, dz_m=dz,
                          scale_std=cfg.delay_scale_std)
        if kind == "ring":
            ring_theta = fit.theta_rad
            selected = select_facing_bearing(mic_angles_rad(array), ring_theta, array.n_mics // 2)
    mean_peak = float(np.mean(peak))
    if not np.isfinite(mean_peak) or mean_peak < cfg.min_peak:
        return no_fix("incoherent: mean GCC peak below min_peak")
    if second[0] >= cfg.max_second_peak_ratio:
        # a second direction nearly as strong (a reflection, a second talker): one Gaussian cannot say it
        return no_fix(f"ambiguous direction: a second steered peak {np.rad2deg(second[1]):+.0f} deg away "
                      f"at {second[0]:.2f} of the best")
    if not (np.all(np.isfinite(fit.residual_s)) and np.isfinite(fit.theta_rad) and np.isfinite(fit.rho_inv_m)):
        return no_fix("numerical failure: non-finite fit")
    rms_resid_samples = float(np.sqrt(np.mean(fit.residual_s**2))) * fs
    if rms_resid_samples > cfg.max_tdoa_sigma_samples:
        return no_fix("inconsistent delays: rms fit residual above max_tdoa_sigma_samples")
    ma, mb = mics[pairs[:, 0]], mics[pairs[:, 1]]
    cov_mode = cfg.covariance if cfg.covariance != "auto" else ("residual" if mode == "facing_half" else "coherence")
    sigma_p = None
    refined = None
    no_steered_max = False
    if cov_mode == "coherence":
        # each pair's delay variance from its own cross-spectrum (covariance.py), then a weighted refit
        lo = max(1, int(np.floor(cfg.band_low_hz * nfft / fs)))
        hi = min(nfft // 2, int(np.ceil(cfg.band_high_hz * nfft / fs)))
        G = averaged_cross_spectra(X, pairs) if X.shape[0] > 1 else X[0, pairs[:, 0]] * np.conj(X[0, pairs[:, 1]])
        var_smp = cov.pair_delay_var_samples2(G, delays * fs, nfft, slice(lo, hi + 1), cfg.rho,
                                              corr_bins=int(round(cfg.coherence_corr_hz * nfft / fs)))
        var_smp = var_smp + cfg.tdoa_sigma_floor_samples**2  # sampling floor per pair
        if not np.any(np.isfinite(var_smp)):
            return no_fix("incoherent: no pair's GCC peak has curvature")
        sigma_fit = np.sqrt(var_smp) / fs
        fit = solve_polar(delays, np.where(np.isfinite(sigma_fit), sigma_fit, 1.0), ma, mb, c, cfg.range_min_m,
                          cfg.range_max_m, fit.theta_rad, dz_m=dz, scale_std=cfg.delay_scale_std)
        # the pair's incoherence (1 - peak) / peak: what the reverberant field adds beyond the phase scatter
        # (a bias shared by the frames, invisible in the scatter; in the covariance, not in the weights)
        pk = np.clip(np.asarray(peak, dtype=np.float64), 1e-3, 1.0)
        sigma_p = np.sqrt(var_smp + (cfg.incoherence_sigma_samples * (1.0 - pk) / pk) ** 2) / fs
        if not (np.isfinite(fit.theta_rad) and np.isfinite(fit.rho_inv_m)):
            return no_fix("numerical failure: non-finite fit")
        sigma_s = float(np.sqrt(np.mean(sigma_p[np.isfinite(sigma_p)] ** 2)))
        if mode != "facing_half":
            # the all-pair steered response around the fit (srp_refine.py): its maximum and curvature
            th_r, var_r, coh_r = refine_bearing(
                _refine_cross_spectra(frames, pairs), _band_slice(REFINE_BAND_HZ, nfft, fs), nfft, fs, ma, mb, c,
                fit.theta_rad, fit.rho_inv_m, dz, fit.scale,
                corr_bins=int(round(cfg.coherence_corr_hz * nfft / fs)),
                weights=pair_band_weights(ma, mb, nfft, fs, c))
            if axis is not None and coh_r < LINEAR_MIN_COHERENCE:
                return no_fix(f"incoherent: steered coherence {coh_r:.2f} below {LINEAR_MIN_COHERENCE} (a linear "
                              "array's delays shrink toward broadside in a reverberant field)")
            # not finite: the fit sits where the all-pair response has no maximum (no curvature); unless the
            # geometry is degenerate (said below) the picked delays and the cross-spectra disagree, and the fit's
            # own Fisher variance would claim degrees for tens of degrees of error (a linear array's delays
            # pulled to broadside in a reverberant room): no fix
            no_steered_max = not (np.isfinite(var_r) and np.isfinite(th_r))
            if not no_steered_max:
                refined = (fit.theta_rad, th_r, var_r, coh_r)
    else:
        sigma_s = cov.tdoa_sigma_s(fit.residual_s, cfg.tdoa_sigma_floor_samples / fs)
    theta, rho = fit.theta_rad, fit.rho_inv_m
    if refined is not None:
        theta = refined[1]
    nn_cfg = nn_model.pair_config if nn_model is not None else feature_pair_config
    if mode != "facing_half":
        nn_cfg = None  # the network's 8 delays exist only for the paper's 16 facing microphones
    nn_delays = None
    if nn_cfg is not None:
        # the paper's 8 delays for the network, picked near the lags of the geometric solution
        pr = pair_indices(selected, nn_cfg)
        lim8 = pair_max_delay_samples(mics, pr, fs, c)
        cc8, lags8, lim8m = mcsp_gcc(X, nfft, pr, lim8, fs, params, average=True)
        pred = tdoa_polar_s(theta, rho, mics[pr[:, 0]], mics[pr[:, 1]], c, dz) * fit.scale * fs
        nn_delays, _ = pick_delays(cc8[0], lags8, lim8m, fs, pred, cfg.pick_halfwidth_samples)
    method = "geometric"
    P_nn = None
    if cfg.method == "nn" and nn_model is not None:
        xy = rotation(nn_model.arc_rotation_rad(selected, array)) @ nn_model.predict(nn_delays)
        r = float(np.clip(np.hypot(*xy), cfg.range_min_m, cfg.range_max_m))
        theta, rho = float(np.arctan2(xy[1], xy[0])), 1.0 / r
        # the network's validated error statistics, in (theta, rho); d rho = -rho * (dr / r)
        P_nn = np.diag([nn_model.sigma_bearing_rad**2, (rho * nn_model.sigma_range_rel) ** 2])
        method = "nn"
    # the Fisher information at the fit (its range block is published; a refined bearing brings its own
    # variance below, and a linear array's steered maximum may sit at endfire, where d tau / d theta = 0)
    th_J = fit.theta_rad if refined is not None else theta
    J = jacobian_polar(th_J, rho, ma, mb, c, dz)
    if cfg.delay_scale_std > 0:
        J = np.c_[J * fit.scale, tdoa_polar_s(th_J, rho, ma, mb, c, dz)]
    # pairs sharing microphones are not independent: the 16 signals carry 15 delays' worth
    n_eff = min(len(pairs), len(np.unique(pairs)) - 1) / cfg.variance_inflation
    if sigma_p is None:
        I = cov.fisher_information(J, np.full(len(pairs), sigma_s)) * (n_eff / len(pairs))
        try:
            P_polar = cov.polar_covariance(I, 1.0 / cfg.range_max_m, 1.0 / cfg.range_min_m, cfg.delay_scale_std)
        except np.linalg.LinAlgError as exc:
            return no_fix(f"bearing unobservable: singular Fisher information ({exc})")
        if not (np.all(np.isfinite(P_polar)) and P_polar[0, 0] > 0):
            return no_fix("numerical failure: non-finite covariance")
    else:
        n_par = 2 + (cfg.delay_scale_std > 0)
        infl = cov.residual_inflation(fit.residual_s, sigma_p, n_eff, n_par, cfg.residual_prior_dof)
        sigma_p = sigma_p * cfg.coherence_sigma_scale
        sigma_p = sigma_p * np.sqrt(infl)
        I = cov.fisher_information(J, sigma_p) * (n_eff / len(pairs))
        P_polar, reason = cov.safe_polar_covariance(I, 1.0 / cfg.range_max_m, 1.0 / cfg.range_min_m,
                                                    cfg.delay_scale_std)
        if P_polar is None:
            return no_fix(reason)
        if no_steered_max:
            return no_fix("inconsistent delays: the steered response has no maximum near the fit")
        if refined is not None:
            var_b = refined_bearing_var(refined[2], refined[3], theta, refined[0], axis, range_m=1.0 / rho)
            P_polar = np.array([[var_b, 0.0], [0.0, P_polar[1, 1]]])
        # aperture floor: capsule placement tolerance over the aperture (rad)
        P_polar = P_polar + np.diag([(array.position_tolerance_m / aperture_m(array)) ** 2, 0.0])
    if P_nn is not None:  # bearing: the better of geometry and network; range: the network's
        P_polar = np.diag([min(P_polar[0, 0], P_nn[0, 0]) + 0.0, P_nn[1, 1]])
    P_polar = P_polar + np.diag([np.deg2rad(cfg.bearing_floor_deg) ** 2, 0.0])
    echo = None
    if use_echo:
        # range from the floor / ceiling echoes at the fitted bearing (range_cues.py Eq. 1-2)
        echo = rc.echo_range(cc, lags, pairs, mics, theta, h, array.height_m, cfg.ceiling_height_m, c, fs,
                             cfg.range_min_m, min(cfg.echo_range_max_m, cfg.range_max_m), cfg.echo_sigma_samples,
                             height_std_m=h_std, min_prominence=cfg.echo_min_prominence,
                             max_second_ratio=cfg.echo_max_second_ratio,
                             height_search_m=cfg.echo_height_search_sigmas * h_std)
    attrs = {
        "energy_db": float(10 * np.log10(energy.mean() + 1e-20)),
        "gcc_peak": round(mean_peak, 4),
        "tdoa_sigma_samples": round(sigma_s * fs, 4),
        "range_m": round(1.0 / rho, 3),
        "delay_scale": round(fit.scale, 4),
        "bearing_std_rad": float(np.sqrt(P_polar[0, 0])),
        "method": method,
        "n_frames": int(frames.shape[0]),
        "arc_start": int(selected[0]),
    }
    if refined is not None:
        attrs.update(fit_bearing_rad=float(_wrap(refined[0])), steered_coherence=round(float(refined[3]), 3),
                     steered_var_rad2=float(refined[2]))
    if mode != "facing_half":
        attrs.update(n_pairs=int(len(pairs)), n_mics_used=int(len(np.unique(pairs))), selection=mode,
                     second_peak_ratio=round(second[0], 3), second_peak_offset_rad=round(second[1], 4))
    if axis is not None:
        # front-back: the source and its mirror across the array axis give the same delays; publish
        # the one CCW of the axis (the "front"), say so, and give the other
        if np.sin(theta - axis) < 0:
            theta = 2.0 * axis - theta
        if "fit_bearing_rad" in attrs and np.sin(attrs["fit_bearing_rad"] - axis) < 0:
            attrs["fit_bearing_rad"] = _wrap(2.0 * axis - attrs["fit_bearing_rad"])
        attrs.update(front_back_ambiguous=True, mirror_bearing_rad=_wrap(2.0 * axis - theta),
                     array_axis_rad=_wrap(axis))
        return Fix(t, "bearing", np.array([_wrap(theta)]), np.array([[P_polar[0, 0]]]), attrs)
    if nn_delays is not None and feature_pair_config is not None:
        attrs["nn_delays"] = nn_delays
    attrs["source_class"] = source_class if source_height_m is None else "given"
    if echo is not None:
        attrs.update(echo_range_m=round(echo.r_m, 3), echo_prominence=round(echo.prominence, 2),
                     echo_second_ratio=round(echo.second_ratio, 3))
    if echo is not None and echo.ok:
        # sigma_r: echo lag noise through |dT/dr|, plus the emitter-height uncertainty (dr/dz)
        r_e, sigma_r = echo.r_m, float(np.hypot(echo.sigma_r_m, cfg.echo_range_floor_m))
        rho_e = 1.0 / r_e
        P_e = np.diag([P_polar[0, 0], (sigma_r * rho_e**2) ** 2])  # d rho = -dr / r^2
        attrs.update(range_m=round(r_e, 3), range_std_m=round(sigma_r, 4), range_cue="echo",
                     echo_height_m=round(echo.height_m, 3))
        xy = np.array([np.cos(theta), np.sin(theta)]) * r_e
        P_xy = cov.polar_to_xy_cov(theta, rho_e, P_e)
        return Fix(t, "position", np.asarray(sensor_to_site(xy, array), dtype=np.float64),
                   cov.rotate_cov(P_xy, array.heading_rad), attrs)
    at_bound = not (1.1 * cfg.range_min_m < 1.0 / rho < 0.9 * cfg.range_max_m)
    if not at_bound and cov.range_observable(rho, P_polar, cfg.max_rel_range_std):
        P_xy = cov.polar_to_xy_cov(theta, rho, P_polar)
        xy = np.array([np.cos(theta), np.sin(theta)]) / rho
        z = sensor_to_site(xy, array)
        return Fix(t, "position", np.asarray(z, dtype=np.float64), cov.rotate_cov(P_xy, array.heading_rad), attrs)
    return Fix(t, "bearing", np.array([_wrap(theta)]), np.array([[P_polar[0, 0]]]), attrs)


def refined_bearing_var(var_steered_rad2: float, coherence: float, theta_rad: float, theta_fit_rad: float,
                        axis_rad: float | None, sigma_scale: float | None = None, scale_bias: float | None = None,
                        disagreement: float | None = None, floor_deg: float | None = None,
                        range_m: float | None = None, range_inflation: float | None = None) -> float:
    """Bearing variance (rad^2) of a steered-refined fix of an array other than the 32-ring (before the aperture
    and bearing floors): sigma_scale^2 x the sandwich variance of the steered maximum (srp_refine.py), and for a
    linear array (axis_rad given) the broadside pull (scale_bias (1 - C) / C cot(phi))^2, phi = theta - axis, C
    the steered coherence, + disagreement x (theta - theta_fit)^2 + floor^2, all x (1 + range_inflation
    max(0, ln(range_m / 1 m))) with range_m the hyperbolic fit's range (a flat wavefront: the reverberant field
    outweighs the direct sound; no inflation when range_m is None). The constants default to REFINE_SIGMA_SCALE
    (planar) or LINEAR_SIGMA_SCALE and LINEAR_* (linear); tests/benchmarks/calibrate_localization.py passes its
    candidates."""
    if sigma_scale is None:
        sigma_scale = REFINE_SIGMA_SCALE if axis_rad is None else LINEAR_SIGMA_SCALE
    var = sigma_scale**2 * var_steered_rad2
    if axis_rad is None:
        return float(var)
    scale_bias = LINEAR_SCALE_BIAS if scale_bias is None else scale_bias
    disagreement = LINEAR_DISAGREEMENT if disagreement is None else disagreement
    floor_deg = LINEAR_BEARING_FLOOR_DEG if floor_deg is None else floor_deg
    range_inflation = LINEAR_RANGE_INFLATION if range_inflation is None else range_inflation
    phi = theta_rad - axis_rad
    coh = max(coherence, 1e-3)
    cot = abs(np.cos(phi)) / max(abs(np.sin(phi)), 1e-3)
    var += ((scale_bias * (1.0 - coh) / coh) * cot) ** 2
    var += disagreement * _wrap(theta_rad - theta_fit_rad) ** 2
    var += np.deg2rad(floor_deg) ** 2
    if range_m is not None and range_m > 1.0:
        var *= 1.0 + range_inflation * float(np.log(range_m))
    return float(var)


def second_peak(score_theta: np.ndarray, i_best: int, axis_rad: float | None) -> tuple[float, float]:
    """The strongest other direction of a steered response over the bearing grid _THETA_GRID.

    score_theta: (n_theta,) steered response (002 Eq. 4 summed over pairs), i_best its maximum. The main
    lobe is the run of decreasing scores on both sides of the best; outside it the largest local maximum
    gives (ratio, offset): its height over the best's, both above the response's median, and its bearing
    minus the best's (rad). A linear array's mirror image (its own lobe at 2 axis - theta) is not a
    second direction. (0, 0) when there is none."""
    s = np.asarray(score_theta, dtype=np.float64)
    n = len(s)
    base = float(np.median(s))
    top = s[i_best] - base
    if not top > 0:
        return 0.0, 0.0
    # main lobe: the run above half the peak (over the median) around the best, widened by half its width
    half = s - base >= 0.5 * top
    w = 0
    while w < n // 2 and half[(i_best + w + 1) % n] and half[(i_best - w - 1) % n]:
        w += 1
    lo_run = hi_run = 0
    while lo_run < n // 2 and half[(i_best - lo_run - 1) % n]:
        lo_run += 1
    while hi_run < n // 2 and half[(i_best + hi_run + 1) % n]:
        hi_run += 1
    ex = int(np.ceil(1.5 * max(lo_run, hi_run))) + 5
    d = np.abs(np.arange(n) - i_best)
    inlobe = np.minimum(d, n - d) <= ex
    locmax = (s >= np.roll(s, 1)) & (s >= np.roll(s, -1)) & ~inlobe
    if axis_rad is not None:
        mirror = np.angle(np.exp(1j * (2 * axis_rad - _THETA_GRID[i_best])))
        near = np.abs(np.angle(np.exp(1j * (_THETA_GRID - mirror)))) <= np.deg2rad(10.0)
        locmax &= ~near
    if not locmax.any():
        return 0.0, 0.0
    j = int(np.flatnonzero(locmax)[np.argmax(s[locmax])])
    return float(max(s[j] - base, 0.0) / top), float(np.angle(np.exp(1j * (_THETA_GRID[j] - _THETA_GRID[i_best]))))


def _any_array_passes(mode: str, theta_hint_rad: float | None, reselect: bool) -> list[str]:
    """Passes of a non-paper array: 'all' = one full-circle search on every pair; 'informative' = a
    'coarse' full-circle search on every pair, then the informative pairs 'near' its bearing (a recent
    bearing as hint: the informative pairs of the hint, one full search)."""
    if mode == "all" or not reselect or theta_hint_rad is not None:
        return ["full"]
    return ["coarse", "near"]


def sound_class(n_segment_frames: int, spread_s: float, cfg: LocalizerConfig) -> str | None:
    """Emitter class of a localization window, which fixes its height (and so the echo range).

    n_segment_frames: active frames of its activity segment so far; spread_s: power-weighted time
    spread of the window (timing.window_time). 'impulsive' (a footstep: a short segment whose power
    sits in one instant), 'voiced' (a long segment: speech), None (unknown: a short segment that is
    not a click). With cfg.impulsive_max_frames == 0 every sound is 'voiced' at source_height_m
    (the caller asserts the height). Meaningful for frame strategies 'average' and 'max_energy',
    which see the segment's length before localizing; 'first' / 'every' give None when on."""
    if cfg.impulsive_max_frames == 0:
        return "voiced"
    if cfg.frame_strategy in ("first", "every"):
        return None
    if n_segment_frames <= cfg.impulsive_max_frames and spread_s <= cfg.impulsive_max_spread_s:
        return "impulsive"
    if n_segment_frames >= cfg.voiced_min_frames:
        return "voiced"
    return None


def _fix_bearing(fix: Fix, array: ArrayConfig) -> float:
    """Sensor-frame bearing (rad) of a fix of either kind."""
    if fix.kind == "bearing":
        return float(fix.z[0])
    return float(np.arctan2(*(site_to_sensor(fix.z, array))[::-1]))


class Localizer:
    """Streaming localization: feed blocks in capture order, get fixes (state across blocks)."""

    def __init__(self, array: ArrayConfig, cfg: LocalizerConfig | None = None, nn_model=None):
        self.array = array
        self.cfg = cfg or LocalizerConfig()
        if self.cfg.method == "nn" and nn_model is None:
            if not self.cfg.nn_model:
                raise ValueError("nn_model: method 'nn' needs a model file (dps acoustic train)")
            from agents.acoustic.localization.nn import load_model

            nn_model = load_model(self.cfg.nn_model, array)
        if self.cfg.method == "nn" and array_mode(array, self.cfg) != "facing_half":
            raise ValueError("method: 'nn' needs the paper's kind of ring (16 facing microphones of a uniform "
                             f"circle); array {array.array_id!r} localizes with mic_selection "
                             f"{array_mode(array, self.cfg)!r}, use method 'geometric'")
        self.nn_model = nn_model
        self.fs = float(array.sample_rate_hz)
        self.N = self.cfg.frame_len
        self.hop = self.cfg.hop or self.N
        self.floor = NoiseFloor(threshold_db=self.cfg.threshold_db, frame_s=self.hop / self.fs)
        self._buf = np.zeros((array.n_mics, 0), dtype=np.float32)
        self._buf_t: float | None = None
        self._end_t = 0.0  # capture time expected for the next block
        self._pending: list[tuple[float, float, np.ndarray]] = []
        self._pend_seg = -1
        self._count_seg = -1  # segment whose active frames _seg_count counts (sound_class)
        self._seg_count = 0
        self._win_t0 = 0.0
        self._last_t = -np.inf
        self._last_bearing = 0.0
        self._last_range = (-np.inf, 0.0)  # (t, range m) of the last fix with a measured range
        self.frames_seen = 0
        self.frames_active = 0
        self.fixes = 0
        self.rejected = 0
        self.no_fix: Counter = Counter()  # why a localization window gave no fix (reason -> count)
        self.last_no_fix = ""
        self.gaps = 0

    def _emit(self, items) -> Fix | None:
        frames = np.stack([f for _, _, f in items])
        t, sigma_t = window_time(np.array([t for t, _, _ in items]), frames, self.fs,
                                 (self.cfg.band_low_hz, self.cfg.band_high_hz), self.cfg.rho)
        hint = self._last_bearing if t - self._last_t <= self.cfg.hint_max_age_s else None
        n_seg = self._seg_count if self._count_seg == self._pend_seg else len(items)
        cls = sound_class(n_seg, sigma_t, self.cfg)
        why: dict = {}
        try:
            with np.errstate(all="ignore"):
                fix = localize_frames(frames, self.array, self.cfg, t, self.nn_model, theta_hint_rad=hint,
                                      source_class=cls, why=why)
        except (np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError) as exc:
            # "no fix for this block, reason X": a numerical failure never leaves the localizer
            fix, why["reason"] = None, f"numerical failure: {type(exc).__name__}: {exc}"
        if fix is not None and not (np.all(np.isfinite(fix.z)) and np.all(np.isfinite(fix.R))):
            fix, why["reason"] = None, "numerical failure: non-finite fix"
        if fix is None:
            self.rejected += 1
            self.last_no_fix = why.get("reason", "no fix")
            self.no_fix[self.last_no_fix.split(" (")[0]] += 1
            return None
        self.fixes += 1
        theta = _fix_bearing(fix, self.array)
        c = self.cfg
        if t - self._last_t <= c.rate_max_age_s:
            rate = bearing_rate(theta, t, self._last_bearing, self._last_t, np.deg2rad(c.max_bearing_rate_dps))
        else:
            rate = np.deg2rad(c.bearing_rate_prior_dps)
        var = motion_bearing_var(c.motion_spread_factor * rate, float(np.hypot(sigma_t, c.stamp_sigma_s)))
        fix.R = add_bearing_var(fix.kind, fix.z, fix.R, np.array([self.array.x_m, self.array.y_m]), var)
        fix.attrs["t_spread_s"] = round(sigma_t, 4)
        fix.attrs["segment_frames"] = int(n_seg)
        fix.attrs["bearing_rate_dps"] = round(float(np.rad2deg(rate)), 2)
        fix.attrs["bearing_std_rad"] = float(np.sqrt(fix.attrs["bearing_std_rad"] ** 2 + var))
        if fix.kind == "position":
            # the ranges mixed in the window: range rate x time spread along the line of sight
            r = float(fix.attrs["range_m"])
            t_r, r_prev = self._last_range
            rr = (range_rate(r, t, r_prev, t_r, c.max_range_rate_mps) if t - t_r <= c.rate_max_age_s
                  else c.range_rate_prior_mps)
            var_r = (c.motion_spread_factor * rr * float(np.hypot(sigma_t, c.stamp_sigma_s))) ** 2
            fix.R = add_range_var(fix.z, fix.R, np.array([self.array.x_m, self.array.y_m]), var_r)
            fix.attrs["range_rate_mps"] = round(rr, 3)
            if "range_std_m" in fix.attrs:
                fix.attrs["range_std_m"] = round(float(np.sqrt(fix.attrs["range_std_m"] ** 2 + var_r)), 4)
            self._last_range = (t, r)
        self._last_t = t
        self._last_bearing = theta
        return fix

    def _flush(self) -> list[Fix]:
        out: list[Fix] = []
        p, self._pending = self._pending, []
        if not p:
            return out
        s = self.cfg.frame_strategy
        if s == "max_energy":
            out.append(self._emit([max(p, key=lambda it: it[1])]))
        elif s == "average":
            out.append(self._emit(p))
        return [f for f in out if f is not None]

    def process(self, block: np.ndarray, t_capture: float) -> list[Fix]:
        """block: (n_mics, n) microphone-ordered float; t_capture: time of its first sample (s)."""
        if block.ndim != 2 or block.shape[0] != self.array.n_mics:
            raise ValueError(f"block: shape {block.shape}, expected ({self.array.n_mics}, n)")
        out: list[Fix] = []
        if self._buf_t is not None and abs(t_capture - self._end_t) > self.cfg.max_block_gap_s:
            # dropped or late audio (overloaded source, clock step): no frame or window spans it
            self.gaps += 1
            out += self._flush()
            self._pend_seg = -1
            self._buf = self._buf[:, :0]
        if self._buf_t is None or self._buf.shape[1] == 0:
            self._buf_t = t_capture
        self._buf = np.concatenate([self._buf, block.astype(np.float32)], axis=1)
        self._end_t = t_capture + block.shape[1] / self.fs
        n_frames = max(0, (self._buf.shape[1] - self.N) // self.hop + 1)
        if n_frames == 0:
            return out
        # (n_frames, n_mics, N) view of the buffer (no copy; kept frames are copied below)
        frames = np.lib.stride_tricks.sliding_window_view(self._buf, self.N, axis=1)[:, :: self.hop][:, :n_frames]
        frames = frames.transpose(1, 0, 2)
        e_db = frame_energy_db(frames)
        active, seg, is_open = self.floor.update(e_db)
        self.frames_seen += n_frames
        s = self.cfg.frame_strategy
        for i in range(n_frames):
            t_i = self._buf_t + (i * self.hop) / self.fs
            if not active[i]:
                if not is_open[i] and self._pending:
                    out += self._flush()
                continue
            self.frames_active += 1
            new_window = seg[i] != self._pend_seg or t_i - self._win_t0 >= self.cfg.window_s
            if new_window:
                out += self._flush()
                self._pend_seg, self._win_t0 = int(seg[i]), t_i
            if seg[i] != self._count_seg:
                self._count_seg, self._seg_count = int(seg[i]), 0
            self._seg_count += 1
            if new_window:
                if s == "first":
                    f = self._emit([(t_i, e_db[i], frames[i])])
                    if f is not None:
                        out.append(f)
            if s == "every":
                f = self._emit([(t_i, e_db[i], frames[i])])
                if f is not None:
                    out.append(f)
            elif s in ("max_energy", "average"):
                self._pending.append((t_i, float(e_db[i]), frames[i].copy()))
        consumed = n_frames * self.hop
        self._buf = self._buf[:, consumed:]
        self._buf_t += consumed / self.fs
        return out

    def finish(self) -> list[Fix]:
        """Flush the pending window at end of stream."""
        return self._flush()
