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
