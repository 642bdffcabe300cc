"""Test scenes for beamforming and speaker identification: espeak-ng voices, pyroomacoustics rooms.

Used by tests/beamform, tests/speaker and the benchmarks. Nothing is downloaded: voices are
synthesised with the Debian espeak-ng binary, rooms are rendered with pyroomacoustics (ShoeBox +
image source method). Both are cached under ``$DPS_TEST_CACHE`` (default /tmp/dps-test-cache).

Voice: an espeak-ng voice spec ``"en+m3"`` plus pitch ``-p`` and speed ``-s``. Generating command of a
cached file: ``espeak-ng -v VOICE -p PITCH -s SPEED -w OUT.wav "TEXT"`` then resampled to 16 kHz.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf
from scipy.signal import fftconvolve, resample_poly

FS_HZ = 16000
CACHE_DIR = Path(os.environ.get("DPS_TEST_CACHE", "/tmp/dps-test-cache"))

# Different texts per utterance (Harvard sentences, public domain).
TEXTS = [
    "The birch canoe slid on the smooth planks.",
    "Glue the sheet to the dark blue background.",
    "It is easy to tell the depth of a well.",
    "These days a chicken leg is a rare dish.",
    "Rice is often served in round bowls.",
    "The juice of lemons makes fine punch.",
    "The box was thrown beside the parked truck.",
    "The hogs were fed chopped corn and garbage.",
    "Four hours of steady work faced us.",
    "A large size in stockings is hard to sell.",
    "The boy was there when the sun rose.",
    "A rod is used to catch pink salmon.",
    "The source of the huge river is the clear spring.",
    "Kick the ball straight and follow through.",
    "Help the woman get back to her feet.",
    "A pot of tea helps to pass the evening.",
    "Smoky fires lack flame and heat.",
    "The soft cushion broke the man's fall.",
    "The salt breeze came across from the sea.",
    "The girl at the booth sold fifty bonds.",
    "The small pup gnawed a hole in the sock.",
    "The fish twisted and turned on the bent hook.",
    "Press the pants and sew a button on the vest.",
    "The swan dive was far short of perfect.",
    "The beauty of the view stunned the young boy.",
    "Two blue fish swam in the tank.",
    "Her purse was full of useless trash.",
    "The colt reared and threw the tall rider.",
    "It snowed, rained, and hailed the same morning.",
    "Read verse out loud for pleasure.",
]


@dataclass(frozen=True)
class Voice:
    """An espeak-ng synthetic talker."""
    name: str
    spec: str          # espeak-ng -v argument, e.g. "en+m3"
    pitch: int = 50    # -p, 0..99
    speed_wpm: int = 160  # -s


# Twelve talkers: enrolled ones first, the last ones are kept as unknown / interferers.
VOICES = [
    Voice("alice", "en+f2", 60, 150),
    Voice("bob", "en+m3", 40, 165),
    Voice("carol", "en-us+f4", 55, 170),
    Voice("dave", "en-gb-scotland+m1", 35, 150),
    Voice("erin", "en+f5", 70, 160),
    Voice("frank", "en-us+m7", 30, 175),
    Voice("grace", "en-gb-x-rp+f1", 65, 145),
    Voice("heidi", "en-029+m5", 50, 160),
    Voice("ivan", "en+m2", 45, 155),
    Voice("judy", "en-us+f3", 75, 150),
    Voice("kevin", "en-gb-x-gbclan+m4", 38, 170),
    Voice("laura", "en-gb+m6", 62, 158),
]

# More unenrolled talkers for open-set benchmarks (named espeak-ng variants).
#
# Rule for unenrolled voices: no unenrolled voice uses the espeak-ng variant (the "+name" part: the
# formant set of the synthetic vocal tract, /usr/lib/x86_64-linux-gnu/espeak-ng-data/voices/!v/) of an
# ENROLLED voice (VOICES[:8] in bench_speaker.py), because it would be the same synthetic speaker
# with another accent / pitch setting, not a different speaker. A voice that broke the rule is
# replaced by one with the same accent, pitch and speed and, as variant, the first one in
# case-insensitive alphabetical order of the variants of the same gender that no voice of this file
# uses. Voices removed by the rule stay in SAME_VARIANT_VOICES; the benchmark still reports them.
UNKNOWN_EXTRA = [
    Voice("mallory", "en+Andy", 45, 165),
    Voice("nina", "en-us+Annie", 68, 150),
    Voice("oscar", "en-gb+Alex", 42, 160),
    Voice("peggy", "en+linda", 58, 155),
    Voice("quentin", "en-us+max", 36, 170),
    Voice("rupert", "en-gb-scotland+adam", 48, 150),
    Voice("tracy", "en-029+Alicia", 72, 165),     # replaces sybil (en-029+f1), see SAME_VARIANT_VOICES
]

# Unenrolled voices that share their variant with an enrolled one (sybil: f1, like grace
# "en-gb-x-rp+f1"), i.e. the previous open set; measured separately by bench_speaker.py.
SAME_VARIANT_VOICES = [
    Voice("sybil", "en-029+f1", 72, 165),
]


def have_espeak() -> bool:
    return shutil.which("espeak-ng") is not None


def synth(voice: Voice, text: str, fs_hz: int = FS_HZ) -> np.ndarray:
    """Dry utterance ``(N,)`` float at ``fs_hz`` (cached wav)."""
    key = hashlib.sha1(f"{voice.spec}|{voice.pitch}|{voice.speed_wpm}|{text}|{fs_hz}".encode()).hexdigest()[:16]
    path = CACHE_DIR / "voices" / f"{voice.name}_{key}.wav"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        # per-process names: two benchmark runs synthesising the same sentence must not share a file
        raw = path.with_suffix(f".{os.getpid()}.raw.wav")
        subprocess.run(["espeak-ng", "-v", voice.spec, "-p", str(voice.pitch), "-s", str(voice.speed_wpm),
                        "-w", str(raw), text], check=True, capture_output=True)
        x, fs0 = sf.read(raw, dtype="float64")
        raw.unlink()
        g = np.gcd(int(fs0), fs_hz)
        x = resample_poly(x, fs_hz // g, int(fs0) // g)
        x = x / (np.max(np.abs(x)) + 1e-12) * 0.5
        tmp = path.with_suffix(f".{os.getpid()}.tmp.wav")
        sf.write(tmp, x.astype(np.float32), fs_hz, subtype="FLOAT")
        tmp.replace(path)
    x, _ = sf.read(path, dtype="float64")
    return x


def utterance(voice: Voice, text_ids: list[int], min_s: float = 0.0, fs_hz: int = FS_HZ) -> np.ndarray:
    """Concatenate sentences ``TEXTS[i]`` (0.15 s gaps) until at least ``min_s`` seconds."""
    parts, n, k = [], 0, 0
    while k < len(text_ids) or n < min_s * fs_hz:
        x = synth(voice, TEXTS[text_ids[k % len(text_ids)]], fs_hz)
        parts += [x, np.zeros(int(0.15 * fs_hz))]
        n += x.size + int(0.15 * fs_hz)
        k += 1
        if k > 50:
            break
    return np.concatenate(parts)


def write_wav(path: Path, x: np.ndarray, fs_hz: int = FS_HZ) -> Path:
    sf.write(path, np.asarray(x).T.astype(np.float32), fs_hz, subtype="FLOAT")
    return path


# ----------------------------------------------------------------------------------- rooms
ROOM_DIM_M = (6.0, 5.0, 3.0)
ARRAY_CENTER_M = (3.0, 2.5)
ARRAY_Z_M = 1.5


def circular_array(n_mics: int = 32, radius_m: float = 0.15, center=ARRAY_CENTER_M) -> np.ndarray:
    """``(M, 2)`` mic positions of a circular array (pyroomacoustics ``circular_2D_array``)."""
    import pyroomacoustics as pra
    return pra.circular_2D_array(list(center), n_mics, 0.0, radius_m).T.copy()


def rirs(mic_xy: np.ndarray, src_xy: list, rt60_s: float | None, room_dim=ROOM_DIM_M,
         z_m: float = ARRAY_Z_M, fs_hz: int = FS_HZ, max_order: int | None = None) -> list[np.ndarray]:
    """Room impulse responses, one ``(M, L)`` array per source position (cached).

    rt60_s None -> anechoic (image order 0, the direct path only: fractional delay and 1/(4 pi r)).
    Mics and sources at height ``z_m`` so the 2-D geometry of the beamformer holds.
    """
    import pyroomacoustics as pra
    key = hashlib.sha1(repr((np.round(mic_xy, 6).tolist(), [list(map(float, s)) for s in src_xy], rt60_s,
                             room_dim, z_m, fs_hz, max_order)).encode()).hexdigest()[:16]
    path = CACHE_DIR / "rirs" / f"{key}.npz"
    if path.exists():
        data = np.load(path)
        return [data[f"h{i}"] for i in range(len(src_xy))]
    if rt60_s is None:
        room = pra.ShoeBox(list(room_dim), fs=fs_hz, max_order=0)
    else:
        e_abs, order = pra.inverse_sabine(rt60_s, list(room_dim))
        room = pra.ShoeBox(list(room_dim), fs=fs_hz, materials=pra.Material(e_abs),
                           max_order=order if max_order is None else max_order)
    for s in src_xy:
        room.add_source([float(s[0]), float(s[1]), z_m])
    mics3 = np.vstack([np.asarray(mic_xy).T, np.full(len(mic_xy), z_m)])
    room.add_microphone_array(pra.MicrophoneArray(mics3, fs_hz))
    room.compute_rir()
    out = []
    for i in range(len(src_xy)):
        L = max(len(room.rir[m][i]) for m in range(len(mic_xy)))
        h = np.zeros((len(mic_xy), L))
        for m in range(len(mic_xy)):
            h[m, :len(room.rir[m][i])] = room.rir[m][i]
        out.append(h)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **{f"h{i}": h for i, h in enumerate(out)})
    tmp.replace(path)
    return out


def convolve(h: np.ndarray, x: np.ndarray, n: int | None = None) -> np.ndarray:
    """Multichannel image ``(M, n)`` of a dry source ``x (N,)`` through RIRs ``h (M, L)``."""
    y = fftconvolve(h, x[None, :], axes=1)
    n = x.size if n is None else n
    if y.shape[1] < n:
        y = np.pad(y, ((0, 0), (0, n - y.shape[1])))
    return y[:, :n]


def sensor_noise(shape, power: float, rng: np.random.Generator) -> np.ndarray:
    """Independent white Gaussian noise per microphone with variance ``power``."""
    return rng.standard_normal(shape) * np.sqrt(power)


def power(x: np.ndarray) -> float:
    return float(np.mean(np.asarray(x) ** 2))


def active_power(x: np.ndarray, fs_hz: int = FS_HZ, frame_s: float = 0.02, rel_db: float = -30.0) -> float:
    """Mean power of a mono signal over frames within ``rel_db`` of its loudest frame (speech level)."""
    n = int(frame_s * fs_hz)
    k = x.size // n
    e = np.mean(x[:k * n].reshape(k, n) ** 2, axis=1)
    return float(np.mean(e[e > np.max(e) * 10 ** (rel_db / 10)]))
