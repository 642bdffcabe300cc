"""Hyperbolic least squares (002 Eq. 6) and the Fisher covariance against exact geometry."""

import numpy as np
import pytest

from agents.acoustic.localization import covariance as cov
from agents.acoustic.array import circular_positions
from agents.acoustic.localization.geometric import solve_polar, tdoa_eq6_samples, tdoa_polar_s, tdoa_xy_s
from agents.acoustic.localization.selection import pair_indices, select_facing_bearing

C = 343.0


def _pairs_for(theta, dz=0.0):
    mics = circular_positions(32, 0.15)
    sel = select_facing_bearing(np.arctan2(mics[:, 1], mics[:, 0]), theta, 16)
    pr = pair_indices(sel, 5)
    return mics[pr[:, 0]], mics[pr[:, 1]]


@pytest.mark.parametrize("r,theta,dz", [(1.5, 0.3, 0.0), (2.5, -2.0, 0.3), (4.0, 2.9, -1.1), (3.2, 1.1, 0.0)])
def test_recovers_position_from_exact_delays_to_1mm(r, theta, dz):
    p = r * np.array([np.cos(theta), np.sin(theta)])
    ma, mb = _pairs_for(theta)
    tau = tdoa_xy_s(p, ma, mb, C, dz)  # Cartesian formula, independent of the polar model
    fit = solve_polar(tau, 1e-6, ma, mb, C, 0.5, 20.0, dz_m=dz)
    assert np.linalg.norm(fit.xy_m - p) < 1e-3


def test_polar_model_equals_cartesian_model():
    ma, mb = _pairs_for(0.5)
    for r, th in [(0.7, 0.1), (3.0, 2.0), (19.0, -1.0)]:
        p = r * np.array([np.cos(th), np.sin(th)])
        assert np.allclose(tdoa_polar_s(th, 1 / r, ma, mb, C, 0.4), tdoa_xy_s(p, ma, mb, C, 0.4), atol=1e-15)


def test_eq6_rounding():
    ma, mb = _pairs_for(0.0)
    p = np.array([2.0, 0.5])
    assert np.array_equal(tdoa_eq6_samples(p, ma, mb, C, 16000.0), np.round(tdoa_xy_s(p, ma, mb, C) * 16000.0))


def test_fisher_covariance_matches_monte_carlo():
    """The Cramer-Rao covariance of (theta, rho) equals the scatter of the LS estimate (small noise)."""
    rng = np.random.default_rng(0)
    r, th = 2.0, 0.8
    ma, mb = _pairs_for(th)
    tau = tdoa_polar_s(th, 1 / r, ma, mb, C)
    sigma = 0.05 / 16000.0
    est = []
    for _ in range(300):
        fit = solve_polar(tau + sigma * rng.standard_normal(tau.shape), sigma, ma, mb, C, 0.3, 50.0)
        est.append([fit.theta_rad, fit.rho_inv_m])
    est = np.array(est)
    fit = solve_polar(tau, sigma, ma, mb, C, 0.3, 50.0)
    P = np.linalg.inv(cov.fisher_information(fit.J, np.full(8, sigma)))
    emp = np.cov(est.T)
    assert np.sqrt(emp[0, 0]) == pytest.approx(np.sqrt(P[0, 0]), rel=0.15)
    assert np.sqrt(emp[1, 1]) == pytest.approx(np.sqrt(P[1, 1]), rel=0.15)
    # bearing is far better determined than range for a 30 cm array
    Pxy = cov.polar_to_xy_cov(th, 1 / r, P)
    u = np.array([np.cos(th), np.sin(th)])
    ut = np.array([-u[1], u[0]])
    assert u @ Pxy @ u > 25 * (ut @ Pxy @ ut)
