"""Measurement covariance from TDOA noise through the array geometry (Fisher information).

With independent pair delays tau_p ~ N(tau_p(theta, rho), sigma_p^2) (002 Table 1 pairs are
disjoint, so the noise is independent across pairs) the Fisher information of the inverse-range
polar state (theta, rho) is
    I = J' diag(1/sigma^2) J,        J = d tau / d(theta, rho)            (P x 2)
and its inverse is the Cramer-Rao covariance. A 30 cm array measures bearing well and inverse
range poorly, so the two separate naturally. Range is declared observable when the relative
range std sigma_rho / rho is below a threshold; then the published detection is a 'position'
with R = Jp P Jp' (Jp: d(x, y)/d(theta, rho)), else a 'bearing' with R = P_theta_theta.

The per-pair TDOA std is a configured floor (calibrated on reverberant simulations) combined with
the fit residual (chi-square with P-2 dof) so that a frame with inconsistent delays publishes a
proportionally larger covariance.

Any other array (issue 21, ``covariance: coherence``): each pair's delay variance comes from its own
frame-averaged cross-spectrum (``pair_delay_var_samples2``: the scatter of the phases about the
fitted delay over the sharpness of the GCC peak), the fit residual inflates them when the pairs
disagree more than they claim (``residual_inflation``), the pairs count as at most M - 1 independent
delays, and a floor from the sampling (the TDOA floor per pair) and the aperture (capsule placement
tolerance / aperture) stays under the bearing. Singular or non-finite information is a "no fix"
(``safe_polar_covariance``), never an exception.
"""

from __future__ import annotations

import numpy as np


def fisher_information(J: np.ndarray, sigma_s: np.ndarray) -> np.ndarray:
    """I = J' diag(1/sigma^2) J.  J: (P, k); sigma_s: (P,) seconds. Returns (k, k)."""
    return (J.T / sigma_s**2) @ J


def polar_covariance(I: np.ndarray, rho_lo: float, rho_hi: float, scale_std: float = 0.0) -> np.ndarray:
    """Covariance of (theta, rho) from Fisher information plus the priors, nuisance marginalised.

    I: (2, 2) for (theta, rho) or (3, 3) for (theta, rho, kappa) with the delay-scale nuisance
    kappa ~ N(1, scale_std^2). The range prior is the uniform rho in [rho_lo, rho_hi] as a Gaussian
    of the same variance, so an unobservable range gives a finite, honest (huge) rho variance.
    Returns the (2, 2) block of the inverse (marginal covariance of theta, rho).
    """
    k = I.shape[0]
    prior = np.zeros((k, k))
    prior[1, 1] = 12.0 / (rho_hi - rho_lo) ** 2
    if k == 3:
        prior[2, 2] = 1.0 / scale_std**2
    return np.linalg.inv(I + prior)[:2, :2]


def polar_to_xy_cov(theta_rad: float, rho_inv_m: float, P_polar: np.ndarray) -> np.ndarray:
    """Covariance of p = (cos theta, sin theta)/rho from that of (theta, rho): Jp P Jp'. (2, 2)."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    r = 1.0 / rho_inv_m
    Jp = np.array([[-s * r, -c * r * r], [c * r, -s * r * r]])
    P = Jp @ P_polar @ Jp.T
    return 0.5 * (P + P.T)


def rotate_cov(P: np.ndarray, heading_rad: float) -> np.ndarray:
    """Sensor-frame 2x2 covariance -> site frame: Rot P Rot'."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    Rm = np.array([[c, -s], [s, c]])
    return Rm @ P @ Rm.T


def tdoa_sigma_s(
    residual_s: np.ndarray, sigma_floor_s: float, n_params: int = 2, prior_dof: float = 4.0
) -> float:
    """Per-pair TDOA std (s): the floor blended with the residual RMS (scaled-inverse-chi2 update).

    sigma^2 = (nu0 sigma0^2 + sum r^2) / (nu0 + P - n_params)
    """
    P = residual_s.shape[0]
    dof = max(P - n_params, 0)
    s2 = (prior_dof * sigma_floor_s**2 + float((residual_s**2).sum())) / (prior_dof + dof)
    return float(np.sqrt(max(s2, sigma_floor_s**2)))


def range_observable(rho_inv_m: float, P_polar: np.ndarray, max_rel_range_std: float) -> bool:
    """True when sigma_rho / rho <= max_rel_range_std (range std relative to range, 1st order)."""
    return bool(np.sqrt(P_polar[1, 1]) / rho_inv_m <= max_rel_range_std)


def nees(err: np.ndarray, P: np.ndarray) -> float:
    """Normalised estimation error squared e' P^-1 e (chi-square with dim(e) dof if consistent)."""
    err = np.atleast_1d(err)
    return float(err @ np.linalg.solve(np.atleast_2d(P), err))


def pair_delay_var_samples2(G: np.ndarray, tau_samples: np.ndarray, nfft: int, band_bins: slice,
                            rho: float = 1.0, corr_bins: int = 0) -> np.ndarray:
    """Variance (samples^2) of each pair's GCC peak delay, from its cross-spectrum (002 Eq. 4-5).

    G: (P, F) frame-averaged cross-spectra X_a conj(X_b); tau_samples: (P,) the picked delays (GCC
    peak lags, samples, sign of mcsp.py); band_bins: the GCC band. With the MCSP weights
    W_b = G_b / |G_b|^rho = |W_b| exp(j phi_b), omega_b = 2 pi b / nfft and the phase residuals
    eps_b = phi_b + omega_b tau (0 for a clean delay), the peak R(tau) = sum_b |W_b| cos(eps_b)
    moves by -R'/R'' under the phase noise, whose sandwich estimate is
        var(tau) = sum_b |W_b|^2 omega_b^2 sin^2(eps_b) / (sum_b |W_b| omega_b^2 cos(eps_b))^2
    (numerator: the scatter of the phases, the frame's incoherence; denominator: the peak's
    sharpness). inf where the peak has no curvature (a pair that says nothing). Returns (P,)."""
    k = np.arange(G.shape[-1])[band_bins]
    om = 2.0 * np.pi * k / nfft
    Gb = G[:, band_bins]
    mag = np.abs(Gb)
    w = mag ** (1.0 - rho) if rho != 1.0 else np.ones_like(mag)
    w = w / (w.max(axis=1, keepdims=True) + 1e-30)
    eps = np.angle(Gb) + om[None, :] * np.asarray(tau_samples, dtype=np.float64)[:, None]
    sc = w * om[None, :] * np.sin(eps)  # per-bin score of the peak position
    num = (sc**2).sum(axis=1)
    for lag in range(1, min(corr_bins, sc.shape[1] - 1) + 1):
        # neighbouring bins are not independent (reverberation's phase ripple spans several bins, the
        # frame window couples neighbours): Newey-West (Bartlett) long-run variance over frequency
        num = num + 2.0 * (1.0 - lag / (corr_bins + 1.0)) * (sc[:, lag:] * sc[:, :-lag]).sum(axis=1)
    num = np.maximum(num, 0.0)
    den = (w * om[None, :] ** 2 * np.cos(eps)).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(den > 0, num / np.where(den > 0, den, 1.0) ** 2, np.inf)
    return v


def residual_inflation(residual_s: np.ndarray, sigma_s: np.ndarray, n_independent: float, n_params: int,
                       prior_dof: float = 4.0) -> float:
    """Scale of the pair variances from the fit residual: (nu0 + chi2) / (nu0 + dof), chi2 = sum (r / sigma)^2
    scaled to the independent delays, dof = independent delays - parameters (a scaled-inverse-chi2 update of
    a prior scale 1 worth nu0 = prior_dof observations): pairs disagreeing more than their variances claim
    widen them all alike, agreeing better narrows them; 1 without spare dof."""
    P = len(residual_s)
    dof = max(n_independent - n_params, 0.0)
    if P == 0 or dof <= 0:
        return 1.0
    fin = np.isfinite(sigma_s)
    chi2 = float(np.sum((residual_s[fin] / sigma_s[fin]) ** 2)) * (n_independent / P)
    return (prior_dof + chi2) / (prior_dof + dof)


def safe_polar_covariance(I: np.ndarray, rho_lo: float, rho_hi: float, scale_std: float = 0.0,
                          max_cond: float = 1e12) -> tuple[np.ndarray | None, str]:
    """``polar_covariance`` that answers (None, reason) instead of raising: singular or ill-conditioned
    information (the bearing unobservable: all pairs end-on, a degenerate pair geometry) or a non-finite
    result. Returns (P (2, 2), "") on success."""
    if not np.all(np.isfinite(I)):
        return None, "non-finite Fisher information"
    if I[0, 0] <= 0.0 or I[0, 0] < 1e-12 * max(float(np.abs(I).max()), 1e-300):
        return None, "bearing unobservable: singular Fisher information (degenerate pair geometry)"
    k = I.shape[0]
    prior = np.zeros((k, k))
    prior[1, 1] = 12.0 / (rho_hi - rho_lo) ** 2
    if k == 3:
        prior[2, 2] = 1.0 / scale_std**2
    A = I + prior
    d = np.sqrt(np.abs(np.diag(A))) + 1e-300
    An = A / np.outer(d, d)  # equilibrated: the condition number of the geometry, not of the units
    try:
        if np.linalg.cond(An) > max_cond:
            return None, "bearing unobservable: singular Fisher information (degenerate pair geometry)"
        P = (np.linalg.inv(An) / np.outer(d, d))[:2, :2]
    except np.linalg.LinAlgError as exc:
        return None, f"singular Fisher information ({exc})"
    if not np.all(np.isfinite(P)) or P[0, 0] <= 0.0 or P[1, 1] <= 0.0:
        return None, "non-finite covariance"
    return 0.5 * (P + P.T), ""
