"""When an averaged localization happened, and what the source's motion within it costs.

A localization window averages the cross-spectra of up to ``window_s`` of audio (002 4.1,
'average' strategy), so its bearing is a power-weighted mix of the bearings the source had during
the window. Two consequences for an honest measurement of a moving source:

- time stamp: the power-weighted mean time of the window, in the GCC band (``window_time``).
  Stamping the first frame instead lags a walker by up to half the window: about 4 degrees at
  4 m for a 0.5 s window, which inflated the live bearing NEES several-fold;
- spread: the bearings mixed in the window deviate from the one at the stamp by about
  ``rate * sigma_t`` (sigma_t: the power-weighted std of time within the window), added to the
  bearing variance (``motion_bearing_var``); the bearing rate comes from the previous fix.
  Likewise a range measured in the window (the echo range cue) mixes the ranges the source had:
  ``range_rate * sigma_t`` along the line of sight (``add_range_var``), the range rate from the
  previous ranged fix or a walking-speed prior.
"""

from __future__ import annotations

import numpy as np
import scipy.fft


def window_time(t_frames: np.ndarray, frames: np.ndarray, fs_hz: float, band_hz: tuple[float, float],
                rho: float = 1.0, chunk: int = 64, rel_floor: float = 0.25) -> tuple[float, float]:
    """Mean time and its std (s) of what an averaged MCSP localization hears in a window.

    t_frames: (k,) time of each frame's first sample (s); frames: (k, n_mics, N) (N a multiple of
    ``chunk``); band_hz: the GCC band (Hz); rho: the MCSP exponent (002 Eq. 5). The window's
    short-time power P(c, f) (chunks c of ``chunk`` samples, mean over microphones) is read the way
    the GCC of the frame-averaged cross-spectrum weighs it: each in-band bin f spreads its weight
    over time in proportion to its power there, cells below rel_floor x the bin's loudest dropped
    (the reverberant tail adds power, not direction); bins weigh |G_f|^(1 - rho) (PHAT: all alike)
    times the share of their energy above the window's quietest chunk (noise-only bins carry no
    direction). So a footstep stamps its broadband heel strike, not its 70-110 Hz thud, and a
    footstep followed by speech in one window stamps between the two with a large spread.
    Returns (t_s, sigma_t_s).
    """
    k, M, N = frames.shape
    nc = N // chunk
    x = frames[..., : nc * chunk].astype(np.float32).reshape(k, M, nc, chunk)
    Xc = scipy.fft.rfft(x, axis=-1)
    P = np.mean(Xc.real**2 + Xc.imag**2, axis=1).reshape(k * nc, -1)  # (cells, F)
    f = np.fft.rfftfreq(chunk, 1.0 / fs_hz)
    P = P[:, (f >= band_hz[0]) & (f <= band_hz[1])].astype(np.float64)
    tc = (t_frames[:, None] + (np.arange(nc) + 0.5)[None, :] * chunk / fs_hz).ravel()
    tot = P.sum(axis=0)
    ok = tot > 0
    if not ok.any():
        return float(tc.mean()), float(tc.std())
    P, tot = P[:, ok], tot[ok]
    signal_share = np.clip(1.0 - P.shape[0] * P.min(axis=0) / tot, 0.0, 1.0)
    b = tot ** (1.0 - rho) * signal_share
    Pm = np.where(P >= rel_floor * P.max(axis=0), P, 0.0)
    q = Pm / Pm.sum(axis=0)
    if not b.sum() > 0:
        b = np.ones_like(b)
    w = q @ (b / b.sum())  # (cells,)
    t = float(w @ tc)
    return t, float(np.sqrt(w @ (tc - t) ** 2))


def bearing_rate(theta_rad: float, t_s: float, theta_prev_rad: float, t_prev_s: float,
                 max_rate_rad_s: float) -> float:
    """|d theta / dt| between two fixes (rad/s), wrapped, capped at max_rate_rad_s."""
    dt = t_s - t_prev_s
    if dt <= 0:
        return 0.0
    d = float(np.angle(np.exp(1j * (theta_rad - theta_prev_rad))))
    return min(abs(d) / dt, max_rate_rad_s)


def motion_bearing_var(rate_rad_s: float, sigma_t_s: float) -> float:
    """Bearing variance (rad^2) from a source turning at rate_rad_s during a window of time std
    sigma_t_s: (rate sigma_t)^2."""
    return float((rate_rad_s * sigma_t_s) ** 2)


def add_bearing_var(kind: str, z: np.ndarray, R: np.ndarray, sensor_xy: np.ndarray, var_rad2: float) -> np.ndarray:
    """R plus a bearing variance: 'bearing' R (1,1) + var; 'position' R (2,2) + var r^2 u u'
    (u: unit vector across the line of sight from sensor_xy (2,) to z (2,), site frame, m)."""
    if kind == "bearing":
        return R + var_rad2
    d = np.asarray(z, dtype=np.float64) - np.asarray(sensor_xy, dtype=np.float64)
    r = float(np.hypot(*d))
    u = np.array([-d[1], d[0]]) / max(r, 1e-9)
    return R + var_rad2 * r * r * np.outer(u, u)


def range_rate(r_m: float, t_s: float, r_prev_m: float, t_prev_s: float, max_rate_mps: float) -> float:
    """|dr/dt| between two ranged fixes (m/s), capped at max_rate_mps."""
    dt = t_s - t_prev_s
    if dt <= 0:
        return 0.0
    return min(abs(r_m - r_prev_m) / dt, max_rate_mps)


def add_range_var(z: np.ndarray, R: np.ndarray, sensor_xy: np.ndarray, var_m2: float) -> np.ndarray:
    """'position' R (2,2) plus a variance var_m2 (m^2) along the line of sight from sensor_xy (2,) to
    z (2,) (site frame): R + var v v', v the unit vector toward z."""
    d = np.asarray(z, dtype=np.float64) - np.asarray(sensor_xy, dtype=np.float64)
    v = d / max(float(np.hypot(*d)), 1e-9)
    return R + var_m2 * np.outer(v, v)
