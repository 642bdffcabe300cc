"""The cohort: voices that are never enrolled, as a UBM and per-utterance statistics (no audio).

A cohort file (``.npz``, arrays only, no pickles) holds

* the UBM (:class:`agents.acoustic.speaker.ubm.UBM`) trained on every frame of the cohort's utterances and of
  their room + noise copies;
* the Baum-Welch statistics ``N (K, C)`` and ``F (K, C, D)`` of each of those K signals, with the index of its
  voice (``speaker (K,)``) and whether it is the clean original (``clean (K,)``);
* the feature and augmentation settings it was made with (JSON), which a speaker database must share;
* the two calibration halves (:class:`CalibrationHalf`): voice ``j`` (names sorted) is in half ``j % 2``; half
  ``k`` has its own UBM, trained on the signals of its voices only, and the statistics of EVERY cohort signal
  against that UBM.

Its uses: the UBM of the speaker models; the cohort models (one MAP model per cohort voice from all its
statistics) for T-norm; the cohort signals' statistics for Z-norm; and, through the halves, the impostor trials
of the threshold's calibration: half ``k`` is a complete scoring system (UBM, Z-norm signals, T-norm models) to
which the voices of the other half are strangers, never in its UBM nor in its normalisation, as an intruder is
to the full system (:func:`agents.acoustic.speaker.room_db.calibrate`). (Version 1 had no halves and scored each
cohort voice with itself only left out of the normalisation: that voice was in the UBM, its impostor scores ran
lower than a real stranger's and the threshold let strangers in, issue 21.)

The shipped cohort (``agents/acoustic/speaker/cohort/``, README there) is built by
``python -m agents.acoustic.speaker.cohort OUT.npz FILE_OR_DIR ...`` (one voice per file, or per directory).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents.acoustic.speaker import augment, ubm as U
from agents.acoustic.speaker.features import FeatureConfig, room_features

COHORT_FORMAT = "dps-speaker-cohort"
COHORT_VERSION = 3          # 3: offsets as int8 with a scale; 2: float16 offsets (still read); 1: no halves (not read)
READABLE_VERSIONS = (2, 3)
DEFAULT_COHORT = Path(__file__).with_name("cohort") / "librispeech57.npz"


class CohortError(Exception):
    """The cohort file is missing or unreadable (message names the file)."""


@dataclass
class CalibrationHalf:
    """Half ``k`` of the cohort's voices as a scoring system of the calibration: the UBM trained on the signals of
    the voices of half ``k`` only, and the statistics of every cohort signal against it (``N (K, C)``,
    ``F (K, C, D)``, the order of :attr:`Cohort.speaker`)."""
    ubm: U.UBM
    N: np.ndarray
    F: np.ndarray


@dataclass
class Cohort:
    ubm: U.UBM
    names: list[str]           # one per voice
    speaker: np.ndarray        # (K,) voice index of each signal
    clean: np.ndarray          # (K,) bool: the original signal (not a room copy)
    N: np.ndarray              # (K, C)
    F: np.ndarray              # (K, C, D)
    settings: dict             # {"features": FeatureConfig dict, "augment": AugmentConfig dict, "relevance": r}
    path: str = ""
    halves: list[CalibrationHalf] = field(default_factory=list)   # two, or none (a cohort being built)

    @property
    def relevance(self) -> float:
        return float(self.settings.get("relevance", 16.0))

    @property
    def voice_half(self) -> np.ndarray:
        """``(L,)`` the calibration half of each voice: ``j % 2``."""
        return np.arange(len(self.names)) % 2

    def model_offsets(self, N: np.ndarray | None = None, F: np.ndarray | None = None) -> np.ndarray:
        """MAP mean offsets of each cohort voice from all its signals, ``(L, C, D)``; statistics ``N (K, C)``,
        ``F (K, C, D)`` (default: against the full UBM, :attr:`N`, :attr:`F`)."""
        N = self.N if N is None else N
        F = self.F if F is None else F
        L = len(self.names)
        Ns = np.stack([N[self.speaker == j].sum(axis=0) for j in range(L)])
        Fs = np.stack([F[self.speaker == j].sum(axis=0) for j in range(L)])
        return U.map_offsets(Ns, Fs, self.relevance)

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.stem + ".tmp.npz")
        if len(self.halves) != 2:
            raise ValueError("a cohort file needs its two calibration halves (build() makes them)")

        def system(prefix: str, ubm: U.UBM, N: np.ndarray, F: np.ndarray) -> dict:
            # first-order statistics as the per-component mean offset F/N, quantised to int8 with one scale per
            # signal and component (max |offset| / 127: a step of 0.4 % of that component's largest coordinate,
            # far below the spread of a speaker's statistics); F is restored as N * q * scale. Keeps the file
            # under 5 MiB (float16 offsets made it 6.9 MB)
            off = F / np.maximum(N, 1e-9)[..., None]
            scale = (np.abs(off).max(axis=-1) / 127.0).astype(np.float32)
            q = np.rint(off / np.maximum(scale, 1e-30)[..., None]).clip(-127, 127).astype(np.int8)
            return {f"{prefix}ubm_weights": ubm.weights, f"{prefix}ubm_means": ubm.means,
                    f"{prefix}ubm_covars": ubm.covars, f"{prefix}N": N.astype(np.float32),
                    f"{prefix}Fq": q, f"{prefix}Fscale": scale}
        arrays = system("", self.ubm, self.N, self.F)
        for k, h in enumerate(self.halves):
            arrays |= system(f"half{k}_", h.ubm, h.N, h.F)
        np.savez_compressed(
            tmp, format=np.array(COHORT_FORMAT), version=np.array(COHORT_VERSION),
            settings=np.array(json.dumps(self.settings)), names=np.array(self.names),
            speaker=self.speaker.astype(np.int16), clean=self.clean, **arrays)
        tmp.replace(path)


def load(path: str | Path | None = None) -> Cohort:
    """The cohort at ``path`` (default: the shipped one); CohortError naming the file."""
    path = Path(path) if path else DEFAULT_COHORT
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != COHORT_FORMAT or int(z["version"]) not in READABLE_VERSIONS:
                raise CohortError(f"{path}: not a {COHORT_FORMAT} version {COHORT_VERSION} file (rebuild it: "
                                  "python -m agents.acoustic.speaker.cohort)")
            quantised = int(z["version"]) >= 3

            def system(prefix: str) -> tuple[U.UBM, np.ndarray, np.ndarray]:
                N = z[f"{prefix}N"].astype(float)
                ubm = U.UBM(z[f"{prefix}ubm_weights"].astype(float), z[f"{prefix}ubm_means"].astype(float),
                            z[f"{prefix}ubm_covars"].astype(float))
                if quantised:
                    off = z[f"{prefix}Fq"].astype(float) * z[f"{prefix}Fscale"].astype(float)[..., None]
                else:
                    off = z[f"{prefix}Fmean"].astype(float)
                return ubm, N, off * N[..., None]
            ubm, N, F = system("")
            c = Cohort(ubm, [str(s) for s in z["names"]], z["speaker"].astype(int), z["clean"].astype(bool), N, F,
                       json.loads(str(z["settings"])), str(path),
                       [CalibrationHalf(*system(f"half{k}_")) for k in (0, 1)])
    except FileNotFoundError:
        raise CohortError(f"{path}: cohort file missing") from None
    except CohortError:
        raise
    except Exception as e:  # noqa: BLE001 - any decoding problem is a corrupt file
        raise CohortError(f"{path}: unreadable cohort ({type(e).__name__}: {e})") from None
    K, C, D = c.F.shape
    if (c.speaker.shape != (K,) or c.speaker.max(initial=-1) >= len(c.names) or len(c.names) < 4
            or not all(_consistent(ubm, N, F, K) for ubm, N, F in [(c.ubm, c.N, c.F)]
                       + [(h.ubm, h.N, h.F) for h in c.halves])):
        raise CohortError(f"{path}: cohort arrays have inconsistent shapes or invalid values")
    return c


def _consistent(ubm: U.UBM, N: np.ndarray, F: np.ndarray, K: int) -> bool:
    C, D = ubm.means.shape
    return (N.shape == (K, C) and F.shape == (K, C, D) and ubm.weights.shape == (C,) and ubm.covars.shape == (C, D)
            and bool(np.all(np.isfinite(F))) and not bool(np.any(ubm.covars <= 0)))


def build(voices: dict[str, list[tuple[np.ndarray, int]]], n_components: int = 128,
          fcfg: FeatureConfig | None = None, acfg: augment.AugmentConfig | None = None, relevance: float = 16.0,
          seed: int = 0, progress=None) -> Cohort:
    """A cohort from ``{voice: [(x, fs_hz), ...]}`` (at least 4 voices): each signal and its ``acfg.n_copies``
    room + noise copies (seeded by ``seed`` and the voice's name) -> features -> UBM on all of them -> statistics
    of each; then per calibration half ``k`` (voices ``j % 2 == k``, names sorted) a UBM on its voices' signals
    and the statistics of every signal against it."""
    if len(voices) < 4:
        raise ValueError(f"a cohort needs at least 4 voices (two per calibration half), got {len(voices)}")
    fcfg = fcfg or FeatureConfig()
    acfg = acfg or augment.AugmentConfig(n_copies=3, seed=seed + 1000)
    feats, spk, clean = [], [], []
    names = sorted(voices)
    for j, k, _y, X in signals(voices, seed, acfg, fcfg, progress):
        feats.append(X)
        spk.append(j)
        clean.append(k == 0)
    c = from_features(feats, np.array(spk), np.array(clean), names, n_components, seed)
    c.settings = {"features": fcfg.model_dump(), "augment": acfg.model_dump(), "relevance": relevance,
                  "n_components": n_components, "seed": seed, "voices": names}
    return c


def signals(voices: dict[str, list[tuple[np.ndarray, int]]], seed: int = 0, acfg: augment.AugmentConfig | None = None,
            fcfg: FeatureConfig | None = None, progress=None):
    """The cohort signals of :func:`build`, in its order: ``(voice index j (names sorted), copy index k (0: the
    clean original), signal y at fcfg.fs_hz, features X)`` for each signal and room + noise copy that has at least
    50 speech frames (the d-vector cohort, :mod:`agents.acoustic.speaker.dvector`, embeds the same signals)."""
    from agents.acoustic.speaker.features import resample
    fcfg = fcfg or FeatureConfig()
    acfg = acfg or augment.AugmentConfig(n_copies=3, seed=seed + 1000)
    names = sorted(voices)
    for j, name in enumerate(names):
        for i, (x, fs) in enumerate(voices[name]):
            x = resample(np.asarray(x, dtype=float).reshape(len(x), -1).mean(axis=1), fs, fcfg.fs_hz)
            for k, y in enumerate(augment.copies(x, acfg, f"cohort/{name}/{i}", fcfg.fs_hz)):
                X = room_features(y, fcfg.fs_hz, fcfg)
                if X.shape[0] >= 50:
                    yield j, k, y, X
        if progress:
            progress(j + 1, len(names), "cohort voices")


def from_features(feats: list[np.ndarray], speaker: np.ndarray, clean: np.ndarray, names: list[str],
                  n_components: int = 128, seed: int = 0) -> Cohort:
    """The cohort of signals with features ``feats[i] (T_i, D)``, of voice ``names[speaker[i]]``, ``clean[i]``
    the original: the UBM on all of them and the statistics of each; per calibration half ``k`` (the voices
    ``j % 2 == k``) a UBM on its voices' signals only and the statistics of every signal against it. Settings:
    relevance 16 (:func:`build` fills them in)."""
    speaker = np.asarray(speaker, dtype=int)
    if len(set(speaker.tolist())) < 4:
        raise ValueError("a cohort needs at least 4 voices with signals (two per calibration half)")

    def system(signals: list[int]) -> tuple[U.UBM, np.ndarray, np.ndarray]:
        ubm = U.train_ubm(np.vstack([feats[i] for i in signals]), n_components, seed)
        st = [U.bw_stats(ubm, X) for X in feats]
        return ubm, np.stack([s[0] for s in st]), np.stack([s[1] for s in st])
    ubm, N, F = system(list(range(len(feats))))
    halves = [CalibrationHalf(*system([i for i in range(len(feats)) if speaker[i] % 2 == k])) for k in (0, 1)]
    return Cohort(ubm, list(names), speaker, np.asarray(clean, dtype=bool), N, F, {"relevance": 16.0}, halves=halves)


def _voices_from(paths: list[str]) -> dict[str, list[tuple[np.ndarray, int]]]:
    import soundfile as sf
    out: dict[str, list] = {}
    for p in map(Path, paths):
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in (".wav", ".flac")) if p.is_dir() else [p]
        name = p.name if p.is_dir() else p.stem
        for f in files:
            x, fs = sf.read(str(f), dtype="float64", always_2d=True)
            out.setdefault(name, []).append((x.mean(axis=1), int(fs)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m agents.acoustic.speaker.cohort", description="Build a speaker "
                                 "cohort file (UBM + statistics, calibration halves) from never-enrolled voices.")
    ap.add_argument("out", help="output .npz")
    ap.add_argument("inputs", nargs="+", help="audio files (one voice each) or directories (one voice each)")
    ap.add_argument("--components", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)

    def progress(done, total, what):
        print(f"\r  {what}: {done}/{total}", end="\n" if done == total else "", file=sys.stderr, flush=True)
    c = build(_voices_from(a.inputs), a.components, seed=a.seed, progress=progress)
    c.save(a.out)
    print(f"{a.out}: {len(c.names)} voices, {len(c.speaker)} signals, UBM {c.ubm.means.shape[0]} x "
          f"{c.ubm.means.shape[1]}, calibration halves of {len(c.names[0::2])} and {len(c.names[1::2])} voices")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
