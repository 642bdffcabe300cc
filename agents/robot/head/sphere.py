"""The robot head's acoustic model: a rigid sphere with two ears on its interaural axis (Duda and Martens 1998).

This is an **interface module** of the robot (see ARCHITECTURE.md): the simulator renders the ear signals with it
(``agents/sim/binaural.py``), and the localizers of this package build their ITD/ILD tables from it, so both sides
share one head. Keep the signatures stable.

Conventions (head frame, like the robot's body frame): x forward, y left. Azimuth ``0`` is straight ahead,
positive is to the LEFT (counter-clockwise, like the robot's heading), range -180..180 degrees. The left ear sits
at azimuth +90, the right ear at -90, both at ``ear_spacing_m / 2`` from the head centre (the sphere's radius).
The *incidence angle* of an ear is the angle between the ear's outward axis and the direction of the source
(0 = the source faces the ear, 180 = the source is opposite, in the ear's acoustic shadow).

Transfer functions are complex pressure ratios, the pressure at the ear over the free-field pressure that the
same source would make at the head centre with the head absent, in the ``exp(+i 2 pi f t)`` convention of
``numpy.fft`` (a pure delay ``tau`` is ``exp(-i 2 pi f tau)``). At low frequency ``|H| -> 1``; at high frequency
the ear facing the source sees ``|H| -> 2`` (+6 dB, pressure doubling) and the shadowed ear a few dB less than
1 except at the bright spot (incidence 180 deg), so the level difference grows with frequency and azimuth.

Duda and Martens (1998), "Range dependence of the response of a spherical head model", JASA 104(5), Eq. (1)-(3)
(their Appendix algorithm): with ``mu = 2 pi f a / c`` (normalised frequency) and ``rho = r / a`` (normalised
source distance), written in the ``exp(-i w t)`` convention with the first-kind Hankel function ``h_m``,

    H(rho, mu, theta) = -(rho / mu) exp(-i mu rho) sum_m (2m + 1) P_m(cos theta) h_m(mu rho) / h'_m(mu)

and for a source at infinity (a plane wave)

    H(inf, mu, theta) = (1 / mu^2) sum_m (-i)^(m-1) (2m + 1) P_m(cos theta) / h'_m(mu).

This module uses their complex conjugates (``exp(+i w t)``: second-kind ``h_m = j_m - i y_m``, ``exp(+i mu rho)``,
``(+i)^(m-1)``); ``P_m`` is the Legendre polynomial. The low-frequency delay of the result is
``-1.5 (a / c) cos theta`` (Kuhn's limit), the high-frequency one approaches Woodworth's ray path.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import eval_legendre, spherical_jn, spherical_yn

SOUND_SPEED_MPS = 343.0
DEFAULT_EAR_SPACING_M = 0.18
DEFAULT_RADIUS_M = DEFAULT_EAR_SPACING_M / 2.0

#: extra terms of the series beyond ``mu * rho`` (the terms decay fast past it)
_EXTRA_TERMS = 30


def _hankel2(m: np.ndarray, x: np.ndarray, derivative: bool = False) -> np.ndarray:
    """Spherical Hankel function of the second kind ``h_m(x) = j_m(x) - i y_m(x)`` (or its derivative)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return spherical_jn(m, x, derivative) - 1j * spherical_yn(m, x, derivative)


def sphere_transfer(freq_hz, incidence_deg, radius_m: float = DEFAULT_RADIUS_M,
                    distance_m: float = math.inf, sound_speed_mps: float = SOUND_SPEED_MPS):
    """Pressure transfer function of a point on a rigid sphere (Duda and Martens 1998, Eq. 1-3).

    ``freq_hz`` (any shape, >= 0) and ``incidence_deg`` (broadcastable with it; the angle between the ear's axis
    and the source, 0..180) give the complex ratio of the pressure at that point of a sphere of ``radius_m`` to
    the free-field pressure at its centre without the sphere, for a point source at ``distance_m`` from the
    centre (``inf``: a plane wave). Returns a complex array of the broadcast shape (a Python complex for
    scalars). ``H = 1`` at 0 Hz. ``distance_m`` must exceed ``radius_m``.
    """
    if not radius_m > 0:
        raise ValueError(f"radius_m: must be > 0, got {radius_m}")
    if not distance_m > radius_m:
        raise ValueError(f"distance_m: must exceed radius_m ({radius_m}), got {distance_m}")
    f = np.asarray(freq_hz, dtype=float)
    th = np.asarray(incidence_deg, dtype=float)
    if np.any(f < 0) or not np.all(np.isfinite(f)):
        raise ValueError("freq_hz: must be finite and >= 0")
    if not np.all(np.isfinite(th)):
        raise ValueError("incidence_deg: must be finite")
    scalar = f.ndim == 0 and th.ndim == 0
    f, th = np.broadcast_arrays(f, th)
    shape = f.shape
    f = f.ravel()
    cos_th = np.cos(np.radians(th.ravel()))
    out = np.ones(f.shape, dtype=complex)
    mu_all = 2.0 * np.pi * f * radius_m / sound_speed_mps
    pos = mu_all > 0
    if np.any(pos):
        mu = mu_all[pos]
        c = cos_th[pos]
        rho = distance_m / radius_m
        far = not math.isfinite(rho)
        n_terms = int(math.ceil(float(mu.max()))) + _EXTRA_TERMS   # h_m(mu rho)/h'_m(mu) dies past m ~ mu
        m = np.arange(n_terms)[:, None]                            # (M, 1)
        # the Hankel functions depend on the frequency only, the Legendre polynomials on the angle only
        mu_u, mu_inv = np.unique(mu, return_inverse=True)
        c_u, c_inv = np.unique(c, return_inverse=True)
        legendre = eval_legendre(m, c_u[None, :])[:, c_inv]        # (M, N)
        dh = _hankel2(m, mu_u[None, :], derivative=True)           # (M, U)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            if far:
                ratio = (1.0 / dh)[:, mu_inv]                      # 1 / h'_m(mu)
                terms = ((1j) ** (m - 1)) * (2 * m + 1) * legendre * ratio
                total = np.sum(np.where(np.isfinite(terms), terms, 0.0), axis=0)
                val = total / mu ** 2                              # Eq. (plane wave)
            else:
                h = _hankel2(m, (mu_u * rho)[None, :])
                ratio = (h / dh)[:, mu_inv]                        # h_m(mu rho) / h'_m(mu)
                terms = (2 * m + 1) * legendre * ratio
                total = np.sum(np.where(np.isfinite(terms), terms, 0.0), axis=0)
                val = -(rho / mu) * np.exp(1j * mu * rho) * total
        out[pos] = val
    out = out.reshape(shape)
    return complex(out) if scalar else out


def ear_positions(ear_spacing_m: float = DEFAULT_EAR_SPACING_M) -> np.ndarray:
    """Ear positions ``[[x_m, y_m], ...]`` (2, 2) in the head frame, row 0 the left ear, row 1 the right ear.

    The ears sit on the interaural axis (the head's y axis, positive to the left), ``ear_spacing_m / 2`` from the
    centre.
    """
    if not ear_spacing_m > 0:
        raise ValueError(f"ear_spacing_m: must be > 0, got {ear_spacing_m}")
    half = ear_spacing_m / 2.0
    return np.array([[0.0, half], [0.0, -half]])


def incidence_deg(azimuth_deg):
    """Incidence angles ``(theta_left_deg, theta_right_deg)`` of a source at ``azimuth_deg`` (elevation 0).

    ``cos theta_left = sin(azimuth)`` (the left ear's axis points at +90 deg), ``theta_right = 180 - theta_left``.
    """
    az = np.radians(np.asarray(azimuth_deg, dtype=float))
    left = np.degrees(np.arccos(np.clip(np.sin(az), -1.0, 1.0)))
    return left, 180.0 - left


def lateral_deg(azimuth_deg):
    """The lateral angle (-90..90 deg, positive left) of an azimuth: its front/back mirror inside -90..90."""
    az = np.radians(np.asarray(azimuth_deg, dtype=float))
    return np.degrees(np.arcsin(np.clip(np.sin(az), -1.0, 1.0)))


def itd_s(azimuth_deg, radius_m: float = DEFAULT_RADIUS_M, sound_speed_mps: float = SOUND_SPEED_MPS):
    """Woodworth's interaural time difference (s) of a far source at ``azimuth_deg``: ``(a / c)(phi + sin phi)``.

    ``phi`` is the lateral angle (rad, -pi/2..pi/2) of the azimuth (sources behind mirror to the front). The ITD is
    the arrival time at the RIGHT ear minus that at the LEFT ear: positive for sources on the left.
    """
    phi = np.radians(lateral_deg(azimuth_deg))
    out = (radius_m / sound_speed_mps) * (phi + np.sin(phi))
    return float(out) if np.ndim(out) == 0 else out


def ear_transfer(freq_hz, azimuth_deg, radius_m: float = DEFAULT_RADIUS_M, distance_m: float = math.inf,
                 sound_speed_mps: float = SOUND_SPEED_MPS):
    """Transfer functions ``(H_left, H_right)`` of both ears for a source at ``azimuth_deg`` (0 ahead, + left).

    ``freq_hz`` and ``azimuth_deg`` broadcast; each result is complex of the broadcast shape (the free-field
    pressure at the head centre is the reference, see :func:`sphere_transfer`).
    """
    th_l, th_r = incidence_deg(azimuth_deg)
    return (sphere_transfer(freq_hz, th_l, radius_m, distance_m, sound_speed_mps),
            sphere_transfer(freq_hz, th_r, radius_m, distance_m, sound_speed_mps))


def ear_impulse_responses(azimuth_deg: float, fs_hz: float, n_taps: int = 256,
                          radius_m: float = DEFAULT_RADIUS_M, distance_m: float = math.inf,
                          sound_speed_mps: float = SOUND_SPEED_MPS) -> np.ndarray:
    """FIR impulse responses (2, n_taps) of the left and right ear for a source at ``azimuth_deg``.

    The transfer functions are sampled on the rFFT grid of ``n_taps`` and shifted by ``n_taps // 2`` samples so
    that the (non-causal) sound arriving at the front ear before the head centre stays inside the window: the
    responses carry a bulk delay of ``n_taps // 2`` samples relative to the head centre. A Hann-tapered window
    removes the wrap-around of the truncated response.
    """
    if n_taps < 16:
        raise ValueError(f"n_taps: must be >= 16, got {n_taps}")
    f = np.fft.rfftfreq(n_taps, 1.0 / fs_hz)
    hl, hr = ear_transfer(f, azimuth_deg, radius_m, distance_m, sound_speed_mps)
    shift = np.exp(-2j * np.pi * f * (n_taps // 2) / fs_hz)
    h = np.fft.irfft(np.stack([hl, hr]) * shift, n_taps, axis=-1)
    # Nyquist bin of an even n_taps must be real for irfft; the taper also kills the circular tails
    h *= np.hanning(n_taps)[None, :]
    return h
