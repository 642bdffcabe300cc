"""Time delay of arrival by the Modified Cross-power Spectrum Phase (002 Eq. 4-5).

GCC (002 Eq. 4):  R_ab(tau) = int psi(f) G_ab(f) exp(j 2 pi f tau) df
MCSP (002 Eq. 5): psi(f) = 1 / |G_ab(f)|^rho,  0 <= rho <= 1  (rho=1: PHAT, rho=0: plain CC)

Convention: ``delay_s[p] = t_arrival(mic a) - t_arrival(mic b)`` for pair p = (a, b), i.e. the
sign of 002 Eq. 6 with (m1, m2) = (a, b): positive when the source is farther from mic a. With
G_ab = X_a conj(X_b) the GCC peaks at that lag.

The GCC is evaluated at fractional lags (band-limited interpolation of the inverse DFT) on a grid
of ``lag_step`` samples covering the physically possible delays of the pairs, and the peak is
refined by a parabola through the three best grid points. Everything is vectorised over the pairs
(and frames). Speed (one core): a few hundred lags are evaluated directly (two real matrix
products with a cached (bins x lags) matrix); the wide lag spans of the echo range go through one
zero-padded inverse FFT; the frame-averaged cross-spectra of the 120 pairs of 16 microphones come
from one batched (M x k) (k x M) product per bin; the steered response is a cached sparse map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft
import scipy.sparse

FRAME_STRATEGIES = ("first", "max_energy", "average", "every")


@dataclass(frozen=True)
class MCSPParams:
    """MCSP settings. frame_len in samples; the paper found 1024 & rho=0.5 best for speech."""

    rho: float = 0.5
    frame_len: int = 1024
    band_hz: tuple[float, float] = (150.0, 7500.0)
    lag_step_samples: float = 0.25
    margin_samples: float = 0.5
    average_spectrum: bool = True  # 'average': weight the frame-averaged G (else average weighted G)


def cross_spectra(frames: np.ndarray, pairs: np.ndarray, nfft: int) -> np.ndarray:
    """Cross-power spectra of microphone pairs.

    frames: (..., n_mics, N) float; pairs: (P, 2) mic indices (a, b).
    Returns G: (..., P, nfft//2+1) complex, G = X_a conj(X_b).
    """
    X = np.fft.rfft(frames, n=nfft, axis=-1)
    return X[..., pairs[:, 0], :] * np.conj(X[..., pairs[:, 1], :])


def mcsp_weight(G: np.ndarray, rho: float, eps: float = 1e-12) -> np.ndarray:
    """Apply the MCSP weighting psi = 1/|G|^rho to cross-spectra (002 Eq. 5). Same shape."""
    if not 0.0 <= rho <= 1.0:
        raise ValueError(f"rho: {rho} not in [0, 1]")
    if rho == 0.0:
        return G
    mag = np.abs(G)
    mag_rho = np.sqrt(mag) if rho == 0.5 else mag**rho
    return G / (mag_rho + eps * (mag.max() + eps) ** rho)


_E_CACHE: dict = {}


def _lag_matrix(F: int, lags_samples: np.ndarray, nfft: int, band_bins: slice) -> np.ndarray:
    key = (F, nfft, band_bins.start, band_bins.stop, lags_samples.size, float(lags_samples[0]),
           float(lags_samples[-1]))
    E = _E_CACHE.get(key)
    if E is None:
        k = np.arange(F)[band_bins]
        c = np.full(k.shape, 2.0)
        c[k == 0] = 1.0
        c[k == nfft // 2] = 1.0
        E = np.exp(2j * np.pi * np.outer(k, lags_samples) / nfft) * (c[:, None] / nfft)  # (K, L)
        if len(_E_CACHE) > 64:
            _E_CACHE.clear()
        _E_CACHE[key] = E
    return E


_ER_CACHE: dict = {}


def _lag_matrix_f32(F: int, lags_samples: np.ndarray, nfft: int, band_bins: slice) -> tuple[np.ndarray, np.ndarray]:
    """Real and imaginary parts of ``_lag_matrix`` as contiguous float32 (K, L) (two real GEMMs)."""
    key = (F, nfft, band_bins.start, band_bins.stop, lags_samples.size, float(lags_samples[0]),
           float(lags_samples[-1]))
    E = _ER_CACHE.get(key)
    if E is None:
        Ec = _lag_matrix(F, lags_samples, nfft, band_bins)
        E = (np.ascontiguousarray(Ec.real, dtype=np.float32), np.ascontiguousarray(Ec.imag, dtype=np.float32))
        if len(_ER_CACHE) > 64:
            _ER_CACHE.clear()
        _ER_CACHE[key] = E
    return E


# below this many lags the GCC is evaluated directly at them (a (P, K) x (K, L) product), above
# it through the zero-padded inverse FFT (all up * nfft lags at once)
DIRECT_MAX_LAGS = 256


def gcc_at_lags(W: np.ndarray, lags_samples: np.ndarray, nfft: int, band_bins: slice) -> np.ndarray:
    """Evaluate the GCC (002 Eq. 4) of weighted spectra at fractional lags.

    W: (..., F) weighted cross-spectra with F = nfft//2+1; lags_samples: (L,) lags (samples).
    band_bins: slice of frequency bins to integrate. Returns (..., L) real.
    R(tau) = sum_k c_k Re(W_k exp(j 2 pi k tau / nfft)) / nfft, c_k = 2 (1 at DC/Nyquist): the
    inverse real DFT evaluated at fractional tau (band-limited interpolation).
    """
    E = _lag_matrix(W.shape[-1], lags_samples, nfft, band_bins)
    return (W[..., band_bins] @ E).real


def parabolic_peak(cc: np.ndarray, lags: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Peak of sampled curves with a parabola through the best grid point and its neighbours.

    cc: (..., L); lags: (L,) uniform; valid: (..., L) bool (physically possible lags).
    Returns (peak_lag (...,), peak_value (...,)), same unit as lags.
    """
    masked = np.where(valid, cc, -np.inf)
    i = np.argmax(masked, axis=-1)
    L = cc.shape[-1]
    im = np.clip(i - 1, 0, L - 1)
    ip = np.clip(i + 1, 0, L - 1)
    y0 = np.take_along_axis(cc, i[..., None], -1)[..., 0]
    ym = np.take_along_axis(cc, im[..., None], -1)[..., 0]
    yp = np.take_along_axis(cc, ip[..., None], -1)[..., 0]
    denom = ym - 2.0 * y0 + yp
    inner = (i > 0) & (i < L - 1) & (denom < 0)
    off = np.where(inner, 0.5 * (ym - yp) / np.where(inner, denom, 1.0), 0.0)
    off = np.clip(off, -0.5, 0.5)
    step = lags[1] - lags[0]
    peak = y0 - 0.25 * (ym - yp) * off
    return lags[i] + off * step, np.where(inner, peak, y0)


def pair_max_delay_samples(mics_m: np.ndarray, pairs: np.ndarray, fs_hz: float, c_mps: float) -> np.ndarray:
    """Physical maximum |delay| per pair: |m_a - m_b| / c * fs. (P,) samples."""
    return np.linalg.norm(mics_m[pairs[:, 0]] - mics_m[pairs[:, 1]], axis=1) / c_mps * fs_hz


def mcsp_delays(
    frames: np.ndarray,
    pairs: np.ndarray,
    max_delay_samples: np.ndarray,
    fs_hz: float,
    params: MCSPParams = MCSPParams(),
    average: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """MCSP TDOA of each pair with sub-sample peak interpolation (002 Eq. 4-5).

    frames: (n_frames, n_mics, N) or (n_mics, N) float signals; pairs: (P, 2);
    max_delay_samples: (P,) physical limit per pair (002: delays beyond aperture/c are impossible).
    average: combine the frames before peak picking (002 'average' strategy): by default the
    cross-spectra are averaged and then weighted (psi from the averaged |G|), else the weighted
    spectra (GCC functions) are averaged; both beat averaging peak positions.
    Returns (delay_s, peak): (n_frames, P) or (P,) seconds, and the normalised GCC peak height
    in [-1, 1] (1 = fully coherent pair).
    """
    frames = np.asarray(frames, dtype=np.float64)
    single = frames.ndim == 2
    if single:
        frames = frames[None]
    X, nfft = spectra(frames, pad=True)
    return mcsp_delays_from_spectra(X, nfft, pairs, max_delay_samples, fs_hz, params, average, single)


def spectra(frames: np.ndarray, pad: bool = False) -> tuple[np.ndarray, int]:
    """Spectra of frames (..., n_mics, N): (X (..., n_mics, nfft//2+1), nfft).

    nfft = N (next power of 2): the physical lags (< 20 samples for a 30 cm array) are far from
    the circular wrap at +-N/2, so zero padding to 2N (pad=True) changes little and costs double."""
    N = frames.shape[-1]
    nfft = 1 << int(np.ceil(np.log2((2 if pad else 1) * N)))
    return scipy.fft.rfft(frames, n=nfft, axis=-1), nfft


def averaged_cross_spectra(X: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Frame-averaged cross-spectra G_ab = mean_k X_a conj(X_b) (002 'average' strategy).

    X: (n_frames, n_mics, F); pairs: (P, 2). Returns (P, F). When the pairs cover few mics many
    times (all 120 pairs of 16) one batched (F, M, k) @ (F, k, M) product gives the whole
    cross-spectral matrix faster than P elementwise products; otherwise the pairs are gathered.
    """
    mics, inv = np.unique(pairs, return_inverse=True)
    inv = inv.reshape(pairs.shape)
    if 2 * len(pairs) >= len(mics) ** 2 // 2:
        Xs = np.ascontiguousarray(X[:, mics].transpose(2, 1, 0))  # (F, M, k)
        S = Xs @ Xs.conj().transpose(0, 2, 1)  # (F, M, M)
        G = S.reshape(S.shape[0], -1)[:, inv[:, 0] * len(mics) + inv[:, 1]].T
    else:  # frame by frame (numpy's complex einsum is several times slower)
        G = X[0, pairs[:, 0]] * np.conj(X[0, pairs[:, 1]])
        for q in range(1, X.shape[0]):
            G += X[q, pairs[:, 0]] * np.conj(X[q, pairs[:, 1]])
    return G / X.shape[0]


def mcsp_gcc(
    X: np.ndarray,
    nfft: int,
    pairs: np.ndarray,
    max_delay_samples: np.ndarray,
    fs_hz: float,
    params: MCSPParams = MCSPParams(),
    average: bool = False,
    lag_span_samples: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised MCSP GCC functions of pairs on a fractional lag grid (002 Eq. 4-5).

    X: (n_frames, n_mics, F) spectra (``spectra``). Returns (cc, lags, lim): cc (n_frames or 1,
    P, L) GCC divided by its largest possible value (1 = fully coherent), lags (L,) samples,
    lim (P,) the physical |lag| limit per pair plus the margin (samples). lag_span_samples: the
    lag grid covers at least +-this (echo lags beyond the physical limits, range_cues.py); lim and
    so the direct-path peak picking are unchanged.
    """
    if average and params.average_spectrum and X.shape[0] > 1:
        # frame-averaged cross-spectra of the pairs' mics via one batched product per bin
        W = mcsp_weight(averaged_cross_spectra(X, pairs)[None], params.rho)
    else:
        G = X[..., pairs[:, 0], :] * np.conj(X[..., pairs[:, 1], :])
        W = mcsp_weight(G, params.rho)
        if average:
            W = W.mean(axis=0, keepdims=True)
    lo = max(1, int(np.floor(params.band_hz[0] * nfft / fs_hz)))
    hi = min(nfft // 2, int(np.ceil(params.band_hz[1] * nfft / fs_hz)))
    lim = np.asarray(max_delay_samples, dtype=np.float64) + params.margin_samples
    up = int(round(1.0 / params.lag_step_samples))
    span = min(max(float(lim.max()), float(lag_span_samples)), nfft / 2 - 2.0)
    n_half = int(np.ceil((span + params.lag_step_samples) * up))
    lags = np.arange(-n_half, n_half + 1) / up
    norm = 2.0 * np.abs(W[..., lo : hi + 1]).sum(axis=-1) / nfft + 1e-30
    if len(lags) <= DIRECT_MAX_LAGS:
        # 002 Eq. 4 evaluated at the lags themselves: Re(W E) = Wr Er - Wi Ei (``gcc_at_lags``)
        Er, Ei = _lag_matrix_f32(W.shape[-1], lags, nfft, slice(lo, hi + 1))
        Wb = W[..., lo : hi + 1]
        cc = np.ascontiguousarray(Wb.real) @ Er - np.ascontiguousarray(Wb.imag) @ Ei
        cc *= (1.0 / norm)[..., None].astype(cc.dtype)
        return cc, lags, lim
    # band-limited interpolation: zero-padded inverse DFT at 1/up-sample lags (002 Eq. 4); the
    # odd bins are negated, which delays the result by half its length (exp(-j pi k) = (-1)^k),
    # so the lags -n_half..n_half are one contiguous slice around the middle
    M = up * nfft
    Wb = np.zeros(W.shape[:-1] + (M // 2 + 1,), dtype=np.complex64)
    Wb[..., lo : hi + 1] = W[..., lo : hi + 1]
    Wb[..., 1::2] *= -1.0
    r = scipy.fft.irfft(Wb, M, axis=-1)
    cc = r[..., M // 2 - n_half : M // 2 + n_half + 1] * (up / norm)[..., None].astype(r.dtype)
    return cc, lags, lim


def pick_delays(cc: np.ndarray, lags: np.ndarray, lim: np.ndarray, fs_hz: float,
                center_samples: np.ndarray | None = None, halfwidth_samples: float = 1.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Peak picking with parabolic interpolation inside the physical limits, optionally only
    within ``halfwidth_samples`` of predicted lags ``center_samples`` (P,).
    cc: (..., P, L). Returns (delay_s (..., P), peak (..., P))."""
    if center_samples is not None:
        # only a window of grid points around each prediction is read (the grid is uniform)
        step = lags[1] - lags[0]
        h = int(np.floor(halfwidth_samples / step + 1e-9))
        c = np.asarray(center_samples, dtype=np.float64)
        i0 = np.rint((c - lags[0]) / step).astype(int)
        win = np.clip(i0[:, None] + np.arange(-h - 1, h + 2)[None, :], 0, len(lags) - 1)  # (P, 2h+3)
        lw = lags[win]
        valid = (np.abs(lw) <= lim[:, None]) & (np.abs(lw - c[:, None]) <= halfwidth_samples)
        valid[:, 0] = valid[:, -1] = False  # the guard points only serve the parabola
        ok = valid.any(axis=1)
        if ok.all():
            ccw = np.take_along_axis(cc, np.broadcast_to(win, cc.shape[:-2] + win.shape), axis=-1)
            lag, peak = parabolic_peak_rows(ccw, lw, np.broadcast_to(valid, ccw.shape), step)
            return np.clip(lag, -lim, lim) / fs_hz, peak
    valid = np.abs(lags)[None, :] <= lim[:, None]
    if center_samples is not None:
        valid = valid & (np.abs(lags[None, :] - np.asarray(center_samples)[:, None]) <= halfwidth_samples)
        valid[~valid.any(axis=1)] = np.abs(lags)[None, :] <= lim[~valid.any(axis=1), None]
    lag, peak = parabolic_peak(cc, lags, np.broadcast_to(valid, cc.shape))
    return np.clip(lag, -lim, lim) / fs_hz, peak


def parabolic_peak_rows(cc: np.ndarray, lags_rows: np.ndarray, valid: np.ndarray, step: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """``parabolic_peak`` on per-row lag windows: cc (..., P, W) read at lags_rows (P, W)
    (consecutive grid points, ``step`` apart). The window's end points are guards: they are
    never the peak but feed the parabola of their neighbour, so the result equals the full-grid
    peak picking restricted to the valid points."""
    masked = np.where(valid, cc, -np.inf)
    i = np.argmax(masked, axis=-1)
    y0 = np.take_along_axis(cc, i[..., None], -1)[..., 0]
    ym = np.take_along_axis(cc, (i - 1)[..., None], -1)[..., 0]
    yp = np.take_along_axis(cc, (i + 1)[..., None], -1)[..., 0]
    denom = ym - 2.0 * y0 + yp
    lag0 = np.take_along_axis(np.broadcast_to(lags_rows, cc.shape), i[..., None], -1)[..., 0]
    # the full-grid version refuses the parabola at the grid's ends
    lm = np.take_along_axis(np.broadcast_to(lags_rows, cc.shape), (i - 1)[..., None], -1)[..., 0]
    lp = np.take_along_axis(np.broadcast_to(lags_rows, cc.shape), (i + 1)[..., None], -1)[..., 0]
    inner = (denom < 0) & (lm < lag0) & (lp > lag0)
    off = np.where(inner, 0.5 * (ym - yp) / np.where(inner, denom, 1.0), 0.0)
    off = np.clip(off, -0.5, 0.5)
    peak = y0 - 0.25 * (ym - yp) * off
    return lag0 + off * step, np.where(inner, peak, y0)


def steered_response(cc: np.ndarray, lags: np.ndarray, tau_samples: np.ndarray) -> np.ndarray:
    """Sum over pairs of the GCC at hypothesised lags (linear interpolation on the lag grid).

    cc: (P, L); tau_samples: (..., P) predicted lags per hypothesis. Returns (...,) scores."""
    step = lags[1] - lags[0]
    f = np.clip((tau_samples - lags[0]) / step, 0, len(lags) - 1.000001)
    i = f.astype(int)
    w = f - i
    p = np.arange(cc.shape[0])
    return ((1 - w) * cc[p, i] + w * cc[p, i + 1]).sum(axis=-1)


def steering_matrix(tau_samples: np.ndarray, lags: np.ndarray) -> scipy.sparse.csr_matrix:
    """``steered_response`` as a sparse linear map: score = A @ cc.ravel() for cc (P, L).

    tau_samples: (H, P) predicted lags of H hypotheses. A: (H, P*L), two weights per pair (the
    same linear interpolation); built once per hypothesis grid and lag grid, then each frame's
    scores are one sparse product instead of 2*H*P gathers."""
    H, P = tau_samples.shape
    L = len(lags)
    step = lags[1] - lags[0]
    f = np.clip((tau_samples - lags[0]) / step, 0, L - 1.000001)
    i = f.astype(int)
    w = f - i
    col = (np.arange(P) * L)[None, :] + i
    rows = np.repeat(np.arange(H), 2 * P)
    cols = np.stack([col, col + 1], axis=-1).reshape(-1)
    vals = np.stack([1.0 - w, w], axis=-1).reshape(-1).astype(np.float32)  # cc is float32: no upcast copy
    return scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(H, P * L), dtype=np.float32)


def mcsp_delays_from_spectra(
    X: np.ndarray,
    nfft: int,
    pairs: np.ndarray,
    max_delay_samples: np.ndarray,
    fs_hz: float,
    params: MCSPParams = MCSPParams(),
    average: bool = False,
    single: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """``mcsp_delays`` on precomputed spectra X (n_frames, n_mics, F) (reused across pairings)."""
    cc, lags, lim = mcsp_gcc(X, nfft, pairs, max_delay_samples, fs_hz, params, average)
    delay_s, peak = pick_delays(cc, lags, lim, fs_hz)
    if single or average:
        return delay_s[0], peak[0]
    return delay_s, peak


def frame_signal(x: np.ndarray, frame_len: int, hop: int) -> np.ndarray:
    """Split (n_ch, n) into frames (n_frames, n_ch, frame_len) (trailing partial frame dropped)."""
    n = x.shape[-1]
    n_frames = max(0, (n - frame_len) // hop + 1)
    idx = np.arange(frame_len)[None, :] + hop * np.arange(n_frames)[:, None]
    return np.transpose(x[:, idx], (1, 0, 2))


def choose_frames(energy_db: np.ndarray, active: np.ndarray, strategy: str) -> list[np.ndarray]:
    """Which frames of an activity segment feed one localization (002 4.1 frame strategies).

    energy_db: (n_frames,); active: (n_frames,) bool, the frames of ONE segment.
    strategy: 'first' (first detected frame; least affected by echoes), 'max_energy' (highest
    SNR), 'average' (all active frames, averaged), 'every' (one localization per active frame).
    Returns a list of index arrays, one per localization.
    """
    idx = np.flatnonzero(active)
    if idx.size == 0:
        return []
    if strategy == "first":
        return [idx[:1]]
    if strategy == "max_energy":
        return [idx[[int(np.argmax(energy_db[idx]))]]]
    if strategy == "average":
        return [idx]
    if strategy == "every":
        return [idx[i : i + 1] for i in range(idx.size)]
    raise ValueError(f"frame_strategy: {strategy!r} not one of {FRAME_STRATEGIES}")
