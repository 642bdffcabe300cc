"""Streaming identification: a beam toward a moving track (MVDR, 002 sec. 4.2) and the talker's label
over a sliding window of its output (002 sec. 4.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.acoustic.speaker.decision import Identification


class SpeakerStream:
    """Identify the talker of one beamformed stream over a sliding window.

    ``push(pcm)`` appends mono samples at ``fs_hz``; every ``hop_s`` of new audio, once ``window_s``
    seconds are buffered, the last window is identified (None if it holds too little speech). State:
    the sample buffer and the latest result.
    """

    def __init__(self, identifier, fs_hz: int, window_s: float = 3.0, hop_s: float = 1.0):
        self.identifier, self.fs_hz = identifier, int(fs_hz)
        self.window_n, self.hop_n = int(window_s * fs_hz), int(hop_s * fs_hz)
        self._buf = np.zeros(0)
        self._since = 0
        self.last: Identification | None = None

    def push(self, pcm: np.ndarray) -> Identification | None:
        """Add samples; return a new :class:`Identification` when one was computed, else None."""
        x = np.asarray(pcm, dtype=float).reshape(-1)
        self._buf = np.concatenate([self._buf, x])[-self.window_n:]
        self._since += x.size
        if self._buf.size < self.window_n or self._since < self.hop_n:
            return None
        self._since = 0
        try:
            self.last = self.identifier(self._buf, self.fs_hz)
        except ValueError:          # silence / too little speech in the window
            return None
        return self.last


@dataclass
class ListenResult:
    """One block through :class:`TrackListener`: beamformed PCM and, when a window completed, a label."""
    pcm: np.ndarray                          # (K,) float mono samples at fs_hz (K varies per block)
    identification: Identification | None   # new decision, or None


class TrackListener:
    """Beamform the array toward a moving track and identify its talker (002 sec. 4.2-4.3).

    Per track: an MVDR :class:`agents.acoustic.beamforming.mvdr.StreamingBeamformer` steered at the track position
    on every block, a noise covariance accumulated from blocks the caller marks as target-silent
    (or set with :meth:`set_noise_covariance`), and a :class:`SpeakerStream` over the output.

    ``identify`` is ``SpeakerDB(...).load().identify`` (any ``(x, fs) -> Identification``), or None to
    only beamform.
    """

    def __init__(self, mic_xy: np.ndarray, fs_hz: int, identify=None, window_s: float = 3.0,
                 hop_s: float = 1.0, loading: float | None = None, n_fft: int | None = None, hop: int | None = None,
                 steer_tol_m: float = 0.0, noise_refresh_s: float = 0.0, noise_stride: int = 1):
        from agents.acoustic.beamforming.mvdr import DEFAULT_HOP, DEFAULT_LOADING, DEFAULT_N_FFT, StreamingBeamformer
        n_fft, hop = n_fft or DEFAULT_N_FFT, hop or DEFAULT_HOP
        loading = DEFAULT_LOADING if loading is None else loading
        self.beam = StreamingBeamformer(mic_xy, fs_hz, n_fft=n_fft, hop=hop, loading=loading)
        self.beam.steer_tol_m = float(steer_tol_m)  # StreamingBeamformer.steer: keep weights for tiny moves
        self.beam.noise_refresh_s = float(noise_refresh_s)  # and take new noise frames at most this often
        self.beam.noise_stride = int(noise_stride)  # every k-th target-silent frame into the noise covariance
        self.fs_hz = int(fs_hz)
        self.stream = SpeakerStream(identify, fs_hz, window_s, hop_s) if identify is not None else None

    def reset(self) -> None:
        """Forget the signal history (e.g. after dropped audio); keep weights, noise covariance, label."""
        self.beam.reset()
        if self.stream is not None:
            self.stream._buf = np.zeros(0)
            self.stream._since = 0

    def set_noise_covariance(self, Rn: np.ndarray) -> None:
        """Use a known noise/interference covariance ``(F, M, M)`` (e.g. from the localizer)."""
        self.beam.Rn = np.asarray(Rn, dtype=complex)
        self.beam.n_noise_frames = float("inf")

    def process(self, block: np.ndarray, src_xy, target_silent: bool = False, steer: bool = True) -> ListenResult:
        """Feed ``(M, L)`` samples with the track position ``src_xy`` (m, site frame) at that time.

        target_silent: the block holds no target speech (its frames update the noise covariance).
        steer: recompute the weights for ``src_xy`` (False keeps the previous beam, to save CPU).
        """
        if steer or self.beam.d is None:
            self.beam.steer(np.asarray(src_xy, dtype=float), "mvdr")
        y = self.beam.process(block, target_silent=target_silent)
        ident = self.stream.push(y) if (self.stream is not None and y.size) else None
        return ListenResult(y, ident)
