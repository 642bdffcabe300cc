"""Iterated EKF bearing update (fusion_server.kalman.update_iterated_batch) against independent truth:
the exact MAP of the Gaussian prior x one bearing (scipy minimiser of the same cost), the plain EKF for one
linearisation, and ground truth over seeded Monte Carlo draws at short range."""

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.optimize import minimize

from fusion_server.kalman import update_batch, update_iterated_batch
from fusion_server.measurement_models import MODELS, wrap_angle
from fusion_server.tracker_config import TrackerConfig

BEARING = MODELS["bearing"]
SENSOR = (2.0, 3.0, 0.3)


def _h(X):
    return BEARING.predict(X, SENSOR)


def _map(x0, P, z, r):
    """MAP of N(x0, P) prior x bearing likelihood N(z; h(x), r), by a general minimiser."""
    Pi = np.linalg.inv(P)

    def cost(x):
        nu = wrap_angle(z - (np.arctan2(x[1] - SENSOR[1], x[0] - SENSOR[0]) - SENSOR[2]))
        d = x - x0
        return 0.5 * d @ Pi @ d + 0.5 * nu * nu / r

    return minimize(cost, x0, method="BFGS", options={"gtol": 1e-12}).x


def _prior(rng, range_m=1.0, pos_sd_m=0.2):
    """A track prior at range_m from the sensor with position sd ~pos_sd_m (a track after a turn near an
    array: spread not small against the range, so the bearing is markedly nonlinear over it)."""
    ang = rng.uniform(-np.pi, np.pi)
    x0 = np.array([SENSOR[0] + range_m * np.cos(ang), SENSOR[1] + range_m * np.sin(ang), 0.5, -0.3])
    A = rng.normal(size=(4, 4)) * 0.1
    P = A @ A.T + np.diag([pos_sd_m**2, pos_sd_m**2, 0.5, 0.5])
    return x0, P


def test_one_linearisation_is_the_ekf():
    rng = np.random.default_rng(0)
    x0, P = _prior(rng)
    z = np.array([[0.4]])
    R = np.array([[[np.deg2rad(1.0) ** 2]]])
    zhat, H = _h(x0[None])
    Xe, Pe = update_batch(x0[None], P[None], BEARING.residual(z, zhat), H, R)
    Xi, Pi = update_iterated_batch(x0[None], P[None], z, R, _h, BEARING.residual, 1)
    np.testing.assert_array_equal(Xi, Xe)
    np.testing.assert_array_equal(Pi, Pe)


def test_iterated_update_converges_to_the_map():
    rng = np.random.default_rng(1)
    for _ in range(10):
        x0, P = _prior(rng, range_m=1.5)
        truth = rng.multivariate_normal(x0, P)
        r = np.deg2rad(1.0) ** 2
        z = np.array([wrap_angle(np.arctan2(truth[1] - SENSOR[1], truth[0] - SENSOR[0]) - SENSOR[2])])
        x_map = _map(x0, P, z[0], r)
        Xi, Pi = update_iterated_batch(x0[None], P[None], z[None], np.array([[[r]]]), _h, BEARING.residual, 10)
        assert np.allclose(Xi[0], x_map, atol=1e-4), (Xi[0], x_map)
        assert np.all(np.linalg.eigvalsh(Pi[0]) > 0)


def test_iterated_update_beats_ekf_at_short_range():
    """Seeded Monte Carlo: truth drawn from the prior, one precise bearing at ~1 m; the IEKF's mean and RMS
    position errors against truth are smaller than the EKF's (the EKF's single linearisation at the prior
    mis-rotates the correction when the prior spread is not small against the range). The gain of one
    update is a few per cent; it compounds in the tracker when a track after a turn meets a near array."""
    rng = np.random.default_rng(2)
    e_ekf, e_iekf = [], []
    r = np.deg2rad(1.0) ** 2
    for _ in range(300):
        x0, P = _prior(rng)
        truth = rng.multivariate_normal(x0, P)
        z = np.array([[wrap_angle(np.arctan2(truth[1] - SENSOR[1], truth[0] - SENSOR[0]) - SENSOR[2])
                       + rng.normal(0.0, np.sqrt(r))]])
        R = np.array([[[r]]])
        X1, _ = update_iterated_batch(x0[None], P[None], z, R, _h, BEARING.residual, 1)
        X3, _ = update_iterated_batch(x0[None], P[None], z, R, _h, BEARING.residual, 3)
        e_ekf.append(np.hypot(*(X1[0, :2] - truth[:2])))
        e_iekf.append(np.hypot(*(X3[0, :2] - truth[:2])))
    assert np.mean(e_iekf) < np.mean(e_ekf), (np.mean(e_iekf), np.mean(e_ekf))
    assert np.sqrt(np.mean(np.square(e_iekf))) < 0.97 * np.sqrt(np.mean(np.square(e_ekf)))


def test_config_bounds_and_default():
    assert TrackerConfig().bearing_update_iterations == 3
    with pytest.raises(ValidationError, match="bearing_update_iterations"):
        TrackerConfig(bearing_update_iterations=0)


def test_imm_modes_use_the_iterated_update():
    """Inside the IMM (fusion_server.imm.imm_update_batch) every mode's bearing update with many
    linearisations reaches that mode's own MAP (scipy minimiser), and one linearisation is the EKF;
    mode probabilities stay a distribution."""
    from fusion_server.imm import imm_update_batch

    rng = np.random.default_rng(3)
    r = np.deg2rad(1.0) ** 2
    x0a, Pa = _prior(rng, range_m=1.2)
    x0b, Pb = _prior(rng, range_m=1.2)
    x0b[:2] = x0a[:2] + 0.1
    Xm, Pm = np.stack([x0a, x0b])[None], np.stack([Pa, Pb])[None]
    mu = np.array([[0.3, 0.7]])
    truth = x0a + np.array([0.15, -0.1, 0.0, 0.0])
    z = np.array([[wrap_angle(np.arctan2(truth[1] - SENSOR[1], truth[0] - SENSOR[0]) - SENSOR[2])]])
    R = np.array([[[r]]])
    mu10, X10, P10 = imm_update_batch(mu, Xm, Pm, BEARING, SENSOR, z, R, n_iter=10)
    for j, (x0, P) in enumerate(((x0a, Pa), (x0b, Pb))):
        assert np.allclose(X10[0, j], _map(x0, P, z[0, 0], r), atol=1e-4)
        assert np.all(np.linalg.eigvalsh(P10[0, j]) > 0)
    mu1, X1, _ = imm_update_batch(mu, Xm, Pm, BEARING, SENSOR, z, R, n_iter=1)
    for j, (x0, P) in enumerate(((x0a, Pa), (x0b, Pb))):
        zhat, H = _h(x0[None])
        Xe, _ = update_batch(x0[None], P[None], BEARING.residual(z, zhat), H, R)
        np.testing.assert_allclose(X1[0, j], Xe[0], atol=1e-12)
    assert not np.allclose(X10, X1, atol=1e-3)   # the re-linearisation changed something at 1.2 m
    np.testing.assert_allclose(mu10, mu1, atol=1e-12)     # likelihoods from the prior linearisation
    assert abs(mu10.sum() - 1.0) < 1e-12
