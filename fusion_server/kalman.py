"""Pure Kalman filter steps on numpy arrays (single state and batched), Joseph form, NIS/NEES.

Shapes: x (n,), P (n, n), z (d,), R (d, d), H (d, n). Batched variants carry a leading axis K.
002 Sec. 5 ("a modified Kalman filter to fuse the measurements coming from different sensors").
"""

from __future__ import annotations

import numpy as np


_EYES: dict[int, np.ndarray] = {}


def _eye(n: int) -> np.ndarray:
    e = _EYES.get(n)
    if e is None:
        e = _EYES[n] = np.eye(n)
        e.setflags(write=False)
    return e


def predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Prediction. x (n,), P (n, n), F (n, n), Q (n, n) -> (x', P')."""
    x = F @ x  # x = F x
    P = F @ P @ F.T + Q  # P = F P F' + Q
    return x, P


def update(
    x: np.ndarray, P: np.ndarray, nu: np.ndarray, H: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Joseph-form update given the innovation ``nu = z - h(x)`` (so EKF and angle wrapping live outside).

    x (n,), P (n, n), nu (d,), H (d, n), R (d, d) -> (x+, P+).
    """
    S = H @ P @ H.T + R  # S = H P H' + R
    K = np.linalg.solve(S, H @ P).T  # K = P H' S^-1   (S, P symmetric)
    x = x + K @ nu  # x = x + K nu
    IKH = np.eye(P.shape[0]) - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T  # P = (I - K H) P (I - K H)' + K R K'
    return x, 0.5 * (P + P.T)


def update_batch(
    X: np.ndarray, P: np.ndarray, nu: np.ndarray, H: np.ndarray, R: np.ndarray, S: np.ndarray | None = None,
    H_rows: slice | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Joseph-form update of K independent (state, measurement) pairs.

    X (K, n), P (K, n, n), nu (K, d), H (K, d, n), R (K, d, d), optional S (K, d, d) -> (X+, P+).
    ``H_rows``: when H is rows of the identity (e.g. position), the slice of state components it picks;
    products with H are then slices (same result, fewer operations).
    """
    if H_rows is not None:
        PHt = P[:, :, H_rows]  # P H'
    else:
        PHt = P @ np.swapaxes(H, 1, 2)  # (K, n, d)
    if S is None:
        S = (PHt[:, H_rows, :] if H_rows is not None else H @ PHt) + R  # S = H P H' + R
    if S.shape[1] == 2:  # closed-form inverse of 2 x 2
        a, b, c = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        det = a * c - b * b
        Si = np.empty_like(S)
        Si[:, 0, 0], Si[:, 1, 1] = c / det, a / det
        Si[:, 0, 1] = Si[:, 1, 0] = -b / det
        Kg = PHt @ Si  # K = P H' S^-1
    elif S.shape[1] == 1:
        Kg = PHt / S[:, 0:1, 0:1]  # K = P H' S^-1
    else:
        Kg = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, 1, 2)), 1, 2)  # K = P H' S^-1
    Xn = X + np.einsum("knd,kd->kn", Kg, nu)  # x = x + K nu
    if H_rows is not None:
        KH = np.zeros(P.shape)
        KH[:, :, H_rows] = Kg
        IKH = _eye(P.shape[1]) - KH  # I - K H
    else:
        IKH = _eye(P.shape[1]) - Kg @ H  # I - K H
    Pn = IKH @ P @ np.swapaxes(IKH, 1, 2) + Kg @ R @ np.swapaxes(Kg, 1, 2)  # Joseph form
    return Xn, 0.5 * (Pn + np.swapaxes(Pn, 1, 2))


def update_iterated_batch(
    X: np.ndarray, P: np.ndarray, Z: np.ndarray, R: np.ndarray, h, residual, n_iter: int
) -> tuple[np.ndarray, np.ndarray]:
    """Iterated EKF update of K pairs (Gauss-Newton on the MAP cost; Bell & Cathey 1993), 002 Sec. 5.

    X (K, n), P (K, n, n) prior; Z (K, d), R (K, d, d); ``h(X) -> (zhat (K, d), H (K, d, n))`` the
    measurement function and its Jacobian; ``residual(z, zhat)`` (angles wrapped). Iterates::

        nu_i = r(z, h(x_i)) - H_i (x0 - x_i),   x_{i+1} = x0 + K_i nu_i,   K_i = P H_i' (H_i P H_i' + R)^-1

    ``n_iter`` linearisations (1 = the plain EKF); P+ in Joseph form at the last linearisation point.
    For a nonlinear h (a bearing at short range, where the prior spread is comparable to the range) the
    EKF's single linearisation at the prior overshoots / mis-rotates the update; re-linearising at the
    updated state removes that first-order error. Rows whose iterate turns non-finite keep the EKF result.
    """
    zhat, H = h(X)
    nu0 = residual(Z, zhat)
    Xi, Pi = update_batch(X, P, nu0, H, R)
    X_ekf, P_ekf = Xi, Pi
    for _ in range(n_iter - 1):
        zhat, H = h(Xi)
        nu = residual(Z, zhat) + np.einsum("kdn,kn->kd", H, Xi - X)  # r(z, h(x_i)) - H_i (x0 - x_i)
        Xi, Pi = update_batch(X, P, nu, H, R)
    bad = ~(np.isfinite(Xi).all(axis=1) & np.isfinite(Pi).all(axis=(1, 2)))
    if bad.any():
        Xi, Pi = Xi.copy(), Pi.copy()
        Xi[bad], Pi[bad] = X_ekf[bad], P_ekf[bad]
    return Xi, Pi


_ADJ_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])


def update_position_batch(
    X: np.ndarray, P: np.ndarray, Z: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Joseph-form update of K pairs with a site-frame position measurement (H = [I 0], 002 Sec. 5).

    X (K, 4), P (K, 4, 4), Z (K, 2) m, R (K, 2, 2) m^2 -> (X+, P+). The same Joseph form as
    :func:`update_batch`, with the products by H written as slices ((K, 4, 2) x (K, 2, .) products
    instead of 4 x 4 ones)::

        A = (I - K H) P = P - K P[0:2, :],   P+ = A (I - K H)' + K R K' = A + (K R - A[:, 0:2]) K'
    """
    C = P[:, :, 0:2]  # P H'  (K, 4, 2)
    S = C[:, 0:2, :] + R  # S = H P H' + R
    Sf = S.reshape(-1, 4)
    det = Sf[:, 0] * Sf[:, 3] - Sf[:, 1] * Sf[:, 2]
    adj = S[:, ::-1, ::-1] * _ADJ_SIGN  # [[d, -c], [-b, a]]: the adjugate of the symmetric S = [[a, b], [c, d]]
    Kg = (C @ adj) / det[:, None, None]  # K = P H' S^-1   (K, 4, 2)
    Kt = Kg.transpose(0, 2, 1)
    nu = Z - X[:, 0:2]  # nu = z - H x
    Xn = X + (Kg @ nu[:, :, None])[:, :, 0]  # x = x + K nu
    A = P - Kg @ P[:, 0:2, :]  # (I - K H) P
    Pn = A + (Kg @ R - A[:, :, 0:2]) @ Kt  # Joseph form
    return Xn, 0.5 * (Pn + Pn.transpose(0, 2, 1))


def nis(nu: np.ndarray, S: np.ndarray) -> float:
    """Normalised innovation squared ``nu' S^-1 nu``. nu (d,), S (d, d)."""
    return float(nu @ np.linalg.solve(S, nu))


def nees(x_true: np.ndarray, x: np.ndarray, P: np.ndarray) -> float:
    """Normalised estimation error squared ``e' P^-1 e``, ``e = x_true - x``. Shapes (n,), (n,), (n, n)."""
    e = np.asarray(x_true, dtype=float) - x
    return float(e @ np.linalg.solve(P, e))
