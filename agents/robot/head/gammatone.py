"""The auditory filterbank of seed 000: 4th-order gammatone filters on the ERB scale, half-wave rectified and
square-rooted (000 Sec. II-B: "128 fourth-order gammatone filters ... half-wave rectified ... square root").

Centre frequencies are uniformly spaced on the ERB-number scale of Glasberg and Moore (1990),
``E(f) = 21.4 log10(4.37 f / 1000 + 1)``, between ``f_low_hz`` and ``f_high_hz``; each filter's equivalent
rectangular bandwidth is ``ERB(f) = 24.7 (4.37 f / 1000 + 1)`` Hz and its gammatone bandwidth parameter
``b = 1.019 ERB(f)`` (Patterson et al. 1992). The impulse response of channel ``i`` is

    g_i(t) = t^(n-1) exp(-2 pi b_i t) cos(2 pi f_i t),     n = 4,

normalised to unit gain at ``f_i``. Its envelope peaks at ``t = (n - 1) / (2 pi b)`` and its group delay at the
centre frequency is ``n / (2 pi b)``.

The filters are applied as FIR kernels (truncated where the envelope has decayed below ``1e-4`` of its peak) by
one batched FFT per block (``scipy.fft``): the signal's spectrum is computed once and multiplied by all 128
kernel spectra, which is far cheaper in numpy than 128 recursive filters. :class:`GammatoneFilterbank` keeps the
overlap-add tail between blocks, so a stream cut into blocks gives the same output as the whole signal.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import fft as sfft

ORDER = 4
#: Glasberg & Moore (1990) ERB constants
ERB_MIN_HZ = 24.7
ERB_Q = 1000.0 / 4.37
#: gammatone bandwidth parameter b = 1.019 ERB (Patterson et al. 1992)
B_FACTOR = 1.019
#: relative envelope level where the FIR kernels are truncated
_TAIL_LEVEL = 1e-4


def erb_hz(freq_hz):
    """Equivalent rectangular bandwidth (Hz) at ``freq_hz``: ``24.7 (4.37 f / 1000 + 1)`` (Glasberg & Moore 1990)."""
    return ERB_MIN_HZ * (np.asarray(freq_hz, dtype=float) / ERB_Q + 1.0)


def erb_number(freq_hz):
    """ERB-number (Cams) of ``freq_hz``: ``21.4 log10(4.37 f / 1000 + 1)``."""
    return 21.4 * np.log10(np.asarray(freq_hz, dtype=float) / ERB_Q + 1.0)


def erb_number_to_hz(e):
    """Inverse of :func:`erb_number`."""
    return (10.0 ** (np.asarray(e, dtype=float) / 21.4) - 1.0) * ERB_Q


def erb_space(f_low_hz: float, f_high_hz: float, n_channels: int) -> np.ndarray:
    """``n_channels`` centre frequencies (Hz, increasing) uniformly spaced in ERB-number from ``f_low_hz`` to
    ``f_high_hz`` (both included)."""
    if n_channels < 1:
        raise ValueError(f"n_channels: must be >= 1, got {n_channels}")
    if not 0 < f_low_hz < f_high_hz:
        raise ValueError(f"f_low_hz, f_high_hz: need 0 < f_low_hz < f_high_hz, got {f_low_hz}, {f_high_hz}")
    if n_channels == 1:
        return np.array([float(f_low_hz)])
    return erb_number_to_hz(np.linspace(erb_number(f_low_hz), erb_number(f_high_hz), n_channels))


def envelope_peak_s(bandwidth_param_hz):
    """Time (s) where the gammatone envelope ``t^(n-1) exp(-2 pi b t)`` peaks: ``(n - 1) / (2 pi b)``."""
    return (ORDER - 1) / (2.0 * np.pi * np.asarray(bandwidth_param_hz, dtype=float))


def group_delay_s(bandwidth_param_hz):
    """Group delay (s) of the gammatone at its centre frequency: ``n / (2 pi b)``."""
    return ORDER / (2.0 * np.pi * np.asarray(bandwidth_param_hz, dtype=float))


def gammatone_kernels(centre_hz: np.ndarray, fs_hz: float) -> np.ndarray:
    """FIR kernels (n_channels, L) of the gammatone filters at ``centre_hz``, unit gain at each centre frequency.

    ``L`` covers the slowest channel's envelope down to ``1e-4`` of its peak.
    """
    fc = np.asarray(centre_hz, dtype=float)
    b = B_FACTOR * erb_hz(fc)
    # envelope t^3 e^{-2 pi b t} relative to its peak: solve for the time where it falls to _TAIL_LEVEL
    t_end = envelope_peak_s(b.min())
    peak = t_end ** (ORDER - 1) * math.exp(-2 * math.pi * b.min() * t_end)
    while t_end ** (ORDER - 1) * math.exp(-2 * math.pi * b.min() * t_end) > _TAIL_LEVEL * peak:
        t_end *= 1.1
    n_taps = int(math.ceil(t_end * fs_hz)) + 1
    t = np.arange(n_taps) / fs_hz
    env = t[None, :] ** (ORDER - 1) * np.exp(-2 * np.pi * b[:, None] * t[None, :])
    g = env * np.cos(2 * np.pi * fc[:, None] * t[None, :])
    # unit gain at the centre frequency: |sum g(t) e^{-i w t}| = 1
    gain = np.abs(np.sum(g * np.exp(-2j * np.pi * fc[:, None] * t[None, :]), axis=1))
    return g / gain[:, None]


def hair_cell(y: np.ndarray) -> np.ndarray:
    """Auditory-nerve firing rate model of 000: half-wave rectification then square root (saturation)."""
    out = np.maximum(y, 0, dtype=y.dtype) if isinstance(y, np.ndarray) else np.maximum(np.asarray(y, float), 0.0)
    return np.sqrt(out, out=out)


class GammatoneFilterbank:
    """128-channel (by default) 4th-order gammatone filterbank at ``fs_hz`` (000 Sec. II-B).

    ``centre_hz`` (n_channels,) and ``erb_bandwidth_hz`` (n_channels,) describe the channels. :meth:`filter` is the
    zero-state response of a whole signal; :meth:`process` filters one block of a stream (the tail of the previous
    blocks is carried over). Inputs are 1-D (n_samples,) or 2-D (n_signals, n_samples) (both ears at once);
    outputs add the channel axis before the samples: (n_channels, n) or (n_signals, n_channels, n), float32 by
    default (the precision of the auditory model is far below it; float32 halves the FFT time).
    """

    def __init__(self, fs_hz: float, n_channels: int = 128, f_low_hz: float = 80.0, f_high_hz: float = 5000.0,
                 dtype=np.float32):
        if not fs_hz > 0:
            raise ValueError(f"fs_hz: must be > 0, got {fs_hz}")
        if not f_high_hz < fs_hz / 2:
            raise ValueError(f"f_high_hz: must be below Nyquist ({fs_hz / 2} Hz), got {f_high_hz}")
        self.fs_hz = float(fs_hz)
        self.centre_hz = erb_space(f_low_hz, f_high_hz, n_channels)
        self.erb_bandwidth_hz = erb_hz(self.centre_hz)
        self.b_hz = B_FACTOR * self.erb_bandwidth_hz
        self.dtype = dtype
        self.kernels = gammatone_kernels(self.centre_hz, self.fs_hz).astype(dtype)
        self._spectra: dict[int, np.ndarray] = {}
        self._tail: np.ndarray | None = None

    @property
    def n_channels(self) -> int:
        return len(self.centre_hz)

    @property
    def n_taps(self) -> int:
        return self.kernels.shape[1]

    def _kernel_spectrum(self, nfft: int) -> np.ndarray:
        spec = self._spectra.get(nfft)
        if spec is None:
            spec = sfft.rfft(self.kernels, nfft, axis=-1)
            self._spectra = {nfft: spec}  # one block size at a time is the normal use
        return spec

    def _convolve(self, x: np.ndarray) -> np.ndarray:
        """Full linear convolution of x (..., n) with every kernel: (..., n_channels, n + L - 1)."""
        n = x.shape[-1]
        full = n + self.n_taps - 1
        nfft = sfft.next_fast_len(full, real=True)
        xs = sfft.rfft(x.astype(self.dtype, copy=False), nfft, axis=-1)
        y = sfft.irfft(xs[..., None, :] * self._kernel_spectrum(nfft), nfft, axis=-1, overwrite_x=True)  # a temporary
        return y[..., :full]

    def filter(self, x: np.ndarray) -> np.ndarray:
        """Zero-state output of the filterbank for the whole signal ``x``, trimmed to ``x``'s length."""
        x = np.asarray(x)
        if x.ndim not in (1, 2) or x.shape[-1] == 0:
            raise ValueError(f"x: expected (n_samples,) or (n_signals, n_samples), got shape {x.shape}")
        return self._convolve(x)[..., : x.shape[-1]]

    def reset(self) -> None:
        """Forget the stream's past (the next :meth:`process` starts from silence)."""
        self._tail = None

    def process(self, block: np.ndarray) -> np.ndarray:
        """Filter one block of a stream: the output for these samples, including the previous blocks' ringing."""
        block = np.asarray(block)
        if block.ndim not in (1, 2) or block.shape[-1] == 0:
            raise ValueError(f"block: expected (n_samples,) or (n_signals, n_samples), got shape {block.shape}")
        n = block.shape[-1]
        y = self._convolve(block)
        if self._tail is not None:
            if self._tail.shape[:-1] != y.shape[:-1]:
                raise ValueError(f"block: {block.shape} does not continue the stream's shape")
            k = min(self._tail.shape[-1], y.shape[-1])
            y[..., :k] += self._tail[..., :k]
            if self._tail.shape[-1] > y.shape[-1]:  # a block shorter than the kernels: keep the rest
                rest = self._tail[..., y.shape[-1]:]
                y = np.concatenate([y, rest], axis=-1)
        self._tail = y[..., n:].copy()
        return y[..., :n]

    def rates(self, x: np.ndarray) -> np.ndarray:
        """Half-wave rectified, square-rooted output (:func:`hair_cell`) of :meth:`filter`."""
        return hair_cell(self.filter(x))
