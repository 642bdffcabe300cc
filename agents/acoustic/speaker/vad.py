"""Voice activity detection for speaker identification: the WebRTC VAD (``webrtcvad-wheels``) and an energy gate.

The WebRTC detector (Google's GMM over six sub-bands, the one of the WebRTC audio stack) classifies each 10 ms
frame of 16 kHz 16-bit PCM as speech or not; it is shipped compiled in the ``webrtcvad-wheels`` package,
nothing is downloaded. Alone it marks most frames of a noisy recording as speech (74-87 % of the frames of a
LibriSpeech utterance through a room at 5-10 dB white noise, mode 0-2), so a frame is speech only when the
WebRTC detector says so AND its energy is above the noise floor (the 10th percentile of the frame energies)
by ``floor_db`` (:func:`agents.acoustic.speaker.features.speech_frames`).

Too little speech (fewer than ``min_speech_s`` seconds of speech frames) is an answer, not an error:
:func:`speech_seconds` lets a caller say so (``Identification.status``).
"""

from __future__ import annotations

import numpy as np

FRAME_S = 0.010          # the WebRTC VAD accepts 10, 20 or 30 ms frames; 10 ms is the hop of the features
VAD_FS_HZ = 16000
TOO_LITTLE_SPEECH = "too little speech"


def webrtc_speech(x: np.ndarray, fs_hz: int = VAD_FS_HZ, mode: int = 2) -> np.ndarray:
    """Per 10 ms frame ``(len(x) // (fs_hz / 100),)`` bool: the WebRTC VAD's speech decision.

    x: mono float samples in [-1, 1] at ``fs_hz`` (8, 16, 32 or 48 kHz); mode: 0 (least) to 3 (most
    aggressive in rejecting non-speech). The signal is peak-normalised to -6 dBFS first (the detector
    works on 16-bit integers and its decision depends on the level).
    """
    import warnings
    with warnings.catch_warnings():
        # with the 'voice' extra, Resemblyzer's dependency 'webrtcvad' (same module as webrtcvad-wheels) may be the
        # one installed, and it imports the deprecated pkg_resources
        warnings.simplefilter("ignore", UserWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        import webrtcvad
    if fs_hz not in (8000, 16000, 32000, 48000):
        raise ValueError(f"fs_hz={fs_hz}: the WebRTC VAD needs 8, 16, 32 or 48 kHz")
    x = np.asarray(x, dtype=float)
    peak = float(np.max(np.abs(x))) if x.size else 0.0
    n = int(FRAME_S * fs_hz)
    k = x.size // n
    if k == 0 or peak <= 0 or not np.isfinite(peak):
        return np.zeros(k, dtype=bool)
    pcm = np.clip(x / peak * 0.5 * 32767, -32768, 32767).astype("<i2")
    vad = webrtcvad.Vad(int(mode))
    buf = pcm[: k * n].tobytes()
    step = 2 * n
    return np.fromiter((vad.is_speech(buf[i * step:(i + 1) * step], fs_hz) for i in range(k)), dtype=bool, count=k)


def frame_mask(x: np.ndarray, n_frames: int, frame_len: int, hop: int, fs_hz: int = VAD_FS_HZ,
               mode: int = 2) -> np.ndarray:
    """The WebRTC decision for each of ``n_frames`` analysis frames (start ``t * hop``, ``frame_len`` long):
    the decision of the 10 ms VAD frame that holds the analysis frame's centre, ``(n_frames,)`` bool."""
    v = webrtc_speech(x, fs_hz, mode)
    if v.size == 0:
        return np.zeros(n_frames, dtype=bool)
    centre = (np.arange(n_frames) * hop + frame_len // 2) // int(FRAME_S * fs_hz)
    return v[np.minimum(centre, v.size - 1)]


def speech_seconds(n_speech_frames: int, hop_s: float) -> float:
    """Seconds of speech in ``n_speech_frames`` frames of hop ``hop_s``."""
    return float(n_speech_frames) * float(hop_s)
