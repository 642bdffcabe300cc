"""MFCC + delta features for speaker identification (002 sec. 4.3), numpy/scipy only.

Pipeline per utterance: resample to ``fs_hz`` -> pre-emphasis -> Hamming frames -> power spectrum ->
mel filterbank -> log -> DCT-II (orthonormal) -> liftering -> deltas and delta-deltas (regression
over +-2 frames) -> keep speech frames (energy detector) -> optional cepstral mean (and variance) normalisation -> log-F0 of voiced frames
(optionally median-smoothed).
Output ``(T, 3 * n_mfcc)`` float64.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.fft import dct
from scipy.signal import resample_poly


class FeatureConfig(BaseModel):
    """MFCC settings; stored in the speaker database so enrollment and identification agree."""
    model_config = ConfigDict(extra="forbid")
    fs_hz: int = Field(16000, gt=0, description="analysis sample rate (input is resampled to it)")
    frame_s: float = Field(0.025, gt=0, le=0.1, description="frame length")
    hop_s: float = Field(0.010, gt=0, le=0.1, description="frame hop")
    n_fft: int = Field(512, gt=0, description="FFT size (>= frame length in samples)")
    n_mels: int = Field(40, ge=4, le=128, description="mel filters")
    n_mfcc: int = Field(20, ge=2, le=40, description="cepstral coefficients incl. c0 (20 rather than the "
                        "13 of speech recognition: the finer spectral envelope separates talkers whose "
                        "formants differ by ~10 %, bench_speaker.py open set)")
    fmin_hz: float = Field(100.0, ge=0, description="lowest filterbank edge")
    fmax_hz: float = Field(7600.0, gt=0, description="highest filterbank edge (clipped to fs/2)")
    preemph: float = Field(0.97, ge=0, lt=1, description="pre-emphasis coefficient")
    lifter: int = Field(22, ge=0, description="sinusoidal liftering parameter, 0 = none")
    delta_width: int = Field(2, ge=1, le=5, description="delta regression half-width (frames)")
    vad_floor_db: float = Field(3.0, ge=0, description="speech frames: energy above noise floor + this")
    vad_range_db: float = Field(45.0, gt=0, description="speech frames: energy within this of the max")
    pitch: bool = Field(True, description="append log-F0 and its delta (voiced frames only are kept)")
    f0_min_hz: float = Field(60.0, gt=0, description="lowest F0 searched")
    f0_max_hz: float = Field(400.0, gt=0, description="highest F0 searched")
    voicing_min: float = Field(0.45, gt=0, lt=1, description="normalised autocorrelation peak for voiced")
    pitch_scale: float = Field(0.5, gt=0, description="weight of log2-F0 (with the 1e-3 variance floor "
                               "of the models, sets the pitch resolution: 0.5 -> ~0.8 semitone)")
    pitch_smooth_frames: int = Field(
        11, ge=1, le=101, description="running median of log-F0 over this many voiced frames (odd; 1 = none): "
        "removes isolated octave errors. 11 took the closed set of bench_speaker.py at 0 dB on the MVDR output "
        "(full models, held-out seeds 2 and 6) from 99.0 / 96.9 % to 100 / 100 % (all of the misses were oscar "
        "and laura, 97 and 114 Hz). With the sharper pitch the enrolled voices' impostor trials stand even "
        "less for a stranger with an enrolled voice's pitch (bob, quentin ~ oscar): at their equal-error "
        "point unknown voices rejected at 10 dB fell from 93.9 to 86.4 / 87.1 % on seeds 6 / 2; the threshold "
        "now comes from the genuine trials (ModelConfig.false_reject_target)")
    cmn: bool = Field(False, description="subtract the per-utterance mean of each coefficient (channel "
                     "normalisation; off by default: the mean cepstrum carries speaker information)")
    cmvn_var: bool = Field(False, description="also normalise the variance of each coefficient")


def hz_to_mel(f_hz):
    """HTK mel scale ``2595 log10(1 + f/700)``."""
    return 2595.0 * np.log10(1.0 + np.asarray(f_hz, dtype=float) / 700.0)


def mel_to_hz(mel):
    return 700.0 * (10.0 ** (np.asarray(mel, dtype=float) / 2595.0) - 1.0)


def mel_filterbank(n_mels: int, n_fft: int, fs_hz: float, fmin_hz: float, fmax_hz: float) -> np.ndarray:
    """Triangular mel filters ``(n_mels, n_fft//2 + 1)`` with peaks 1, equally spaced in mel."""
    fmax_hz = min(fmax_hz, fs_hz / 2.0)
    if not 0 <= fmin_hz < fmax_hz:
        raise ValueError(f"fmin_hz={fmin_hz} must be below fmax_hz={fmax_hz}")
    edges = mel_to_hz(np.linspace(hz_to_mel(fmin_hz), hz_to_mel(fmax_hz), n_mels + 2))
    f = np.fft.rfftfreq(n_fft, 1.0 / fs_hz)
    lo, mid, hi = edges[:-2, None], edges[1:-1, None], edges[2:, None]
    up = (f[None, :] - lo) / (mid - lo)
    down = (hi - f[None, :]) / (hi - mid)
    return np.maximum(0.0, np.minimum(up, down))


def frames(x: np.ndarray, frame_len: int, hop: int) -> np.ndarray:
    """``(T, frame_len)`` frames of ``x`` (no padding; T = 0 if x is shorter than a frame)."""
    if x.size < frame_len:
        return np.zeros((0, frame_len))
    n = 1 + (x.size - frame_len) // hop
    idx = np.arange(n)[:, None] * hop + np.arange(frame_len)[None, :]
    return x[idx]


def mfcc(x: np.ndarray, cfg: FeatureConfig) -> tuple[np.ndarray, np.ndarray]:
    """MFCC ``(T, n_mfcc)`` and frame log-energy ``(T,)`` (dB) of a mono signal at ``cfg.fs_hz``."""
    x = np.asarray(x, dtype=float)
    y = np.append(x[:1], x[1:] - cfg.preemph * x[:-1])
    L, H = round(cfg.frame_s * cfg.fs_hz), round(cfg.hop_s * cfg.fs_hz)
    if cfg.n_fft < L:
        raise ValueError(f"n_fft={cfg.n_fft} is shorter than a frame ({L} samples)")
    fr = frames(y, L, H) * np.hamming(L)[None, :]
    P = np.abs(np.fft.rfft(fr, n=cfg.n_fft, axis=1)) ** 2 / cfg.n_fft
    fb = mel_filterbank(cfg.n_mels, cfg.n_fft, cfg.fs_hz, cfg.fmin_hz, cfg.fmax_hz)
    tiny = 1e-12
    logmel = np.log(P @ fb.T + tiny)
    C = dct(logmel, type=2, axis=1, norm="ortho")[:, :cfg.n_mfcc]
    if cfg.lifter > 0:
        n = np.arange(cfg.n_mfcc)
        C = C * (1.0 + cfg.lifter / 2.0 * np.sin(np.pi * n / cfg.lifter))[None, :]
    energy_db = 10.0 * np.log10(np.sum(frames(x, L, H) ** 2, axis=1) + tiny)
    return C, energy_db


def running_median(v: np.ndarray, width: int) -> np.ndarray:
    """Median of ``v`` over a centred window of ``width`` samples (shrunk at the ends)."""
    h = width // 2
    if h == 0 or v.size == 0:
        return v.copy()
    from numpy.lib.stride_tricks import sliding_window_view
    pad = np.pad(v, h, mode="reflect") if v.size > h else np.pad(v, h, mode="edge")
    return np.median(sliding_window_view(pad, 2 * h + 1), axis=1)


def deltas(C: np.ndarray, width: int = 2) -> np.ndarray:
    """Regression deltas ``d_t = sum_n n (c_{t+n} - c_{t-n}) / (2 sum_n n^2)``, edges repeated."""
    T = C.shape[0]
    if T == 0:
        return C.copy()
    pad = np.pad(C, ((width, width), (0, 0)), mode="edge")
    num = sum(n * (pad[width + n:width + n + T] - pad[width - n:width - n + T]) for n in range(1, width + 1))
    return num / (2.0 * sum(n * n for n in range(1, width + 1)))


def pitch_track(x: np.ndarray, cfg: FeatureConfig) -> tuple[np.ndarray, np.ndarray]:
    """F0 (Hz) and voicing strength (peak normalised autocorrelation, 0..1) per frame, ``(T,)`` each.

    Frames as in :func:`mfcc` (same count); autocorrelation by FFT, corrected for the Hann window
    taper, peak searched over lags ``fs/f0_max .. fs/f0_min`` with parabolic interpolation.
    """
    L, H = round(cfg.frame_s * cfg.fs_hz), round(cfg.hop_s * cfg.fs_hz)
    win = np.hanning(L)
    fr = frames(np.asarray(x, dtype=float), L, H)
    fr = (fr - fr.mean(axis=1, keepdims=True)) * win
    n = int(2 ** np.ceil(np.log2(2 * L)))
    r = np.fft.irfft(np.abs(np.fft.rfft(fr, n=n, axis=1)) ** 2, n=n, axis=1)[:, :L]
    rw = np.fft.irfft(np.abs(np.fft.rfft(win, n=n)) ** 2, n=n)[:L]
    lo = max(2, int(cfg.fs_hz / cfg.f0_max_hz))
    hi = min(L - 2, int(np.ceil(cfg.fs_hz / cfg.f0_min_hz)))
    rn = r[:, lo:hi + 1] / np.maximum(r[:, :1], 1e-12) * (rw[0] / rw[lo:hi + 1])[None, :]
    if rn.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    # first local maximum within 90 % of the global peak (avoids sub-octave errors)
    peak = rn.max(axis=1, keepdims=True)
    left = np.concatenate([rn[:, :1], rn[:, :-1]], axis=1)
    right = np.concatenate([rn[:, 1:], rn[:, -1:]], axis=1)
    cand = (rn >= 0.9 * peak) & (rn >= left) & (rn >= right)
    k = np.argmax(cand, axis=1)
    strength = rn[np.arange(rn.shape[0]), k]
    km, kp = np.clip(k - 1, 0, rn.shape[1] - 1), np.clip(k + 1, 0, rn.shape[1] - 1)
    a, b, c = rn[np.arange(rn.shape[0]), km], strength, rn[np.arange(rn.shape[0]), kp]
    den = a - 2 * b + c
    off = np.where(np.abs(den) > 1e-12, 0.5 * (a - c) / np.where(np.abs(den) > 1e-12, den, 1.0), 0.0)
    lag = lo + k + np.clip(off, -0.5, 0.5)
    return cfg.fs_hz / lag, np.clip(strength, 0.0, 1.0)


def speech_frames(energy_db: np.ndarray, floor_db: float = 3.0, range_db: float = 45.0) -> np.ndarray:
    """Boolean mask of speech frames: above the noise floor (10th percentile) + ``floor_db`` and within
    ``range_db`` of the loudest frame."""
    if energy_db.size == 0:
        return np.zeros(0, dtype=bool)
    noise = np.percentile(energy_db, 10)
    return (energy_db > noise + floor_db) & (energy_db > np.max(energy_db) - range_db)


def snr_estimate_db(x: np.ndarray, fs_hz: int, frame_s: float = 0.02, low_pct: float = 10.0,
                    high_pct: float = 90.0) -> float:
    """Blind SNR estimate of a mono utterance (dB): the ``high_pct`` percentile of its frame energies
    (speech) over the ``low_pct`` percentile (the noise between words), frames of ``frame_s``.

    Not the true SNR: it reads about 33 dB on the benchmark's enrollment acquisitions (MVDR output of
    20 dB per-mic recordings) and 23 / 14 / 9 / 5 dB once white noise is added at 20 / 10 / 5 / 0 dB of
    their speech level. It ranks utterances by noise: the speaker threshold depends on it
    (agents/acoustic/speaker/decision.py :func:`threshold_at`), estimated the same way at enrollment and at
    identification. NaN for audio shorter than two frames.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 2:
        x = x.mean(axis=1)
    n = max(1, int(frame_s * fs_hz))
    k = x.size // n
    if k < 2:
        return float("nan")
    e_db = 10.0 * np.log10(np.mean(x[: k * n].reshape(k, n) ** 2, axis=1) + 1e-20)
    return float(np.percentile(e_db, high_pct) - np.percentile(e_db, low_pct))


def resample(x: np.ndarray, fs_in_hz: int, fs_out_hz: int) -> np.ndarray:
    if int(fs_in_hz) == int(fs_out_hz):
        return np.asarray(x, dtype=float)
    g = np.gcd(int(fs_in_hz), int(fs_out_hz))
    return resample_poly(np.asarray(x, dtype=float), int(fs_out_hz) // g, int(fs_in_hz) // g)


def mono_at(x: np.ndarray, fs_hz: int, to_fs_hz: int) -> np.ndarray:
    """Audio (N,) or (N, C) as mono (the mean of the channels) resampled to ``to_fs_hz``; ValueError otherwise."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 2:
        x = x.mean(axis=1)
    if x.ndim != 1:
        raise ValueError(f"audio must be mono (N,) or (N, C), got shape {x.shape}")
    return resample(x, fs_hz, to_fs_hz)


def features(x: np.ndarray, fs_hz: int, cfg: FeatureConfig | None = None) -> np.ndarray:
    """Speaker features ``(T, 3 n_mfcc)``: MFCC + deltas + delta-deltas on speech frames, CMVN.

    x: mono ``(N,)`` (a multichannel ``(N, C)`` file is averaged); fs_hz: its sample rate.
    Raises ValueError if no speech frame is found (silence or too short).
    """
    cfg = cfg or FeatureConfig()
    x = mono_at(x, fs_hz, cfg.fs_hz)
    C, e_db = mfcc(x, cfg)
    D = deltas(C, cfg.delta_width)
    A = deltas(D, cfg.delta_width)
    keep = speech_frames(e_db, cfg.vad_floor_db, cfg.vad_range_db)
    if cfg.pitch:
        f0, v = pitch_track(x, cfg)
        keep &= v >= cfg.voicing_min
        lf0 = np.log2(np.clip(f0, cfg.f0_min_hz, cfg.f0_max_hz) / 100.0)
    X = np.hstack([C, D, A])
    if X.shape[0] == 0 or keep.sum() < 10:
        raise ValueError(f"only {int(keep.sum())} speech frames found (need >= 10): silent or too short audio")
    X = X[keep]
    if cfg.pitch and cfg.pitch_smooth_frames > 1:
        lf0 = lf0.copy()
        lf0[keep] = running_median(lf0[keep], cfg.pitch_smooth_frames)
    mu, sd = X.mean(axis=0), X.std(axis=0)
    X = (X - (mu if cfg.cmn else 0.0)) / (np.maximum(sd, 1e-8) if cfg.cmvn_var else 1.0)
    if cfg.pitch:
        # log-F0 is not mean-normalised: the speaker's pitch level is the information
        X = np.hstack([X, cfg.pitch_scale * lf0[keep, None], cfg.pitch_scale * deltas(lf0[:, None], cfg.delta_width)[keep]])
    return X


def room_features(x: np.ndarray, fs_hz: int, cfg: FeatureConfig | None = None, vad_mode: int = 2) -> np.ndarray:
    """Features of the GMM-UBM speaker models (:mod:`agents.acoustic.speaker.ubm`), ``(T, 2 (n_mfcc - 1))``:
    MFCC c1.. (c0, the level, dropped) and their deltas on the frames that the WebRTC VAD AND the energy gate
    call speech (:mod:`agents.acoustic.speaker.vad`), cepstral mean subtracted over the utterance (a
    room's or a microphone's fixed response is an added constant in the cepstrum). No pitch, no
    delta-deltas: on LibriSpeech speakers through simulated rooms (RT60 0.3-0.8 s, 5-20 dB) neither helped
    (pitch: closed set 96 -> 92 % at RT60 0.6 s, 10 dB).

    Never raises for silence: ``T`` may be 0 or small; the caller decides whether it is enough speech
    (:func:`agents.acoustic.speaker.vad.speech_seconds`).
    """
    from agents.acoustic.speaker.vad import frame_mask
    cfg = cfg or FeatureConfig()
    x = mono_at(x, fs_hz, cfg.fs_hz)
    x = np.where(np.isfinite(x), x, 0.0)
    D = 2 * (cfg.n_mfcc - 1)
    L, H = round(cfg.frame_s * cfg.fs_hz), round(cfg.hop_s * cfg.fs_hz)
    if x.size < L:
        return np.zeros((0, D))
    C, e_db = mfcc(x, cfg)
    keep = speech_frames(e_db, cfg.vad_floor_db, cfg.vad_range_db)
    if cfg.fs_hz in (8000, 16000, 32000, 48000):
        keep &= frame_mask(x, C.shape[0], L, H, cfg.fs_hz, vad_mode)
    C = C[:, 1:]
    X = np.hstack([C, deltas(C, cfg.delta_width)])[keep]
    return X - X.mean(axis=0) if X.shape[0] else X
