"""Bearing refinement on the steered response of every pair, and its variance from the response's curvature.

Small arrays (issue 21: 4-8 capsules, a few cm) pick each pair's GCC peak with a fraction of a sample to
spare, and the hyperbolic fit on those picked delays (geometric.py) carries each pick's error. The
steered-response power of all pairs (SRP-PHAT, the peers' strength) reads the whole cross-spectrum of
every pair at once. Frequency-domain, with the PHAT weights W_pb = G_pb / |G_pb| of the frame-averaged
cross-spectra G (002 Eq. 4-5, rho = 1) and omega_b = 2 pi b / nfft:

    S(theta) = sum_p sum_b |W_pb| cos(eps_pb(theta)),   eps_pb = arg G_pb + omega_b fs tau_p(theta, rho)

(the GCC of every pair at its predicted lag, summed: the steered response of 002 Eq. 4 over pairs,
tau_p of 002 Eq. 6). Newton steps from the fit's bearing find its maximum:
    S'  = -sum_pb |W| omega fs tau'_p sin(eps),   S'' ~ -sum_pb |W| (omega fs tau'_p)^2 cos(eps)
and the maximum's variance is the sandwich of an M-estimator (Huber):
    var(theta) = V / S''^2,   V = long-run variance over frequency of s_b = sum_p |W_pb| omega_b fs tau'_p sin(eps_pb)
summing over pairs first (pairs sharing microphones are correlated, the per-bin sum carries it) and
Newey-West (Bartlett) weights over neighbouring bins (reverberation's phase ripple spans several bins).
The response's curvature sets the denominator (a sharp peak, a well-determined bearing), the scatter of
the phases about the steered delays the numerator (the frame's incoherence).
"""

from __future__ import annotations

import numpy as np

from agents.acoustic.localization.geometric import tdoa_jacobian_polar


def _terms(phase: np.ndarray, mag: np.ndarray, om_fs: np.ndarray, theta: float, rho: float, ma, mb, c, dz, scale):
    tau, J = tdoa_jacobian_polar(theta, rho, ma, mb, c, dz)
    tau, dtau = tau * scale, J[:, 0] * scale
    eps = phase + om_fs[None, :] * tau[:, None]
    g = om_fs[None, :] * dtau[:, None]  # d eps / d theta  (P, B)
    return eps, g, float((mag * np.cos(eps)).sum())


def _coherence(eps: np.ndarray, live: np.ndarray) -> float:
    """Mean cos of the phase residuals over the pair-bins with power (PHAT's S / count, whatever the weights)."""
    return float((live * np.cos(eps)).sum() / max(float(live.sum()), 1.0))


def refine_bearing(G: np.ndarray, band_bins: slice, nfft: int, fs_hz: float, ma: np.ndarray, mb: np.ndarray,
                   c_mps: float, theta0_rad: float, rho_inv_m: float, dz_m: float = 0.0, scale: float = 1.0,
                   corr_bins: int = 0, max_step_rad: float = np.deg2rad(3.0),
                   n_iter: int = 6, weights: np.ndarray | None = None) -> tuple[float, float, float]:
    """Maximum of the all-pair steered response S(theta) near theta0 and its variance (module docstring).

    G: (P, F) frame-averaged cross-spectra of the pairs (ma, mb: (P, 2 or 3) sensor-frame microphone
    positions, m); band_bins: the bins used; rho_inv_m, dz_m, scale: the fit's inverse range, source
    height over the array and delay scale (held). Returns (theta_rad, var_rad2, PHAT's S at the maximum /
    number of pair-bins: its mean cos, 1 for a perfectly coherent field); var inf when the response has no
    curvature there (theta then theta0). weights: (P, F) non-negative weight of each pair-bin in place of
    PHAT's 1 (|W_pb| above; localize.pair_band_weights: 0 above a pair's own band); the sandwich holds for
    any weights fixed before the search."""
    k = np.arange(G.shape[-1])[band_bins]
    om_fs = 2.0 * np.pi * k / nfft  # rad per sample of delay; delays below are in samples
    Gb = G[:, band_bins]
    phase = np.angle(Gb)
    mag = (np.abs(Gb) > 0).astype(np.float64)  # PHAT: every bin with any power weighs 1
    live = mag.copy()
    if weights is not None:
        mag = mag * np.asarray(weights, dtype=np.float64)[:, band_bins]
    ma, mb = np.asarray(ma, dtype=np.float64), np.asarray(mb, dtype=np.float64)
    cs = c_mps / fs_hz  # delays in samples: tdoa (s) * fs = tdoa with c in m/sample
    theta = float(theta0_rad)
    eps, g, s = _terms(phase, mag, om_fs, theta, rho_inv_m, ma, mb, cs, dz_m, scale)
    for _ in range(n_iter):
        d1 = -float((mag * g * np.sin(eps)).sum())
        d2 = -float((mag * g**2 * np.cos(eps)).sum())
        if not d2 < 0:
            break
        step = float(np.clip(-d1 / d2, -max_step_rad, max_step_rad))
        cand = theta + step
        eps_c, g_c, s_c = _terms(phase, mag, om_fs, cand, rho_inv_m, ma, mb, cs, dz_m, scale)
        while s_c < s and abs(step) > 1e-6:  # backtrack: never leave the peak's hill
            step *= 0.5
            cand = theta + step
            eps_c, g_c, s_c = _terms(phase, mag, om_fs, cand, rho_inv_m, ma, mb, cs, dz_m, scale)
        if s_c < s:
            break
        theta, eps, g, s = cand, eps_c, g_c, s_c
        if abs(step) < 1e-5:
            break
    d2 = -float((mag * g**2 * np.cos(eps)).sum())
    if not d2 < 0:
        return float(theta0_rad), float("inf"), _coherence(eps, live)
    sb = (mag * g * np.sin(eps)).sum(axis=0)  # (B,) per-bin score, pairs summed
    v = float(sb @ sb)
    for lag in range(1, min(corr_bins, len(sb) - 1) + 1):
        v += 2.0 * (1.0 - lag / (corr_bins + 1.0)) * float(sb[lag:] @ sb[:-lag])
    return theta, max(v, 0.0) / d2**2, _coherence(eps, live)
