"""Motion models in the site plane for the state ``x = [x_m, y_m, vx_mps, vy_mps]``.

Constant velocity (CV) driven by *continuous* white-noise acceleration of power spectral density ``q``
(m^2/s^3 per axis). Unlike the piecewise-constant discrete model (filterpy ``Q_discrete_white_noise``),
the continuous model is consistent under interval splitting::

    F(a + b) = F(b) F(a),     Q(a + b) = F(b) Q(a) F(b)' + Q(b)

which is what makes re-filtering over a reordered window exact (002 Sec. 5: measurements "reordered
thanks to the time-stamp").

The near-constant-position (NCP) model, used by the IMM for people who stop, keeps the position, decays
the velocity to zero with time constant ``tau_s`` and adds a position random walk of density ``q_pos``.
"""

from __future__ import annotations

import numpy as np

DIM_X = 4


def cv_F(dt_s: float) -> np.ndarray:
    """State transition of constant velocity over ``dt_s`` seconds. Returns (4, 4)."""
    return np.array(
        [[1.0, 0.0, dt_s, 0.0], [0.0, 1.0, 0.0, dt_s], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )


def cv_Q(dt_s: float, q_m2ps3: float) -> np.ndarray:
    """Process noise of CV with continuous white-noise acceleration. Returns (4, 4), units m^2, m^2/s, m^2/s^2.

    Per axis: ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` (Bar-Shalom, Li, Kirubarajan 2001, Eq. 6.2.3-8).
    """
    dt = dt_s
    a, b, c = q_m2ps3 * dt**3 / 3.0, q_m2ps3 * dt**2 / 2.0, q_m2ps3 * dt
    return np.array([[a, 0.0, b, 0.0], [0.0, a, 0.0, b], [b, 0.0, c, 0.0], [0.0, b, 0.0, c]])


def ncp_F(dt_s: float, tau_s: float = 0.5) -> np.ndarray:
    """Near-constant position: position kept, velocity decays as ``exp(-dt/tau)``. Returns (4, 4).

    (Position integrates the decaying velocity, so a walker that stops slides to rest: Ornstein-Uhlenbeck
    velocity, Singer-like.)
    """
    e = np.exp(-dt_s / tau_s)
    g = tau_s * (1.0 - e)
    return np.array([[1.0, 0.0, g, 0.0], [0.0, 1.0, 0.0, g], [0.0, 0.0, e, 0.0], [0.0, 0.0, 0.0, e]])


def ncp_Q(dt_s: float, q_pos_m2ps: float = 0.01, q_vel_m2ps3: float = 0.01, tau_s: float = 0.5) -> np.ndarray:
    """Process noise of near-constant position: position random walk ``q_pos*dt`` plus a small OU velocity
    noise (stationary variance ``q_vel*tau/2``). Returns (4, 4). Approximate (first order) in the
    velocity-position coupling; only the CV model needs to be exact under splitting."""
    e2 = np.exp(-2.0 * dt_s / tau_s)
    var_v = q_vel_m2ps3 * tau_s / 2.0 * (1.0 - e2)
    p = q_pos_m2ps * dt_s
    return np.diag([p, p, var_v, var_v])
