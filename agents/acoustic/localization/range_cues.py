"""Source range from the floor and ceiling echoes at a known bearing (image sources, known room height).

A 30 cm planar array barely sees wavefront curvature at 1.5-4 m (the near-field term of the pair
delays is ~0.1-0.3 samples, below the reverberant bias), so the geometric range is unobservable.
The room, however, makes the range observable: the floor and the ceiling are mirrors whose image
sources lie straight below / above the source, at the SAME horizontal bearing and range r but at
heights -z and 2 H - z (H: ceiling height, z: emitter height; Allen & Berkley 1979, image method).
Their extra path length

    T_k(r) = sqrt(r^2 + dz_k^2) - sqrt(r^2 + dz_0^2),   dz_0 = z - z_a,
    dz_floor = -z - z_a,  dz_ceiling = 2 H - z - z_a       (z_a: array height)      (1)

changes by 8-25 samples per metre at 16 kHz (speech at 1.6 m: floor and ceiling echoes nearly
coincide; footsteps at 0.1 m: the floor echo merges with the direct sound, the ceiling echo is
the cue). The cross-spectrum of a microphone pair (a, b) whitened by MCSP / PHAT (002 Eq. 4-5)
contains, besides the direct-path peak at t_a - t_b, cross terms direct x echo at lags
t^k_a - t_b and t_a - t^k_b (t: arrival times in samples). Summing the pair GCCs at those lags
predicted for a range hypothesis r (an echo-steered response; the use of known reflections for
range with a compact array follows Ribeiro, Zhang & Florencio, "Using reverberation to improve
range and elevation discrimination for microphone array sound source localization", IEEE TASLP
18(7), 2010) gives a score over r whose maximum is the range:

    S(r) = 1/(2 K P) sum_k sum_(a,b) [ R_ab(t^k_a(r) - t_b(r)) + R_ab(t_a(r) - t^k_b(r)) ]     (2)

Uncertainty: the echo lag is picked with a std sigma_T (samples; calibrated on simulated rooms,
``echo_sigma_samples``), so sigma_r = sigma_T / |dT/dr| (samples per metre, from (1)). The fix is
trusted only when the peak stands out (``prominence``: the peak over the robust spread of S off
the peak) and no second peak at another range comes close (``second_ratio``); otherwise the
caller publishes a bearing only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _vertical_images(z: float, za: float, ceiling_m: float) -> np.ndarray:
    """dz (m, relative to the array) of the vertical image sources up to second order: floor
    (-z), ceiling (2H - z), floor-then-ceiling (2H + z), ceiling-then-floor (-2H + z). (4,)"""
    H = ceiling_m
    return np.array([-z, 2.0 * H - z, 2.0 * H + z, -2.0 * H + z]) - za


def _image_mask(source_height_m: float, array_height_m: float, ceiling_m: float,
                min_separation_m: float = 0.6) -> np.ndarray:
    """Which of ``_vertical_images`` ``image_dz_m`` keeps, (4,) bool."""
    z, za = float(source_height_m), float(array_height_m)
    cand = _vertical_images(z, za, ceiling_m)
    return np.abs(cand - (z - za)) >= min_separation_m


def image_dz_m(source_height_m: float, array_height_m: float, ceiling_m: float,
               min_separation_m: float = 0.6) -> np.ndarray:
    """Heights (m) relative to the array of the floor / ceiling image sources used, Eq. (1).

    First and second order (``_vertical_images``): a footstep's ceiling echo comes twice, from
    2H - z and (floor, then ceiling) 2H + z, 8 samples apart; fitting only the first one locks
    on the second at ~0.4 m too short a range. Images whose vertical distance to the source is
    below ``min_separation_m`` (a footstep's floor echo merges with the direct sound) are
    dropped. Returns (K,) dz_k (may be empty)."""
    z, za = float(source_height_m), float(array_height_m)
    cand = _vertical_images(z, za, ceiling_m)
    return cand[np.abs(cand - (z - za)) >= min_separation_m]


def arrival_samples(theta_rad: float, r_m: np.ndarray, dz_m: float, mics_m: np.ndarray,
                    c_mps: float, fs_hz: float) -> np.ndarray:
    """Propagation time (samples) from (r cos theta, r sin theta, dz) to each mic (sensor frame).

    r_m: (R,) horizontal ranges (m); mics_m: (M, 2) (m) at height 0. Returns (R, M)."""
    p = np.stack([np.cos(theta_rad) * r_m, np.sin(theta_rad) * r_m], axis=-1)  # (R, 2)
    d2 = ((p[:, None, :] - mics_m[None]) ** 2).sum(-1) + dz_m**2
    return np.sqrt(d2) / c_mps * fs_hz


def echo_delay_samples(r_m, dz0_m: float, dzk_m: float, c_mps: float, fs_hz: float):
    """Eq. (1): extra path of image k over the direct path at the array centre (samples)."""
    r = np.asarray(r_m, dtype=np.float64)
    return (np.sqrt(r**2 + dzk_m**2) - np.sqrt(r**2 + dz0_m**2)) / c_mps * fs_hz


def echo_delay_slope(r_m: float, dz0_m: float, dzk_m: np.ndarray, c_mps: float, fs_hz: float) -> float:
    """|dT/dr| (samples per metre) of Eq. (1), root-sum-square over the images (their information adds)."""
    dzk = np.atleast_1d(dzk_m)
    s = (r_m / np.sqrt(r_m**2 + dzk**2) - r_m / np.sqrt(r_m**2 + dz0_m**2)) / c_mps * fs_hz
    return float(np.sqrt(np.sum(s**2)))


def _interp(cc: np.ndarray, lags: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """cc (P, L) at lags tau (..., P) by linear interpolation on the uniform lag grid."""
    step = lags[1] - lags[0]
    L = cc.shape[1]
    f = np.clip((tau - lags[0]) / step, 0, L - 1.000001)
    i = f.astype(np.int64)
    w = f - i
    flat = i + L * np.arange(cc.shape[0])
    c = cc.ravel()
    return c[flat] + w * (c[flat + 1] - c[flat])


def echo_score_images(cc: np.ndarray, lags: np.ndarray, pairs: np.ndarray, mics_m: np.ndarray, theta_rad: float,
                      r_grid_m: np.ndarray, dz0_m: float, dzk_m: np.ndarray, c_mps: float, fs_hz: float,
                      nearest: bool = False) -> np.ndarray:
    """Eq. (2) per image: (K, R), the mean over pairs and the two cross terms of image k's lags.

    cc: (P, L) normalised pair GCCs (agents/acoustic/localization/mcsp.py ``mcsp_gcc``) on lags (L,) samples,
    covering the echo lags; pairs: (P, 2) mic indices; mics_m: (M, 2) sensor frame; theta_rad:
    the source bearing (sensor frame); r_grid_m: (R,) horizontal ranges; dz0_m: source height
    minus array height; dzk_m: (K,) image heights relative to the array (``image_dz_m``);
    nearest: coarse searches: arrival times rounded to the lag grid (a fraction of a sample) each,
    their differences read as integer grid indices (one gather, no interpolation)."""
    used, inv = np.unique(pairs, return_inverse=True)
    ia, ib = inv.reshape(pairs.shape).T
    dzk = np.asarray(dzk_m, dtype=np.float64).reshape(-1)
    p = np.stack([np.cos(theta_rad) * r_grid_m, np.sin(theta_rad) * r_grid_m], axis=-1)
    h2 = ((p[:, None, :] - mics_m[None, used]) ** 2).sum(-1)  # horizontal distance^2 (R, U)
    k = fs_hz / c_mps
    t0 = np.sqrt(h2 + float(dz0_m) ** 2) * k  # (R, U) samples
    tk = np.sqrt(h2[None] + dzk[:, None, None] ** 2) * k  # (K, R, U)
    L = cc.shape[1]
    if not nearest:
        tau = np.stack([tk[..., ia] - t0[None][..., ib], t0[None][..., ia] - tk[..., ib]])  # (2, K, R, P)
        return _interp(cc, lags, tau).mean(axis=(0, 3))
    inv_step = 1.0 / (lags[1] - lags[0])
    q0 = np.rint(t0 * inv_step).astype(np.int32)
    qk = np.rint(tk * inv_step).astype(np.int32)
    c0 = np.int32(np.rint(-lags[0] * inv_step))
    row = L * np.arange(len(pairs), dtype=np.int32)
    flat = cc.ravel()
    i1 = np.clip(qk[..., ia] - q0[None][..., ib] + c0, 0, L - 1) + row   # per row: never another pair's GCC
    i2 = np.clip(q0[None][..., ia] - qk[..., ib] + c0, 0, L - 1) + row
    return (flat[i1].sum(axis=-1) + flat[i2].sum(axis=-1)) / (2.0 * len(pairs))


def echo_score_heights(cc: np.ndarray, lags: np.ndarray, pairs: np.ndarray, mics_m: np.ndarray, theta_rad: float,
                       r_grid_m: np.ndarray, dz0_m: np.ndarray, dzk_m: np.ndarray, c_mps: float,
                       fs_hz: float) -> np.ndarray:
    """Eq. (2) at several emitter heights at once, interpolated: (Z, R), the mean over pairs, images
    and the two cross terms. dz0_m: (Z,) source heights minus the array height; dzk_m: (Z, K) their
    images (``image_dz_m``, same K for all). Other arguments as :func:`echo_score_images`."""
    used, inv = np.unique(pairs, return_inverse=True)
    ia, ib = inv.reshape(pairs.shape).T
    dz0 = np.asarray(dz0_m, dtype=np.float64).reshape(-1)
    dzk = np.asarray(dzk_m, dtype=np.float64).reshape(len(dz0), -1)
    p = np.stack([np.cos(theta_rad) * r_grid_m, np.sin(theta_rad) * r_grid_m], axis=-1)
    h2 = ((p[:, None, :] - mics_m[None, used]) ** 2).sum(-1)  # (R, U)
    k = fs_hz / c_mps
    t0 = np.sqrt(h2[None] + dz0[:, None, None] ** 2)[:, None] * k  # (Z, 1, R, U)
    tk = np.sqrt(h2[None, None] + dzk[:, :, None, None] ** 2) * k  # (Z, K, R, U)
    tau = np.stack([tk[..., ia] - t0[..., ib], t0[..., ia] - tk[..., ib]])  # (2, Z, K, R, P)
    return _interp(cc, lags, tau).mean(axis=(0, 2, 4))


def echo_score(cc: np.ndarray, lags: np.ndarray, pairs: np.ndarray, mics_m: np.ndarray, theta_rad: float,
               r_grid_m: np.ndarray, dz0_m: float, dzk_m: np.ndarray, c_mps: float, fs_hz: float) -> np.ndarray:
    """Echo-steered response S(r), Eq. (2): the mean GCC value over pairs, images and the two cross
    terms, (R,). Arguments as :func:`echo_score_images`."""
    return echo_score_images(cc, lags, pairs, mics_m, theta_rad, r_grid_m, dz0_m, dzk_m, c_mps, fs_hz).mean(axis=0)


def height_scan(S_k: np.ndarray, r_grid_m: np.ndarray, z0_m: float, array_height_m: float, ceiling_m: float,
                heights_m: np.ndarray, c_mps: float, fs_hz: float) -> np.ndarray:
    """S(z, r) over emitter heights from the per-image profiles at the assumed height z0 (Eq. 2).

    An image's cross terms depend on (r, z) almost only through its extra delay T_k(r, z) of Eq. (1)
    (the per-microphone offsets move by < 0.05 sample over +-0.2 m of height at 1-8 m), so its profile
    S_k(r) at z0, read as a function of T_k(r, z0), gives its value at any (r, z) with the same delay:
    S(z, r) = mean_k S_k(T_k(r, z)). A talker whose mouth is not at z0 splits the floor and ceiling
    echoes (one moves up, the other down in delay); the scan finds the height that brings them back
    together. S_k: (K, R) from :func:`echo_score_images`; heights_m: (Z,). Returns (Z, R)."""
    za = float(array_height_m)
    keep = _image_mask(z0_m, za, ceiling_m)
    T0 = echo_delay_samples(r_grid_m[None], z0_m - za, _vertical_images(z0_m, za, ceiling_m)[keep][:, None],
                            c_mps, fs_hz)  # (K, R), decreasing in r
    zs = np.asarray(heights_m, dtype=np.float64)
    dzk = np.stack([_vertical_images(float(z), za, ceiling_m)[keep] for z in zs])  # (Z, K)
    Tz = echo_delay_samples(r_grid_m[None, None], (zs - za)[:, None, None], dzk[:, :, None], c_mps, fs_hz)
    acc = np.zeros((len(zs), len(r_grid_m)))
    for k in range(S_k.shape[0]):
        lo = float(S_k[k].min())
        acc += np.interp(Tz[:, k], T0[k][::-1], S_k[k][::-1], left=lo, right=lo)
    return acc / max(S_k.shape[0], 1)


def max_echo_lag_samples(r_min_m: float, dz0_m: float, dzk_m: np.ndarray, aperture_m: float,
                         c_mps: float, fs_hz: float) -> float:
    """Largest |lag| (samples) Eq. (2) reads: the echo delay at the smallest range plus the aperture."""
    dzk = np.atleast_1d(dzk_m)
    if dzk.size == 0:
        return 0.0
    T = echo_delay_samples(r_min_m, dz0_m, dzk, c_mps, fs_hz)
    return float(np.max(np.abs(T)) + aperture_m / c_mps * fs_hz + 2.0)


@dataclass
class EchoRange:
    """Echo ranging result. r_m: horizontal range (m); sigma_r_m: its std (m); prominence: peak
    height over the robust spread of S away from the peak; second_ratio: best score farther than
    ``exclusion_m`` from the peak over the peak (both above the median); ok: trusted."""

    r_m: float
    sigma_r_m: float
    prominence: float
    second_ratio: float
    slope_samples_per_m: float
    ok: bool
    height_m: float = float("nan")  # emitter height used / estimated (m)


def _parabolic(S: np.ndarray, i: int) -> float:
    """Sub-grid offset (grid steps, |.| <= 0.5) of the maximum of S at index i."""
    if 0 < i < len(S) - 1:
        den = S[i - 1] - 2.0 * S[i] + S[i + 1]
        if den < 0:
            return float(np.clip(0.5 * (S[i - 1] - S[i + 1]) / den, -0.5, 0.5))
    return 0.0


def echo_range(cc: np.ndarray, lags: np.ndarray, pairs: np.ndarray, mics_m: np.ndarray, theta_rad: float,
               source_height_m: float, array_height_m: float, ceiling_m: float, c_mps: float, fs_hz: float,
               range_min_m: float, range_max_m: float, sigma_samples: float, height_std_m: float = 0.0,
               step_m: float = 0.01, min_prominence: float = 4.0, max_second_ratio: float = 0.7,
               exclusion_m: float = 0.3, coarse_step_m: float = 0.04, height_search_m: float = 0.0,
               height_step_m: float = 0.02) -> EchoRange | None:
    """Horizontal range (and, with a height search, the emitter height) from the floor / ceiling
    echoes (Eq. 1-2). None when no image is usable.

    Per-image profiles S_k(r) at the assumed emitter height z0 on [range_min_m, range_max_m] every
    coarse_step_m (nearest lag-grid points; an echo peak is ~1 sample wide, i.e. 4-12 cm of range). With
    height_search_m > 0 the heights z0 +- height_search_m (every height_step_m) are scanned through the
    per-image delays (:func:`height_scan`, no new GCC reads) and S(r) is the best over height; then
    every step_m within one coarse step of the best at the chosen height, parabolic refinement.
    Trusted (``ok``) when the peak stands out: prominence (peak over the robust spread of S) >=
    min_prominence and the best peak farther than exclusion_m below max_second_ratio of it (both above
    the median). std: the image delays' Fisher information with std sigma_samples each and a prior of
    std height_std_m on the height (``range_std_m``). Without the search, 0.1 m of height error moves a
    talker's range by ~0.2 m (the argmax follows one of the two split echoes) or fails the gates.
    See ``echo_score_images`` for the array arguments."""
    za = float(array_height_m)
    z0 = float(source_height_m)
    dzk = image_dz_m(z0, za, ceiling_m)
    if dzk.size == 0:
        return None
    rg = np.arange(range_min_m, range_max_m + 0.5 * coarse_step_m, coarse_step_m)
    # coarse pass at the nearest lag-grid points (the fine pass below interpolates)
    S_k = echo_score_images(cc, lags, pairs, mics_m, theta_rad, rg, z0 - za, dzk, c_mps, fs_hz, nearest=True)
    z_best = z0
    if height_search_m > 0:
        zs = z0 + np.arange(-height_search_m, height_search_m + 0.5 * height_step_m, height_step_m)
        S2 = height_scan(S_k, rg, z0, za, ceiling_m, zs, c_mps, fs_hz)
        iz = int(np.unravel_index(np.argmax(S2), S2.shape)[0])
        z_best = float(zs[iz])
        S = S2.max(axis=0)
    else:
        S = S_k.mean(axis=0)
    i = int(np.argmax(S))
    keep = _image_mask(z0, za, ceiling_m)
    dzk_best = _vertical_images(z_best, za, ceiling_m)[keep]
    fine = np.arange(rg[i] - coarse_step_m, rg[i] + coarse_step_m + 0.5 * step_m, step_m)
    fine = fine[(fine >= range_min_m) & (fine <= range_max_m)]
    # fine pass, all pairs, interpolated: range around the coarse best, and the height around its best
    z_fine = [z_best] if height_search_m <= 0 else \
        [z for z in z_best + height_step_m * np.arange(-2, 3) if abs(z - z0) <= height_search_m + 1e-9]
    z_fine = np.asarray(z_fine, dtype=np.float64)
    Sf_z = echo_score_heights(cc, lags, pairs, mics_m, theta_rad, fine, z_fine - za,
                              np.stack([_vertical_images(float(z), za, ceiling_m)[keep] for z in z_fine]), c_mps, fs_hz)
    iz = int(np.argmax(Sf_z.max(axis=1)))  # the first height reaching the best score
    z_best, Sf = float(z_fine[iz]), Sf_z[iz]
    j = int(np.argmax(Sf))
    dzk_best = _vertical_images(z_best, za, ceiling_m)[keep]
    r = float(fine[j]) + _parabolic(Sf, j) * step_m
    far = np.abs(rg - rg[i]) > exclusion_m
    med = float(np.median(S))
    spread = 1.4826 * float(np.median(np.abs(S - med))) + 1e-12
    prom = (float(S[i]) - med) / spread
    second = (float(S[far].max()) - med) / max(float(S[i]) - med, 1e-12) if far.any() else 0.0
    ok = bool(prom >= min_prominence and second <= max_second_ratio and 0 < i < len(rg) - 1)
    slope = echo_delay_slope(r, z_best - za, dzk_best, c_mps, fs_hz)
    sigma_r = range_std_m(r, z_best, za, ceiling_m, c_mps, fs_hz, sigma_samples, height_std_m,
                          estimated_height=height_search_m > 0, mask=keep)
    return EchoRange(r, float(sigma_r), float(prom), float(second), slope, ok, z_best)


def range_std_m(r_m: float, source_height_m: float, array_height_m: float, ceiling_m: float, c_mps: float,
                fs_hz: float, sigma_samples: float, height_std_m: float, estimated_height: bool = False,
                mask: np.ndarray | None = None) -> float:
    """Range std (m) of the echo fit from the image delays of Eq. (1).

    Each image delay T_k has std sigma_samples; with s_k = dT_k/dr and g_k = dT_k/dz (samples
    per m, numerical). Height assumed (estimated_height False): the least-squares range has variance
    sigma^2 / sum s^2, and an emitter height off by dz moves it by -(sum s g / sum s^2) dz, added with
    std height_std_m. Height estimated jointly: the (r, z) posterior with information
    J'J / sigma^2 + diag(0, 1 / height_std_m^2), J = [s g]; its r marginal."""
    keep = _image_mask(source_height_m, array_height_m, ceiling_m) if mask is None else mask

    def T(r, z):
        dzk = _vertical_images(z, array_height_m, ceiling_m)[keep]
        return (np.sqrt(r**2 + dzk**2) - np.sqrt(r**2 + (z - array_height_m) ** 2)) / c_mps * fs_hz

    e = 1e-4
    z = source_height_m
    s = (T(r_m + e, z) - T(r_m - e, z)) / (2 * e)
    g = (T(r_m, z + e) - T(r_m, z - e)) / (2 * e)
    ss = max(float(s @ s), 1e-12)
    if not estimated_height:
        return float(np.sqrt(sigma_samples**2 / ss + (float(s @ g) / ss * height_std_m) ** 2))
    J = np.stack([s, g], axis=1)
    info = J.T @ J / sigma_samples**2 + np.diag([0.0, 1.0 / max(height_std_m, 1e-6) ** 2])
    return float(np.sqrt(np.linalg.inv(info)[0, 0]))
