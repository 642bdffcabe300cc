"""Source position from pair delays: least squares on the hyperbolae (002 4.1, Eq. 6).

Each pair (a, b) constrains the source p (sensor frame, metres) to a hyperbola branch
    tau_ab(p) = (|p - m_a| - |p - m_b|) / c                       (002 Eq. 6, unrounded)
We solve  min_{theta, rho} sum_p ((tau_p - tau_p(theta, rho)) / sigma_p)^2  with Gauss-Newton
(Levenberg damping, bounds on range) in *inverse-range polar* coordinates
    p = (cos theta, sin theta) / rho
which stay well conditioned when the range is barely observable (far field: rho -> 0 and the
delays tend to the plane-wave values -(m_a - m_b).u / c). The start is the far-field linear
least-squares bearing (linear intersection of the plane-wave equations) and a 1-D search on rho.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _m2(m: np.ndarray, dz_m: float) -> np.ndarray:
    """|m - s_z|^2 terms of each microphone: x^2 + y^2 + (dz - z)^2. m: (P, 2) planar or (P, 3) with the
    microphone's height above the array plane in the third column (any array, issue 21)."""
    if m.shape[1] > 2:
        return m[:, 0] ** 2 + m[:, 1] ** 2 + (dz_m - m[:, 2]) ** 2
    return (m**2).sum(1) + dz_m**2


def _offset_from_range(rho: np.ndarray, q: np.ndarray, m2: np.ndarray) -> np.ndarray:
    """|p - m| - 1/rho for p = u/rho, with q = m.u and m2 = |m|^2, stable as rho -> 0."""
    return (rho * m2 - 2.0 * q) / (np.sqrt(np.maximum(1.0 - 2.0 * rho * q + rho**2 * m2, 0.0)) + 1.0)


def tdoa_polar_s(
    theta_rad, rho_inv_m, mics_a: np.ndarray, mics_b: np.ndarray, c_mps: float, dz_m: float = 0.0
) -> np.ndarray:
    """Pair delays (s) of a source at bearing theta, inverse horizontal range rho (002 Eq. 6).

    theta_rad, rho_inv_m: scalars or (...,) arrays; mics_a, mics_b: (P, 2) metres (or (P, 3), z the
    microphone's height above the array plane); dz_m: source height minus array height (m), assumed
    known. Returns (..., P) seconds.
    """
    theta = np.asarray(theta_rad, dtype=np.float64)[..., None]
    rho = np.asarray(rho_inv_m, dtype=np.float64)[..., None]
    ux, uy = np.cos(theta), np.sin(theta)
    qa = mics_a[:, 0] * ux + mics_a[:, 1] * uy
    qb = mics_b[:, 0] * ux + mics_b[:, 1] * uy
    oa = _offset_from_range(rho, qa, _m2(mics_a, dz_m))
    ob = _offset_from_range(rho, qb, _m2(mics_b, dz_m))
    return (oa - ob) / c_mps


def tdoa_xy_s(p_m: np.ndarray, mics_a: np.ndarray, mics_b: np.ndarray, c_mps: float, dz_m: float = 0.0) -> np.ndarray:
    """Pair delays (s) of a source at p (..., 2) metres, sensor frame (002 Eq. 6). (..., P)."""
    p = np.asarray(p_m, dtype=np.float64)[..., None, :]
    za = mics_a[:, 2] if mics_a.shape[1] > 2 else 0.0
    zb = mics_b[:, 2] if mics_b.shape[1] > 2 else 0.0
    da = np.sqrt(((p - mics_a[:, :2]) ** 2).sum(-1) + (dz_m - za) ** 2)
    db = np.sqrt(((p - mics_b[:, :2]) ** 2).sum(-1) + (dz_m - zb) ** 2)
    return (da - db) / c_mps


def tdoa_eq6_samples(p_m, mics_a, mics_b, c_mps: float, fs_hz: float, dz_m: float = 0.0) -> np.ndarray:
    """002 Eq. 6 literally: round((d(p, m1) - d(p, m2)) / V_sound * f_s). (..., P) int."""
    return np.round(tdoa_xy_s(p_m, mics_a, mics_b, c_mps, dz_m) * fs_hz).astype(int)


def jacobian_polar(theta_rad: float, rho_inv_m: float, mics_a, mics_b, c_mps: float, dz_m: float = 0.0) -> np.ndarray:
    """Analytic d tau / d(theta, rho), (P, 2) (s/rad, s*m). With D = |p - m|, q = m.u:
    dD/dtheta = -(m.u_perp) / (rho D);   d(D - 1/rho)/drho = (|m|^2 - q^2) / (rho^2 D (D + 1/rho - q))."""
    u = np.array([np.cos(theta_rad), np.sin(theta_rad)])
    up = np.array([-u[1], u[0]])
    rho = float(rho_inv_m)
    cols = []
    for m in (mics_a, mics_b):
        q = m[:, :2] @ u
        m2 = _m2(m, dz_m)
        D = np.sqrt(np.maximum(1.0 / rho**2 - 2.0 * q / rho + m2, 1e-30))
        dth = -(m[:, :2] @ up) / (rho * D)
        drho = (m2 - q**2) / (rho**2 * D * (D + 1.0 / rho - q))
        cols.append(np.stack([dth, drho], axis=1))
    return (cols[0] - cols[1]) / c_mps


def tdoa_jacobian_polar(theta_rad: float, rho_inv_m: float, mics_a: np.ndarray, mics_b: np.ndarray,
                        c_mps: float, dz_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``tdoa_polar_s`` and ``jacobian_polar`` of one hypothesis in one pass (shared distances).

    Returns (tau (P,) s, J (P, 2) s/rad, s*m); same formulas (002 Eq. 6 and its derivatives)."""
    ux, uy = np.cos(theta_rad), np.sin(theta_rad)
    rho = float(rho_inv_m)
    m = np.concatenate([mics_a, mics_b])  # (2P, 2) or (2P, 3)
    q = m[:, 0] * ux + m[:, 1] * uy
    qp = m[:, 1] * ux - m[:, 0] * uy  # m . u_perp
    m2 = _m2(m, dz_m)
    root = np.sqrt(np.maximum(1.0 - 2.0 * rho * q + rho**2 * m2, 0.0))  # rho * D
    off = (rho * m2 - 2.0 * q) / (root + 1.0)  # D - 1/rho
    D = np.maximum(root, 1e-30) / rho
    dth = -qp / np.maximum(root, 1e-30)
    drho = (m2 - q**2) / (rho**2 * D * (D + 1.0 / rho - q))
    P = len(mics_a)
    tau = (off[:P] - off[P:]) / c_mps
    J = np.stack([dth[:P] - dth[P:], drho[:P] - drho[P:]], axis=1) / c_mps
    return tau, J


def farfield_bearing(delay_s: np.ndarray, w: np.ndarray, mics_a, mics_b, c_mps: float) -> float:
    """Plane-wave linear least squares: -(m_a - m_b).u = c tau  ->  bearing of u (rad).

    delay_s, w: (P,) delays (s) and weights (1/sigma^2). Returns theta (rad, sensor frame).
    """
    A = -(mics_a[:, :2] - mics_b[:, :2])  # (P, 2)
    sw = np.sqrt(w)
    u, *_ = np.linalg.lstsq(A * sw[:, None], c_mps * delay_s * sw, rcond=None)
    return float(np.arctan2(u[1], u[0]))


@dataclass
class PolarFit:
    """Result of the hyperbolic least squares: bearing, inverse range, delay scale, residuals.

    J is d tau / d(theta, rho[, kappa]) at the solution, (P, 2) or (P, 3) with the scale."""

    theta_rad: float
    rho_inv_m: float
    residual_s: np.ndarray  # (P,) measured - model
    J: np.ndarray  # (P, k)
    chi2: float  # sum (residual/sigma)^2 (+ scale prior term)
    iterations: int
    scale: float = 1.0  # kappa: delays = kappa * tau(theta, rho)

    @property
    def range_m(self) -> float:
        return 1.0 / self.rho_inv_m

    @property
    def xy_m(self) -> np.ndarray:
        return np.array([np.cos(self.theta_rad), np.sin(self.theta_rad)]) / self.rho_inv_m


def solve_polar(
    delay_s: np.ndarray,
    sigma_s: np.ndarray | float,
    mics_a: np.ndarray,
    mics_b: np.ndarray,
    c_mps: float,
    range_min_m: float = 0.5,
    range_max_m: float = 20.0,
    theta0_rad: float | None = None,
    max_iter: int = 20,
    dz_m: float = 0.0,
    scale_std: float = 0.0,
) -> PolarFit:
    """Gauss-Newton / Levenberg-Marquardt least squares on the hyperbolae (002 4.1).

    delay_s: (P,) measured pair delays (s); sigma_s: (P,) or scalar TDOA std (s);
    mics_a, mics_b: (P, 2) sensor frame (m). Range is kept inside [range_min_m, range_max_m].
    scale_std > 0 adds a nuisance delay scale kappa ~ N(1, scale_std^2), tau = kappa tau(theta, rho):
    it absorbs what shrinks all delays alike (unknown source height, the pull of a diffuse
    reverberant field toward zero lag) instead of letting it fake a near-field range.
    """
    delay_s = np.asarray(delay_s, dtype=np.float64)
    sigma = np.broadcast_to(np.asarray(sigma_s, dtype=np.float64), delay_s.shape)
    w = 1.0 / sigma**2
    rho_lo, rho_hi = 1.0 / range_max_m, 1.0 / range_min_m
    use_k = scale_std > 0
    th0 = farfield_bearing(delay_s, w, mics_a, mics_b, c_mps) if theta0_rad is None else theta0_rad

    def cost_and_model(x):
        """cost, model delays, unscaled delays and d tau / d(theta, rho) at x (one pass)."""
        tau, Jg = tdoa_jacobian_polar(x[0], x[1], mics_a, mics_b, c_mps, dz_m)
        pred = tau * x[2] if use_k else tau
        r = delay_s - pred
        c = float((r**2 * w).sum())
        return (c + ((x[2] - 1.0) / scale_std) ** 2 if use_k else c), pred, tau, Jg

    # initial search: a few bearings around th0 x inverse ranges
    ths = th0 + (np.deg2rad(np.array([-4.0, -2.0, 0.0, 2.0, 4.0])) if theta0_rad is None else np.zeros(1))
    rhos = np.linspace(rho_lo, rho_hi, 24 if theta0_rad is None else 10)
    T, Rh = np.meshgrid(ths, rhos, indexing="ij")
    cost = (((delay_s - tdoa_polar_s(T, Rh, mics_a, mics_b, c_mps, dz_m)) ** 2) * w).sum(-1)
    i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
    x = np.array([T[i, j], Rh[i, j], 1.0]) if use_k else np.array([T[i, j], Rh[i, j]])
    chi2, pred, tau, Jg = cost_and_model(x)
    k = x.size
    lam = 1e-3
    it = 0

    def jac(x, tau, Jg):
        return np.c_[Jg * x[2], tau] if use_k else Jg

    for it in range(1, max_iter + 1):
        r = delay_s - pred  # model at x (kept from the accepted step)
        J = jac(x, tau, Jg)
        JtW = J.T * w
        A = JtW @ J
        g = JtW @ r
        if use_k:
            A[2, 2] += 1.0 / scale_std**2
            g[2] += (1.0 - x[2]) / scale_std**2
        scale = np.sqrt(np.diag(A)) + 1e-30
        improved = False
        for _ in range(8):
            An = A / np.outer(scale, scale) + lam * np.eye(k)
            dx = np.linalg.solve(An, g / scale) / scale
            xn = x + dx
            xn[1] = np.clip(xn[1], rho_lo, rho_hi)
            cn, pn, tn, jn = cost_and_model(xn)
            if cn <= chi2:
                improved = True
                step = np.abs(xn - x)
                converged = chi2 - cn <= 1e-6 * max(chi2, 1e-12)
                x, chi2, lam, pred, tau, Jg = xn, cn, max(lam / 10.0, 1e-9), pn, tn, jn
                break
            lam *= 10.0
        if not improved or converged or (step[0] < 1e-6 and step[1] < 1e-5 * x[1]):
            break
    theta = float(np.angle(np.exp(1j * x[0])))
    return PolarFit(theta, float(x[1]), delay_s - pred, jac(x, tau, Jg), chi2, it, float(x[2]) if use_k else 1.0)
