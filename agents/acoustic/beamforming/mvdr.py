"""STFT-domain MVDR and delay-and-sum beamforming toward a near-field point (002 sec. 4.2).

The array listens to one position (x, y) in the site frame. Each frame of the multichannel signal is
transformed with an FFT, weighted per frequency bin and summed over microphones,
``Z(f, t) = w(f)^H Y(f, t)``, and the mono signal is rebuilt by overlap-add of the inverse FFTs
(002 sec. 4.2.2, Fig. 13).

Weights:

* delay-and-sum (002 sec. 4.2.1): ``w = d / (d^H d)``;
* MVDR (002 Eq. 7): ``w = R^-1 d / (d^H R^-1 d)`` with ``R`` the noise/interference cross power
  spectral density, estimated from frames where the target is silent, plus diagonal loading.

Both are distortionless: ``w^H d = 1``, so a source at the steered point reaches the output exactly as
it reaches the reference microphone (anechoic model).

Conventions: signals are ``(M, N)`` float arrays (mics x samples), STFTs are ``(M, F, T)`` complex
(mics x bins x frames), weights and steering vectors are ``(F, M)`` complex, ``F = n_fft // 2 + 1``.
Positions in metres, speed of sound in m/s, frequencies in Hz.
"""

from __future__ import annotations

import numpy as np

SPEED_OF_SOUND_MPS = 343.0
DEFAULT_N_FFT = 2048   # 128 ms at 16 kHz: long frames model the reverberant interferer (bench_beamform)
DEFAULT_HOP = 512
DEFAULT_LOADING = 0.1   # x tr(Rn)/M: few noise frames (1 s ~ 30 frames for 32 mics) need strong loading


# --------------------------------------------------------------------------------------------- STFT
def stft_window(n_fft: int, hop: int) -> tuple[np.ndarray, np.ndarray]:
    """Analysis and synthesis windows ``(n_fft,)`` for perfect overlap-add reconstruction.

    Periodic Hann analysis window; the synthesis window is the same Hann divided by
    ``sum_k w(n - k hop)^2`` so that analysis x synthesis sums to one at every sample (COLA).
    """
    if n_fft <= 0 or hop <= 0 or n_fft % hop != 0:
        raise ValueError(f"n_fft={n_fft} must be a positive multiple of hop={hop}")
    n = np.arange(n_fft)
    w = 0.5 - 0.5 * np.cos(2.0 * np.pi * n / n_fft)
    norm = np.zeros(hop)
    for k in range(n_fft // hop):
        norm += (w[k * hop:(k + 1) * hop]) ** 2
    if n_fft // hop < 2 or np.any(norm < 1e-8):
        raise ValueError(f"hop={hop} too large for a Hann window of {n_fft} samples (need <= n_fft/2)")
    return w, w / np.tile(norm, n_fft // hop)


def stft(signals: np.ndarray, n_fft: int = DEFAULT_N_FFT, hop: int = DEFAULT_HOP) -> np.ndarray:
    """Multichannel STFT.

    signals: ``(M, N)`` or ``(N,)`` samples. The signal is padded with ``n_fft - hop`` zeros in front
    and zeros at the end up to a whole number of hops, so every sample is covered by ``n_fft / hop``
    frames. Returns ``(M, F, T)`` (or ``(F, T)`` for 1-D input), ``T = ceil(N / hop) + n_fft/hop - 1``.
    """
    x = np.asarray(signals, dtype=float)
    squeeze = x.ndim == 1
    x = np.atleast_2d(x)
    wa, _ = stft_window(n_fft, hop)
    n = x.shape[1]
    n_hops = -(-n // hop)
    pad_front = n_fft - hop
    xp = np.zeros((x.shape[0], pad_front + n_hops * hop + pad_front))
    xp[:, pad_front:pad_front + n] = x
    n_frames = n_hops + n_fft // hop - 1
    idx = np.arange(n_frames)[:, None] * hop + np.arange(n_fft)[None, :]
    frames = xp[:, idx] * wa                       # (M, T, n_fft)
    Y = np.fft.rfft(frames, axis=-1).transpose(0, 2, 1)  # (M, F, T)
    return Y[0] if squeeze else Y


def istft(Z: np.ndarray, n_samples: int, n_fft: int = DEFAULT_N_FFT, hop: int = DEFAULT_HOP) -> np.ndarray:
    """Overlap-add inverse of :func:`stft` for one channel: ``(F, T)`` -> ``(n_samples,)``."""
    _, ws = stft_window(n_fft, hop)
    frames = np.fft.irfft(np.asarray(Z).T, n=n_fft, axis=-1) * ws   # (T, n_fft)
    n_frames = frames.shape[0]
    out = np.zeros((n_frames - 1) * hop + n_fft)
    for t in range(n_fft // hop):                  # vectorised overlap-add, one phase per pass
        seg = frames[t::n_fft // hop]
        if seg.size == 0:
            continue
        start = t * hop
        flat = seg.reshape(-1)
        out[start:start + flat.size] += flat
    pad_front = n_fft - hop
    return out[pad_front:pad_front + n_samples]


def stft_freqs_hz(fs_hz: float, n_fft: int = DEFAULT_N_FFT) -> np.ndarray:
    """Bin centre frequencies ``(F,)`` in Hz."""
    return np.fft.rfftfreq(n_fft, d=1.0 / fs_hz)


# ----------------------------------------------------------------------------------------- weights
def steering_vector(mic_xy: np.ndarray, src_xy: np.ndarray, freqs_hz: np.ndarray,
                    c: float = SPEED_OF_SOUND_MPS, ref_mic: int = 0) -> np.ndarray:
    """Near-field (spherical-wave) steering vector ``d (F, M)`` toward ``src_xy``.

    ``d_m(f) = (r_ref / r_m) exp(-j 2 pi f (r_m - r_ref) / c)`` with ``r_m`` the distance from the
    source to microphone m: the transfer function from the reference microphone to microphone m of a
    point source in free field (delay and 1/r spreading). This is the near-field version of the
    steering vector ``s_M`` of 002 sec. 4.2.1.

    mic_xy: ``(M, 2)`` or ``(M, 3)`` m; src_xy: ``(2,)`` or ``(3,)`` m (missing z taken as the array
    plane); freqs_hz: ``(F,)``.
    """
    mic = np.asarray(mic_xy, dtype=float)
    src = np.asarray(src_xy, dtype=float).reshape(-1)
    dim = min(mic.shape[1], src.size)
    r = np.linalg.norm(mic[:, :dim] - src[None, :dim], axis=1)
    if np.any(r < 1e-6):
        raise ValueError("src_xy coincides with a microphone; the near-field model is singular there")
    f = np.asarray(freqs_hz, dtype=float)
    rr = r[ref_mic]
    tau = (r - rr) / c                                             # (M,) s
    gain = (rr / r)[None, :]
    F = f.size
    df = f[1] - f[0] if F > 1 else 0.0
    if F > 64 and np.allclose(f, f[0] + df * np.arange(F), rtol=0.0, atol=1e-9 * max(1.0, abs(f[-1]))):
        # evenly spaced bins: exp(-j 2 pi (f0 + (a B + b) df) tau) = E_a[a] E_b[b], B*B >= F (2 + 2 sqrt(F)
        # exponentials instead of F per microphone; same values to ~1e-15)
        B = int(np.ceil(np.sqrt(F)))
        k = np.arange(B)[:, None]
        e_b = np.exp(-2j * np.pi * (f[0] + k * df) * tau[None, :])           # (B, M)
        e_a = np.exp(-2j * np.pi * (k * B * df) * tau[None, :])               # (B, M)
        return gain * (e_a[:, None, :] * e_b[None, :, :]).reshape(B * B, -1)[:F]
    return gain * np.exp(-2j * np.pi * f[:, None] * tau[None, :])


def das_weights(d: np.ndarray) -> np.ndarray:
    """Delay-and-sum weights ``w = d / (d^H d)``, ``(F, M)`` (002 sec. 4.2.1, distortionless)."""
    d = np.asarray(d)
    return d / np.sum(np.abs(d) ** 2, axis=-1, keepdims=True)


def mvdr_weights(Rn: np.ndarray, d: np.ndarray, loading: float = DEFAULT_LOADING) -> np.ndarray:
    """MVDR weights ``w = R^-1 d / (d^H R^-1 d)`` (002 Eq. 7), ``(F, M)``.

    Rn: ``(F, M, M)`` Hermitian noise/interference covariance per bin; d: ``(F, M)`` steering vector.
    loading: diagonal loading relative to the mean noise power per bin,
    ``R = Rn + loading * tr(Rn)/M * I`` (robustness to steering errors and few frames). A bin whose
    covariance is all zero falls back to delay-and-sum.
    """
    Rn = np.asarray(Rn, dtype=complex)
    d = np.asarray(d, dtype=complex)
    F, M = d.shape
    if Rn.shape != (F, M, M):
        raise ValueError(f"Rn has shape {Rn.shape}, expected {(F, M, M)} to match d")
    R, power = _loaded(Rn, loading)
    Rinv_d = np.linalg.solve(R, d[:, :, None])[:, :, 0]             # R^-1 d
    return _normalise(Rinv_d, d, power)


def _loaded(Rn: np.ndarray, loading: float) -> tuple[np.ndarray, np.ndarray]:
    """``R = Rn + loading tr(Rn)/M I`` ``(F, M, M)`` and the mean noise power per bin ``(F,)``."""
    M = Rn.shape[-1]
    power = np.real(np.trace(Rn, axis1=1, axis2=2)) / M           # (F,)
    eps = np.finfo(float).tiny
    return Rn + (loading * power + eps)[:, None, None] * np.eye(M)[None], power


def _normalise(Rinv_d: np.ndarray, d: np.ndarray, power: np.ndarray) -> np.ndarray:
    """``w = R^-1 d / (d^H R^-1 d)``; delay-and-sum in bins without noise power or non-finite weights."""
    denom = np.einsum("fm,fm->f", d.conj(), Rinv_d)                 # d^H R^-1 d
    with np.errstate(all="ignore"):
        w = Rinv_d / denom[:, None]
    bad = ~np.isfinite(w).all(axis=1) | (power <= 0)
    if np.any(bad):
        w[bad] = das_weights(d[bad])
    return w


def loaded_inverse(Rn: np.ndarray, loading: float = DEFAULT_LOADING) -> tuple[np.ndarray, np.ndarray]:
    """``(R^-1 (F, M, M), power (F,))`` of the loaded covariance of :func:`mvdr_weights`, to steer
    many times with one inversion (:func:`mvdr_weights_inv`)."""
    R, power = _loaded(np.asarray(Rn, dtype=complex), loading)
    try:
        return np.linalg.inv(R), power
    except np.linalg.LinAlgError:
        return np.full_like(R, np.nan), power


def mvdr_weights_inv(Rinv: np.ndarray, power: np.ndarray, d: np.ndarray) -> np.ndarray:
    """MVDR weights (002 Eq. 7) from a precomputed :func:`loaded_inverse`; equals :func:`mvdr_weights`."""
    d = np.asarray(d, dtype=complex)
    return _normalise(np.matmul(Rinv, d[:, :, None])[:, :, 0], d, power)


def loaded_cholesky(Rn: np.ndarray, loading: float = DEFAULT_LOADING) -> tuple[np.ndarray, np.ndarray] | None:
    """``(L (F, M, M) lower triangular with L L^H = R, power (F,))`` of the loaded covariance of
    :func:`mvdr_weights` (Hermitian positive definite by the loading), to steer many times with one
    factorisation (:func:`mvdr_weights_chol`; a batched Cholesky costs about a third of a batched solve).
    None when the factorisation fails (non-finite covariance): use :func:`mvdr_weights` then."""
    R, power = _loaded(np.asarray(Rn, dtype=complex), loading)
    try:
        L = np.linalg.cholesky(R)
    except np.linalg.LinAlgError:
        return None
    return (L, power) if np.all(np.isfinite(L)) else None


def cholesky_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``x`` with ``L L^H x = b`` per bin: forward then backward substitution, vectorised over bins.
    L: ``(F, M, M)`` lower triangular; b: ``(F, M)``. Returns ``(F, M)``."""
    F, M = b.shape
    y = np.empty_like(b, dtype=complex)
    for i in range(M):
        acc = b[:, i] - np.einsum("fj,fj->f", L[:, i, :i], y[:, :i]) if i else b[:, i]
        y[:, i] = acc / L[:, i, i]
    x = np.empty_like(y)
    for i in range(M - 1, -1, -1):      # (L^H)[i, j] = conj(L[j, i]) for j > i
        acc = y[:, i] - np.einsum("fj,fj->f", L[:, i + 1:, i].conj(), x[:, i + 1:]) if i < M - 1 else y[:, i]
        x[:, i] = acc / L[:, i, i].conj()
    return x


def mvdr_weights_chol(L: np.ndarray, power: np.ndarray, d: np.ndarray) -> np.ndarray:
    """MVDR weights (002 Eq. 7) from a :func:`loaded_cholesky` factor; equals :func:`mvdr_weights`."""
    d = np.asarray(d, dtype=complex)
    return _normalise(cholesky_solve(L, d), d, power)


# ----------------------------------------------------------------------------------- covariance
def spatial_covariance(Y: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
    """Cross power spectral density ``R(f) = mean_t Y(f,t) Y(f,t)^H``, ``(F, M, M)``.

    Y: ``(M, F, T)`` STFT; frames: boolean ``(T,)`` mask or index array of frames to average
    (default all). No frames selected -> zeros (then :func:`mvdr_weights` gives delay-and-sum).
    """
    Y = np.asarray(Y)
    if frames is not None:
        Y = Y[:, :, frames]
    if Y.shape[2] == 0:
        return np.zeros((Y.shape[1], Y.shape[0], Y.shape[0]), dtype=complex)
    return np.einsum("mft,nft->fmn", Y, Y.conj()) / Y.shape[2]


def target_presence(Y: np.ndarray, d: np.ndarray, band_hz: tuple[float, float] = (200.0, 4000.0),
                    fs_hz: float = 16000.0) -> np.ndarray:
    """Per-frame fraction of array power that comes from the steered point, ``(T,)`` in [0, 1].

    ``rho(t) = sum_f |d^H Y|^2 / |d|^2  /  sum_f ||Y||^2`` over the speech band: close to 1 when the
    target dominates the frame, about 1/M for spatially white noise and low for a source elsewhere.
    """
    Y = np.asarray(Y)
    n_fft = 2 * (Y.shape[1] - 1)
    f = stft_freqs_hz(fs_hz, n_fft)
    sel = (f >= band_hz[0]) & (f <= band_hz[1])
    Ys, ds = Y[:, sel, :], d[sel]
    num = np.abs(np.einsum("fm,mft->ft", ds.conj(), Ys)) ** 2 / np.sum(np.abs(ds) ** 2, axis=1)[:, None]
    den = np.sum(np.abs(Ys) ** 2, axis=0)
    return np.sum(num, axis=0) / np.maximum(np.sum(den, axis=0), np.finfo(float).tiny)


def target_silent_frames(Y: np.ndarray, d: np.ndarray, fs_hz: float, quantile: float = 0.3,
                         min_frames: int = 16) -> np.ndarray:
    """Boolean ``(T,)`` mask of frames where the target is (probably) silent.

    Frames whose :func:`target_presence` is in the lowest ``quantile``, at least ``min_frames`` of
    them (or all frames if the signal is shorter). A blind estimate; pass a known mask when the
    silences are known (e.g. from a voice activity detector on another channel).
    """
    rho = target_presence(Y, d, fs_hz=fs_hz)
    k = int(min(rho.size, max(min_frames, round(quantile * rho.size))))
    mask = np.zeros(rho.size, dtype=bool)
    mask[np.argsort(rho)[:k]] = True
    return mask


# ------------------------------------------------------------------------------------ beamform
def apply_weights(Y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``Z(f, t) = w(f)^H Y(f, t)``: ``(M, F, T)``, ``(F, M)`` -> ``(F, T)``."""
    return np.einsum("fm,mft->ft", np.asarray(w).conj(), Y)


def beamform(signals: np.ndarray, fs: float, weights: np.ndarray, n_fft: int = DEFAULT_N_FFT,
             hop: int = DEFAULT_HOP) -> np.ndarray:
    """Beamform ``(M, N)`` signals with fixed ``(F, M)`` weights; overlap-add output ``(N,)``.

    ``Z(f, t) = w(f)^H Y(f, t)`` then inverse FFT and overlap-add (002 sec. 4.2.2). fs (Hz) is the
    rate the weights were designed for (named in the shape error); see :func:`beamform_to_point`.
    """
    x = np.asarray(signals, dtype=float)
    F = n_fft // 2 + 1
    if weights.shape != (F, x.shape[0]):
        raise ValueError(f"weights have shape {weights.shape}, expected {(F, x.shape[0])} "
                         f"(n_fft={n_fft}, M={x.shape[0]}) at fs={fs} Hz")
    Y = stft(x, n_fft, hop)
    return istft(apply_weights(Y, weights), x.shape[1], n_fft, hop)


def beamform_to_point(signals: np.ndarray, fs: float, mic_xy: np.ndarray, src_xy: np.ndarray,
                      method: str = "mvdr", noise_frames: np.ndarray | None = None,
                      Rn: np.ndarray | None = None, loading: float = DEFAULT_LOADING,
                      n_fft: int = DEFAULT_N_FFT, hop: int = DEFAULT_HOP,
                      c: float = SPEED_OF_SOUND_MPS) -> np.ndarray:
    """Offline beamformer toward ``src_xy``: ``(M, N)`` -> ``(N,)``.

    method: "mvdr" (002 Eq. 7) or "das". For MVDR the noise covariance is ``Rn`` if given, else
    estimated on ``noise_frames`` (boolean ``(T,)`` over STFT frames), else on the frames picked by
    :func:`target_silent_frames`.
    """
    x = np.asarray(signals, dtype=float)
    if method not in BEAMFORMERS:
        raise ValueError(f"method={method!r}; choose one of {sorted(BEAMFORMERS)}")
    d = steering_vector(mic_xy, src_xy, stft_freqs_hz(fs, n_fft), c)
    Y = stft(x, n_fft, hop)
    if method == "das":
        w = das_weights(d)
    else:
        if Rn is None:
            if noise_frames is None:
                noise_frames = target_silent_frames(Y, d, fs)
            Rn = spatial_covariance(Y, noise_frames)
        w = mvdr_weights(Rn, d, loading)
    return istft(apply_weights(Y, w), x.shape[1], n_fft, hop)


BEAMFORMERS = {"mvdr", "das"}


# ----------------------------------------------------------------------------------- streaming
class StreamingBeamformer:
    """Block-wise STFT beamformer with overlap-add; output equals :func:`beamform` sample for sample.

    State across calls: the last ``n_fft - hop`` input samples, the overlap-add tail and the weights.
    ``process(block (M, L)) -> (K,)`` returns the samples that are complete (the stream lags the
    input by ``n_fft - hop`` samples in total); ``flush()`` returns the rest. Weights can be changed
    between blocks (``set_weights``, ``steer``); a noise covariance can be accumulated from frames the
    caller marks as target-silent (``process(..., target_silent=True)``) with exponential forgetting.
    """

    def __init__(self, mic_xy: np.ndarray, fs_hz: float, n_fft: int = DEFAULT_N_FFT,
                 hop: int = DEFAULT_HOP, c: float = SPEED_OF_SOUND_MPS, loading: float = DEFAULT_LOADING,
                 forget: float = 0.995):
        self.mic_xy = np.asarray(mic_xy, dtype=float)
        self.fs_hz, self.n_fft, self.hop, self.c = float(fs_hz), int(n_fft), int(hop), float(c)
        self.loading, self.forget = float(loading), float(forget)
        self.wa, self.ws = stft_window(self.n_fft, self.hop)
        self.freqs_hz = stft_freqs_hz(self.fs_hz, self.n_fft)
        M = self.mic_xy.shape[0]
        self.M = M
        self.w = np.zeros((self.n_fft // 2 + 1, M), dtype=complex)
        self.w[:, 0] = 1.0                                   # reference mic until steered
        self.d: np.ndarray | None = None
        self._Rn = np.zeros((self.n_fft // 2 + 1, M, M), dtype=complex)
        self._Rinv = None                                    # cached loaded inverse of Rn
        self._chol = None                                    # cached Cholesky factor of the loaded Rn
        self._steered_since_update = 0
        self.n_noise_frames = 0.0
        # deferred rank update of Rn (see _accumulate_noise): Rn_true = _scale * _Rn + sum_i c_i Y_i Y_i^H
        self._pending: list[list] = []                       # [[Y_i (F, M, T_i) contiguous, c_i], ...]
        self._pending_frames = 0
        self._scale = 1.0
        self.max_pending_frames = 32                         # fold at least this often (memory: 32 frames)
        self.steer_tol_m = 0.0                               # 0 = recompute the weights at every steer
        self._steered_at: tuple | None = None                # (method, path differences (M,), gains (M,))
        self.n_weight_updates = 0                            # weights actually recomputed
        self.noise_refresh_s = 0.0                           # weights take new noise frames at most this often
        self.noise_stride = 1                                # use every noise_stride-th target-silent frame
        self._noise_frame_index = 0
        self._noise_dirty = False                            # frames accumulated since the weights' Rn
        self._noise_refresh_n = -1                           # input sample count at the last noise refresh
        self._noise_refresh_frames = 0.0                     # n_noise_frames at the last noise refresh
        self.reset()

    @property
    def Rn(self) -> np.ndarray:
        """Noise/interference covariance ``(F, M, M)`` (setting it invalidates the cached inverse)."""
        self._fold()
        return self._Rn

    @Rn.setter
    def Rn(self, value: np.ndarray) -> None:
        self._Rn = np.array(value, dtype=complex)            # a copy: folding updates it in place
        self._pending, self._pending_frames, self._scale = [], 0, 1.0
        self._noise_changed()

    def _noise_changed(self) -> None:
        self._Rinv = None
        self._chol = None
        self._steered_since_update = 0
        self._steered_at = None

    def reset(self) -> None:
        """Forget the signal history (not the weights or noise covariance)."""
        self._in = np.zeros((self.M, self.n_fft - self.hop))
        self._out = np.zeros(self.n_fft)
        self._to_skip = self.n_fft - self.hop                # padded samples in front
        self._n_in = 0
        self._n_out = 0

    def set_weights(self, w: np.ndarray) -> None:
        w = np.asarray(w, dtype=complex)
        if w.shape != self.w.shape:
            raise ValueError(f"weights shape {w.shape}, expected {self.w.shape}")
        self.w = w

    def steer(self, src_xy: np.ndarray, method: str = "mvdr") -> bool:
        """Point the beam at ``src_xy`` (m) using the accumulated noise covariance (MVDR) or DAS.

        New target-silent frames reach the MVDR weights at the first steer after them, or, with
        ``noise_refresh_s > 0``, at most that often (s of input; the noise covariance forgets over
        ``-hop / ln(forget)`` s, 6.4 s by default, so a refresh every second changes little) unless the
        estimate is young (its frame count doubled since the last refresh).
        With ``steer_tol_m > 0`` the weights are kept when the noise covariance has not changed since they
        were computed and the point moved so little that no microphone's path-length difference to the
        reference microphone changed by more than ``steer_tol_m`` (m; phase error ``2 pi f tol / c``, 0.07 rad
        at 4 kHz for 1 mm) nor its 1/r gain by more than ``steer_tol_m / r_ref``. Returns whether the
        weights were recomputed."""
        src = np.asarray(src_xy, dtype=float).reshape(-1)
        dim = min(self.mic_xy.shape[1], src.size)
        r = np.linalg.norm(self.mic_xy[:, :dim] - src[None, :dim], axis=1)
        path, gain = r - r[0], r[0] / np.maximum(r, 1e-12)
        mvdr = method != "das" and self.n_noise_frames != 0
        if mvdr and self._noise_dirty and (
                self._noise_refresh_n < 0 or self._steered_at is None
                or self.n_noise_frames > 2.0 * self._noise_refresh_frames    # a young estimate: grows fast
                or self._n_in - self._noise_refresh_n >= self.noise_refresh_s * self.fs_hz):
            self._fold()                                  # the weights take the new noise frames now
            self._noise_changed()
            self._noise_dirty = False
            self._noise_refresh_n = self._n_in
            self._noise_refresh_frames = self.n_noise_frames
        if (self.steer_tol_m > 0 and self._steered_at is not None and self._steered_at[0] == (method, mvdr)
                and np.max(np.abs(path - self._steered_at[1])) <= self.steer_tol_m
                and np.max(np.abs(gain - self._steered_at[2])) <= self.steer_tol_m / max(r[0], 1e-6)):
            return False
        self.d = steering_vector(self.mic_xy, src_xy, self.freqs_hz, self.c)
        if not mvdr:
            self.w = das_weights(self.d)
        else:
            # a noise covariance used for a few steers (silence: refreshed every noise_refresh_s):
            # one Cholesky factorisation, then two triangular solves per steer; one used longer
            # (speech: no new noise frames): from the fourth steer on, one inversion, then matvecs
            if self._Rinv is None and self._steered_since_update >= 3:
                self._Rinv = loaded_inverse(self._Rn, self.loading)
            if self._Rinv is not None:
                self.w = mvdr_weights_inv(*self._Rinv, self.d)
            else:
                if self._chol is None:
                    self._chol = loaded_cholesky(self._Rn, self.loading) or False
                if self._chol:
                    self.w = mvdr_weights_chol(*self._chol, self.d)
                else:                         # factorisation failed (non-finite Rn): the plain solve
                    self.w = mvdr_weights(self._Rn, self.d, self.loading)
            self._steered_since_update += 1
        self._steered_at = ((method, mvdr), path, gain)
        self.n_weight_updates += 1
        return True

    def process(self, block: np.ndarray, target_silent: bool = False) -> np.ndarray:
        """Feed ``(M, L)`` samples; return the completed output samples ``(K,)``."""
        x = np.asarray(block, dtype=float)
        if x.ndim != 2 or x.shape[0] != self.M:
            raise ValueError(f"block shape {x.shape}, expected ({self.M}, L)")
        self._n_in += x.shape[1]
        buf = np.concatenate([self._in, x], axis=1)
        n_frames = max(0, (buf.shape[1] - self.n_fft) // self.hop + 1)
        out = []
        if n_frames:
            idx = np.arange(n_frames)[:, None] * self.hop + np.arange(self.n_fft)[None, :]
            Y = np.fft.rfft(buf[:, idx] * self.wa, axis=-1).transpose(0, 2, 1)   # (M, F, T)
            if target_silent:
                self._accumulate_noise(Y)
            z = np.fft.irfft(apply_weights(Y, self.w).T, n=self.n_fft, axis=-1) * self.ws
            for frame in z:
                self._out += frame
                out.append(self._out[:self.hop].copy())
                self._out = np.concatenate([self._out[self.hop:], np.zeros(self.hop)])
        self._in = buf[:, n_frames * self.hop:]
        y = np.concatenate(out) if out else np.zeros(0)
        return self._emit(y)

    def flush(self) -> np.ndarray:
        """Close the last frames with zeros; return the remaining output and reset the history."""
        pending = self._n_in - self._n_out
        y = self.process(np.zeros((self.M, self.n_fft)))[:max(0, pending)]
        self.reset()
        return y

    def _emit(self, y: np.ndarray) -> np.ndarray:
        if self._to_skip:
            k = min(self._to_skip, y.size)
            y = y[k:]
            self._to_skip -= k
        self._n_out += y.size
        return y

    def _accumulate_noise(self, Y: np.ndarray) -> None:
        """Exponentially weighted mean of ``Y Y^H`` over target-silent frames (``forget`` per frame).

        Per call with ``T`` frames: ``Rn <- a Rn + (1 - a) mean_t Y Y^H``, ``a = forget^T`` (0 for the first).
        The update is linear, so it is deferred: the frames are kept with their coefficient and folded into
        ``Rn`` as one rank-K update (one batched product, ``Rn`` scaled in place once) when ``Rn`` is needed
        (steering, reading :attr:`Rn`) or ``max_pending_frames`` are waiting. Same result as updating
        every call, up to rounding. With ``noise_stride`` k > 1 only every k-th frame of the stream enters
        (with ``forget^k`` per frame: the same memory in seconds); frames overlap by 75 %, so little is lost."""
        if self.noise_stride > 1:  # every noise_stride-th frame of the stream (75 % overlapping frames)
            T_all = Y.shape[2]
            first = (-self._noise_frame_index) % self.noise_stride
            self._noise_frame_index += T_all
            Y = Y[:, :, first::self.noise_stride]
            if Y.shape[2] == 0:
                return
        T = Y.shape[2]
        a = self.forget ** (T * self.noise_stride) if self.n_noise_frames else 0.0
        if a == 0.0:
            self._pending, self._pending_frames, self._scale = [], 0, 0.0
        else:
            self._scale *= a
            for p in self._pending:
                p[1] *= a
        self._pending.append([np.ascontiguousarray(Y.transpose(1, 0, 2)), (1.0 - a) / T])   # (F, M, T)
        self._pending_frames += T
        self.n_noise_frames = a * self.n_noise_frames + T
        self._noise_dirty = True
        if self._pending_frames >= self.max_pending_frames:
            self._fold()

    def _fold(self) -> None:
        """Apply the deferred updates of :meth:`_accumulate_noise` to ``_Rn`` (in place)."""
        if not self._pending:
            return
        Ys = np.concatenate([p[0] * np.sqrt(p[1]) for p in self._pending], axis=2)       # (F, M, K)
        R = Ys @ Ys.conj().transpose(0, 2, 1)
        if self._scale == 0.0:
            self._Rn = R
        else:
            if self._scale != 1.0:
                self._Rn *= self._scale
            self._Rn += R
        self._pending, self._pending_frames, self._scale = [], 0, 1.0
