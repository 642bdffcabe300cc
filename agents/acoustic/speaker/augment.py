"""Room-simulated and noisy copies of an utterance (multi-condition enrollment of the GMM-UBM speaker models).

A copy is the utterance as a microphone at ``distance_m`` from the talker hears it in a shoebox room of
reverberation time ``rt60_s`` (pyroomacoustics image-source method, wall absorption from Sabine's formula,
``pyroomacoustics.inverse_sabine``), plus white noise at ``snr_db`` of the reverberant speech's power.
Rooms, positions, RT60, distance and SNR are drawn from ``AugmentConfig`` ranges by a seeded generator, so
the copies of an enrollment are reproducible.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class AugmentConfig(BaseModel):
    """Ranges of the simulated rooms and noise of the enrollment copies; stored in the speaker database."""
    model_config = ConfigDict(extra="forbid")
    n_copies: int = Field(8, ge=0, le=32, description="room + noise copies of each enrollment utterance (besides "
                          "the clean one); 8 rather than 4: on bench_real_speech.py room draws of seed 1 (LibriSpeech "
                          "speakers, RT60 0.3-0.6 s, 10-20 dB), the fraction of enrolled voices rejected at 5 % of "
                          "the strangers accepted fell from 11.0 to 8.8 % (mean over the conditions, Z-norm); "
                          "enrollment takes about twice as long")
    rt60_s: tuple[float, float] = Field((0.2, 0.8), description="range of the reverberation time (Sabine target)")
    distance_m: tuple[float, float] = Field((1.0, 4.0), description="range of the talker-microphone distance")
    snr_db: tuple[float, float] = Field((5.0, 30.0), description="range of the white-noise SNR (of the reverberant "
                                        "speech power)")
    seed: int = Field(0, description="seed of the draws (with the speaker name and the utterance index)")


def room_impulse_response(rt60_s: float, distance_m: float, rng: np.random.Generator, fs_hz: int = 16000) -> np.ndarray:
    """Impulse response ``(L,)`` from a talker (1.6 m high) to a microphone ``distance_m`` away (horizontally,
    1.2 m high) in a random shoebox room of 4-8 x 4-7 x 2.6-3.5 m with walls of one absorption for ``rt60_s``
    (Sabine, ``pyroomacoustics.inverse_sabine``; the image-source RT60 reads longer, 0.66 s for a 0.5 s target)."""
    import pyroomacoustics as pra
    for _ in range(50):
        dims = np.array([rng.uniform(4.0, 8.0), rng.uniform(4.0, 7.0), rng.uniform(2.6, 3.5)])
        if distance_m < min(dims[:2]) - 1.2:
            break
    e_abs, max_order = pra.inverse_sabine(float(rt60_s), dims)
    room = pra.ShoeBox(dims, fs=fs_hz, materials=pra.Material(float(e_abs)), max_order=int(max_order))
    for _ in range(200):
        src = np.array([rng.uniform(0.5, dims[0] - 0.5), rng.uniform(0.5, dims[1] - 0.5), 1.6])
        a = rng.uniform(0.0, 2.0 * np.pi)
        mic = src + np.array([distance_m * np.cos(a), distance_m * np.sin(a), -0.4])
        if np.all(mic[:2] > 0.3) and np.all(mic[:2] < dims[:2] - 0.3):
            break
    else:   # the distance does not fit at a random angle: along the room's diagonal
        src = np.array([0.5, 0.5, 1.6])
        u = (dims[:2] - 1.0) / np.linalg.norm(dims[:2] - 1.0)
        mic = np.array([*(src[:2] + u * min(distance_m, np.linalg.norm(dims[:2] - 1.0))), 1.2])
    room.add_source(src)
    room.add_microphone(mic)
    room.compute_rir()
    return np.asarray(room.rir[0][0], dtype=float)


def room_copy(x: np.ndarray, rt60_s: float | None, distance_m: float, snr_db: float | None,
              rng: np.random.Generator, fs_hz: int = 16000) -> np.ndarray:
    """``x`` through a random room (``rt60_s`` None: no room) plus white noise at ``snr_db`` (None: none),
    same length, peak-normalised to 0.5."""
    from scipy.signal import fftconvolve
    x = np.asarray(x, dtype=float)
    y = fftconvolve(x, room_impulse_response(rt60_s, distance_m, rng, fs_hz))[: x.size] if rt60_s else x.copy()
    if snr_db is not None:
        p = float(np.mean(y ** 2))
        y = y + rng.standard_normal(y.size) * np.sqrt(p / 10 ** (snr_db / 10.0))
    peak = float(np.max(np.abs(y))) if y.size else 0.0
    return y * (0.5 / peak) if peak > 0 else y


def copies(x: np.ndarray, cfg: AugmentConfig, key: str, fs_hz: int = 16000) -> list[np.ndarray]:
    """``[x, copy_1, ..., copy_n]``: the clean signal then ``cfg.n_copies`` room + noise copies drawn with the
    generator seeded by ``(cfg.seed, key)``."""
    rng = np.random.default_rng([cfg.seed, *key.encode()])
    out = [np.asarray(x, dtype=float)]
    for _ in range(cfg.n_copies):
        out.append(room_copy(x, rng.uniform(*cfg.rt60_s), rng.uniform(*cfg.distance_m), rng.uniform(*cfg.snr_db),
                             rng, fs_hz))
    return out
