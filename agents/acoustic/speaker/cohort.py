"""The cohort: voices that are never enrolled, as a UBM and per-utterance statistics (no audio).

A cohort file (``.npz``, arrays only, no pickles) holds

* the UBM (:class:`agents.acoustic.speaker.ubm.UBM`) trained on every frame of the cohort's utterances and of
  their room + noise copies;
* the Baum-Welch statistics ``N (K, C)`` and ``F (K, C, D)`` of each of those K signals, with the index of its
  voice (``speaker (K,)``) and whether it is the clean original (``clean (K,)``);
* the feature and augmentation settings it was made with (JSON), which a speaker database must share.

Its uses: the UBM of the speaker models; the cohort models (one MAP model per cohort voice from all its
statistics) for T-norm; the cohort signals' statistics for Z-norm; and the impostor trials of the threshold's
calibration (each cohort voice scored with itself left out of the normalisation).

The shipped cohort (``agents/acoustic/speaker/cohort/``, README there) is built by
``python -m agents.acoustic.speaker.cohort OUT.npz FILE_OR_DIR ...`` (one voice per file, or per directory).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.acoustic.speaker import augment, ubm as U
from agents.acoustic.speaker.features import FeatureConfig, room_features

COHORT_FORMAT = "dps-speaker-cohort"
COHORT_VERSION = 1
DEFAULT_COHORT = Path(__file__).with_name("cohort") / "librispeech57.npz"


class CohortError(Exception):
    """The cohort file is missing or unreadable (message names the file)."""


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

    @property
    def relevance(self) -> float:
        return float(self.settings.get("relevance", 16.0))

    def model_offsets(self) -> np.ndarray:
        """MAP mean offsets of each cohort voice from all its signals, ``(L, C, D)``."""
        L = len(self.names)
        Ns = np.stack([self.N[self.speaker == j].sum(axis=0) for j in range(L)])
        Fs = np.stack([self.F[self.speaker == j].sum(axis=0) for j in range(L)])
        return U.map_offsets(Ns, Fs, self.relevance)

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.stem + ".tmp.npz")
        T = np.maximum(self.N, 1e-9)[..., None]
        np.savez_compressed(
            tmp, format=np.array(COHORT_FORMAT), version=np.array(COHORT_VERSION),
            settings=np.array(json.dumps(self.settings)), names=np.array(self.names),
            ubm_weights=self.ubm.weights, ubm_means=self.ubm.means, ubm_covars=self.ubm.covars,
            speaker=self.speaker.astype(np.int16), clean=self.clean, N=self.N.astype(np.float32),
            # first-order statistics as the per-component mean offset F/N (float16: ~1e-3 relative, far below
            # the spread of a speaker's statistics); F is restored as N * offset
            Fmean=(self.F / T).astype(np.float16))
        tmp.replace(path)


def load(path: str | Path | None = None) -> Cohort:
    """The cohort at ``path`` (default: the shipped one); CohortError naming the file."""
    path = Path(path) if path else DEFAULT_COHORT
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != COHORT_FORMAT or int(z["version"]) != COHORT_VERSION:
                raise CohortError(f"{path}: not a {COHORT_FORMAT} version {COHORT_VERSION} file")
            ubm = U.UBM(z["ubm_weights"].astype(float), z["ubm_means"].astype(float), z["ubm_covars"].astype(float))
            N = z["N"].astype(float)
            c = Cohort(ubm, [str(s) for s in z["names"]], z["speaker"].astype(int), z["clean"].astype(bool), N,
                       z["Fmean"].astype(float) * N[..., None], json.loads(str(z["settings"])), str(path))
    except FileNotFoundError:
        raise CohortError(f"{path}: cohort file missing") from None
    except CohortError:
        raise
    except Exception as e:  # noqa: BLE001 - any decoding problem is a corrupt file
        raise CohortError(f"{path}: unreadable cohort ({type(e).__name__}: {e})") from None
    K, C, D = c.F.shape
    if (c.ubm.means.shape != (C, D) or c.N.shape != (K, C) or c.speaker.shape != (K,)
            or not np.all(np.isfinite(c.F)) or c.speaker.max(initial=-1) >= len(c.names) or np.any(c.ubm.covars <= 0)):
        raise CohortError(f"{path}: cohort arrays have inconsistent shapes or invalid values")
    return c


def build(voices: dict[str, list[tuple[np.ndarray, int]]], n_components: int = 128,
          fcfg: FeatureConfig | None = None, acfg: augment.AugmentConfig | None = None, relevance: float = 16.0,
          seed: int = 0, progress=None) -> Cohort:
    """A cohort from ``{voice: [(x, fs_hz), ...]}``: each signal and its ``acfg.n_copies`` room + noise copies
    (seeded by ``seed`` and the voice's name) -> features -> UBM on all of them -> statistics of each."""
    fcfg = fcfg or FeatureConfig()
    acfg = acfg or augment.AugmentConfig(n_copies=3, seed=seed + 1000)
    feats, spk, clean = [], [], []
    names = sorted(voices)
    for j, name in enumerate(names):
        for i, (x, fs) in enumerate(voices[name]):
            from agents.acoustic.speaker.features import resample
            x = resample(np.asarray(x, dtype=float).reshape(len(x), -1).mean(axis=1), fs, fcfg.fs_hz)
            for k, y in enumerate(augment.copies(x, acfg, f"cohort/{name}/{i}", fcfg.fs_hz)):
                X = room_features(y, fcfg.fs_hz, fcfg)
                if X.shape[0] >= 50:
                    feats.append(X)
                    spk.append(j)
                    clean.append(k == 0)
        if progress:
            progress(j + 1, len(names), "cohort voices")
    ubm = U.train_ubm(np.vstack(feats), n_components, seed)
    stats = [U.bw_stats(ubm, X) for X in feats]
    return Cohort(ubm, names, np.array(spk), np.array(clean), np.stack([s[0] for s in stats]),
                  np.stack([s[1] for s in stats]),
                  {"features": fcfg.model_dump(), "augment": acfg.model_dump(), "relevance": relevance,
                   "n_components": n_components, "seed": seed, "voices": names})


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
    ap = argparse.ArgumentParser(prog="python -m agents.acoustic.speaker.cohort",
                                 description="Build a speaker cohort file (UBM + statistics) from never-enrolled voices.")
    ap.add_argument("out", help="output .npz")
    ap.add_argument("inputs", nargs="+", help="audio files (one voice each) or directories (one voice each)")
    ap.add_argument("--components", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)

    def progress(done, total, what):
        print(f"\r  {what}: {done}/{total}", end="\n" if done == total else "", file=sys.stderr, flush=True)
    c = build(_voices_from(a.inputs), a.components, seed=a.seed, progress=progress)
    c.save(a.out)
    print(f"{a.out}: {len(c.names)} voices, {len(c.speaker)} signals, UBM {c.ubm.means.shape[0]} x {c.ubm.means.shape[1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
