"""Interacting Multiple Model filter (Blom & Bar-Shalom 1988) for people who walk and stop: constant
velocity (CV) and near-constant position (NCP), with a per-measurement R and measurement model.

filterpy's ``IMMEstimator`` fixes each filter's R; here every update takes its own ``nu, H, R`` (position,
bearing, ...), which is what heterogeneous sensors need. Cycle, as in filterpy: ``predict`` = mix + model
predictions; ``update`` = model updates + mode probabilities; the combined estimate after each.
Mode transitions come from continuous-time switching rates: ``Pi(dt) = expm(Lambda dt)``, so uneven
intervals are handled (002 Sec. 5 tracks walkers that move and stop).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from fusion_server.kalman import update_batch, update_iterated_batch
from fusion_server.motion import cv_F, cv_Q, ncp_F, ncp_Q


def transition_matrix(mean_sojourn_s: np.ndarray, dt_s: float) -> np.ndarray:
    """Markov mode transition matrix over ``dt_s`` for r modes with mean sojourn times (r,) s, leaving a mode
    to the others uniformly. Returns (r, r), rows sum to 1: ``Pi[i, j] = P(mode j at t+dt | mode i at t)``.

    ``Pi(dt) = expm(Lambda dt)`` with the generator ``Lambda[i, i] = -1/tau_i``, ``Lambda[i, j] = 1/tau_i/(r-1)``.
    For the two modes the tracker runs (CV and NCP) this is the closed form of the two-state chain
    (a = 1/tau_0, b = 1/tau_1, s = a + b, e = exp(-s dt))::

        Pi = 1/s [[b + a e, a (1 - e)], [b (1 - e), a + b e]]

    which costs a few flops instead of a Pade ``expm`` (that took 57 % of the fusion server's CPU in the
    live demo: every predict of every re-run meets it); r > 2 takes ``expm``.
    """
    tau = np.asarray(mean_sojourn_s, dtype=float)
    r = len(tau)
    if r == 2:
        a, b = 1.0 / tau[0], 1.0 / tau[1]
        s = a + b
        e = math.exp(-s * dt_s)
        return np.array([[b + a * e, a * (1.0 - e)], [b * (1.0 - e), a + b * e]]) / s
    L = np.zeros((r, r))
    for i in range(r):
        L[i, :] = 1.0 / tau[i] / (r - 1)
        L[i, i] = -1.0 / tau[i]
    return expm(L * dt_s)


def mix(mu: np.ndarray, Pi: np.ndarray, xs: np.ndarray, Ps: np.ndarray):
    """IMM interaction. mu (r,), Pi (r, r), xs (r, n), Ps (r, n, n) -> (x0s, P0s, cbar (r,)).

    cbar_j = sum_i Pi_ij mu_i;  w_ij = Pi_ij mu_i / cbar_j;  x0_j = sum_i w_ij x_i;
    P0_j = sum_i w_ij (P_i + (x_i - x0_j)(x_i - x0_j)').
    """
    cbar = mu @ Pi
    w = Pi * mu[:, None] / cbar[None, :]  # (i, j)
    x0 = w.T @ xs  # (j, n)
    d = xs[:, None, :] - x0[None, :, :]  # (i, j, n)
    P0 = np.einsum("ij,inm->jnm", w, Ps) + np.einsum("ij,ijn,ijm->jnm", w, d, d)
    return x0, P0, cbar


def combine(xs: np.ndarray, Ps: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched combined estimate. xs (r, n), Ps (r, n, n), mu (r,) -> x (n,), P (n, n)."""
    x = mu @ xs
    d = xs - x
    P = np.einsum("i,inm->nm", mu, Ps) + np.einsum("i,in,im->nm", mu, d, d)
    return x, P


def gaussian_likelihood(nu: np.ndarray, S: np.ndarray) -> float:
    """N(nu; 0, S). nu (d,), S (d, d)."""
    d = len(nu)
    return float(math.exp(-0.5 * nu @ np.linalg.solve(S, nu)) / math.sqrt((2 * math.pi) ** d * np.linalg.det(S)))


class IMMFilter:
    """CV + NCP IMM on x = [x_m, y_m, vx_mps, vy_mps] (thin state holder around the pure functions)."""

    def __init__(
        self, x: np.ndarray, P: np.ndarray, q_m2ps3: float = 0.5, q_pos_m2ps: float = 0.01,
        tau_s: float = 0.5, mean_sojourn_s=(10.0, 5.0), mu=(0.5, 0.5),
    ):
        self.xs = np.array([x, x], dtype=float)
        self.Ps = np.array([P, P], dtype=float)
        self.mu = np.asarray(mu, dtype=float)
        self.q, self.q_pos, self.tau = q_m2ps3, q_pos_m2ps, tau_s
        self.sojourn = np.asarray(mean_sojourn_s, dtype=float)
        self.x, self.P = combine(self.xs, self.Ps, self.mu)
        self._cbar = self.mu

    def models(self, dt_s: float):
        return [(cv_F(dt_s), cv_Q(dt_s, self.q)), (ncp_F(dt_s, self.tau), ncp_Q(dt_s, self.q_pos, tau_s=self.tau))]

    def predict(self, dt_s: float, Pi: np.ndarray | None = None) -> None:
        """Mix and predict each model over ``dt_s``; ``Pi`` overrides the transition matrix."""
        Pi = transition_matrix(self.sojourn, dt_s) if Pi is None else Pi
        x0, P0, self._cbar = mix(self.mu, Pi, self.xs, self.Ps)
        for j, (F, Q) in enumerate(self.models(dt_s)):
            self.xs[j] = F @ x0[j]  # x = F x
            self.Ps[j] = F @ P0[j] @ F.T + Q  # P = F P F' + Q
        self.mu = self._cbar
        self.x, self.P = combine(self.xs, self.Ps, self.mu)

    def update(self, z: np.ndarray, R: np.ndarray, h=None, H=None, residual=None) -> None:
        """Update every model with one measurement: linear ``H`` (d, 4) or EKF ``h(x) -> (zhat, H)``;
        ``residual(z, zhat)`` (default subtraction, e.g. angle wrap for bearings)."""
        L = np.zeros(len(self.mu))
        for j in range(len(self.mu)):
            x, P = self.xs[j], self.Ps[j]
            if h is not None:
                zhat, Hj = h(x)
            else:
                zhat, Hj = H @ x, H
            nu = residual(z, zhat) if residual is not None else z - zhat
            S = Hj @ P @ Hj.T + R  # S = H P H' + R
            K = np.linalg.solve(S, Hj @ P).T  # K = P H' S^-1
            self.xs[j] = x + K @ nu
            IKH = np.eye(len(x)) - K @ Hj
            Pn = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form
            self.Ps[j] = 0.5 * (Pn + Pn.T)
            L[j] = gaussian_likelihood(nu, S)
        c = self._cbar * L
        self.mu = c / c.sum() if c.sum() > 0 else self._cbar
        self.x, self.P = combine(self.xs, self.Ps, self.mu)


# ------------------------------------------------------------------------ batched over N tracks (tracker)
def combine_batch(mu: np.ndarray, Xm: np.ndarray, Pm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`combine` for N tracks: mu (N, r), Xm (N, r, n), Pm (N, r, n, n) -> X (N, n), P (N, n, n)."""
    X = np.einsum("nj,njk->nk", mu, Xm)
    d = Xm - X[:, None, :]
    return X, np.einsum("nj,njkl->nkl", mu, Pm) + np.einsum("nj,njk,njl->nkl", mu, d, d)


def imm_predict_batch(mu, Xm, Pm, Pi, models):
    """Interaction + per-model prediction for N tracks. ``models`` = [(F, Q)] per mode. Returns the
    predicted (mu, Xm, Pm) (mu = predicted mode probabilities cbar)."""
    cbar = mu @ Pi  # (N, r)
    w = Pi[None] * mu[:, :, None] / cbar[:, None, :]  # (N, i, j)
    x0 = np.einsum("nij,nik->njk", w, Xm)
    d = Xm[:, :, None, :] - x0[:, None, :, :]
    P0 = np.einsum("nij,nikl->njkl", w, Pm) + np.einsum("nij,nijk,nijl->njkl", w, d, d)
    Xn, Pn = np.empty_like(Xm), np.empty_like(Pm)
    for j, (F, Q) in enumerate(models):
        Xn[:, j] = x0[:, j] @ F.T  # x = F x
        Pn[:, j] = F @ P0[:, j] @ F.T + Q  # P = F P F' + Q
    return cbar, Xn, Pn


def imm_update_batch(mu, Xm, Pm, model, sensor, Z, R, n_iter: int = 1):
    """Update every mode of k tracks with one detection each (Z (k, d), R (k, d, d)) through a
    ``fusion_server.measurement_models`` model; mode probabilities reweighted by N(nu; 0, S).

    n_iter > 1: each mode's state update is the iterated EKF (:func:`fusion_server.kalman.update_iterated_batch`,
    re-linearised at the updated state); the mode likelihoods stay those of the prior linearisation."""
    k, r = mu.shape
    Xs, Ps = Xm.reshape(k * r, -1), Pm.reshape(k * r, Pm.shape[2], Pm.shape[3])
    Zr, Rr = np.repeat(Z, r, axis=0), np.repeat(R, r, axis=0)
    zhat, H = model.predict(Xs, sensor)
    nu = model.residual(Zr, zhat)
    sel = getattr(model, "H_rows", None)
    H = None if H is None else np.asarray(H)
    HPHt = Ps[:, sel, sel] if sel is not None else H @ Ps @ np.swapaxes(H, 1, 2)
    S = HPHt + Rr  # S = H P H' + R
    if n_iter > 1 and H is not None:
        Xn, Pn = update_iterated_batch(Xs, Ps, Zr, Rr, lambda X_: model.predict(X_, sensor), model.residual, n_iter)
    else:
        Xn, Pn = update_batch(Xs, Ps, nu, H, Rr, S, sel)
    d2 = np.einsum("ki,ki->k", nu, np.linalg.solve(S, nu[..., None])[..., 0])
    L = np.exp(-0.5 * d2) / np.sqrt((2 * np.pi) ** Z.shape[1] * np.linalg.det(S))  # N(nu; 0, S)
    c = mu * L.reshape(k, r)
    tot = c.sum(axis=1, keepdims=True)
    mu = np.where(tot > 0, c / np.where(tot > 0, tot, 1.0), mu)
    return mu, Xn.reshape(Xm.shape), Pn.reshape(Pm.shape)
