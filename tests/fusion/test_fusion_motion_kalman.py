"""Motion model and Kalman steps against independent references (filterpy, algebraic identities)."""

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from fusion_server.kalman import nees, nis, predict, update, update_batch, update_position_batch
from fusion_server.motion import cv_F, cv_Q, ncp_F, ncp_Q

# our order [x, y, vx, vy]; filterpy's block order [x, vx, y, vy]
PERM = [0, 2, 1, 3]


def test_cv_q_matches_filterpy_continuous_white_noise():
    for dt, q in [(0.1, 0.5), (1.3, 2.0), (0.001, 7.0)]:
        Qf = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=q, block_size=2)
        Qo = cv_Q(dt, q)[np.ix_(PERM, PERM)]
        np.testing.assert_allclose(Qo, Qf, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("a,b", [(0.05, 0.2), (0.3, 0.7), (1.0, 2.5)])
def test_cv_is_consistent_under_interval_splitting(a, b):
    q = 0.8
    np.testing.assert_allclose(cv_F(a + b), cv_F(b) @ cv_F(a), atol=1e-15)
    np.testing.assert_allclose(cv_Q(a + b, q), cv_F(b) @ cv_Q(a, q) @ cv_F(b).T + cv_Q(b, q), rtol=1e-12, atol=1e-14)


def test_ncp_keeps_position_and_decays_velocity():
    x = np.array([1.0, 2.0, 1.0, -1.0])
    x2 = ncp_F(10.0, tau_s=0.5) @ x
    np.testing.assert_allclose(x2[2:], 0.0, atol=1e-8)
    np.testing.assert_allclose(x2[:2], [1.5, 1.5], atol=1e-8)  # drifts tau * v before stopping
    assert np.all(np.linalg.eigvalsh(ncp_Q(0.1)) > 0)


def test_update_matches_filterpy_kalman_filter():
    rng = np.random.default_rng(3)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    x = rng.normal(size=4)
    A = rng.normal(size=(4, 4))
    P = A @ A.T + np.eye(4)
    H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    R = np.array([[0.3, 0.05], [0.05, 0.2]])
    z = rng.normal(size=2)
    F, Q = cv_F(0.2), cv_Q(0.2, 0.5)
    kf.x, kf.P, kf.F, kf.Q, kf.H, kf.R = x.copy(), P.copy(), F, Q, H, R
    kf.predict()
    kf.update(z)
    x1, P1 = predict(x, P, F, Q)
    x2, P2 = update(x1, P1, z - H @ x1, H, R)
    np.testing.assert_allclose(x2, kf.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(P2, kf.P, rtol=1e-10, atol=1e-12)
    S = H @ P1 @ H.T + R
    assert nis(z - H @ x1, S) == pytest.approx(float(kf.y @ np.linalg.solve(kf.S, kf.y)), rel=1e-12)
    assert nees(x2, x2, P2) == 0.0


@pytest.mark.parametrize("d", [1, 2, 3])
def test_update_batch_matches_single_updates(d):
    rng = np.random.default_rng(d)
    K = 6
    X = rng.normal(size=(K, 4))
    A = rng.normal(size=(K, 4, 4))
    P = A @ np.swapaxes(A, 1, 2) + np.eye(4)
    H = rng.normal(size=(K, d, 4))
    B = rng.normal(size=(K, d, d))
    R = B @ np.swapaxes(B, 1, 2) + 0.1 * np.eye(d)
    nu = rng.normal(size=(K, d))
    Xb, Pb = update_batch(X, P, nu, H, R)
    for k in range(K):
        xs, Ps = update(X[k], P[k], nu[k], H[k], R[k])
        np.testing.assert_allclose(Xb[k], xs, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(Pb[k], Ps, rtol=1e-10, atol=1e-12)


def test_update_batch_selected_rows_equals_dense_H():
    rng = np.random.default_rng(7)
    K = 5
    X = rng.normal(size=(K, 4))
    A = rng.normal(size=(K, 4, 4))
    P = A @ np.swapaxes(A, 1, 2) + np.eye(4)
    H = np.broadcast_to(np.eye(4)[0:2], (K, 2, 4))
    R = np.broadcast_to(np.diag([0.2, 0.3]), (K, 2, 2))
    nu = rng.normal(size=(K, 2))
    Xa, Pa = update_batch(X, P, nu, H, R)
    Xs, Ps = update_batch(X, P, nu, H, R, H_rows=slice(0, 2))
    np.testing.assert_allclose(Xs, Xa, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(Ps, Pa, rtol=1e-12, atol=1e-13)


def test_update_position_batch_matches_single_joseph_updates():
    rng = np.random.default_rng(11)
    K = 7
    X = rng.normal(size=(K, 4))
    A = rng.normal(size=(K, 4, 4))
    P = A @ np.swapaxes(A, 1, 2) + np.eye(4)
    B = rng.normal(size=(K, 2, 2))
    R = B @ np.swapaxes(B, 1, 2) + 0.1 * np.eye(2)
    Z = rng.normal(size=(K, 2))
    H = np.eye(4)[0:2]
    Xb, Pb = update_position_batch(X, P, Z, R)
    for k in range(K):
        xs, Ps = update(X[k], P[k], Z[k] - H @ X[k], H, R[k])
        np.testing.assert_allclose(Xb[k], xs, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(Pb[k], Ps, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(Pb, np.swapaxes(Pb, 1, 2))
