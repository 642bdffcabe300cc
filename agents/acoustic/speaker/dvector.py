"""d-vector speaker embeddings: Resemblyzer's trained speaker encoder, cosine scores and the cohort's embeddings.

The encoder (``resemblyzer.VoiceEncoder``, the GE2E model of Wan et al. 2018, "Generalized end-to-end loss for
speaker verification": a 3-layer LSTM of 256 units over 40 mel bands, 1.6 s partial utterances, the embedding the
L2-normalised mean of the partials', 256 values) ships its weights inside the ``resemblyzer`` package
(``pretrained.pt``, 17 MB): nothing is downloaded at run time. Installed with the ``voice`` extra
(``pip install -e '.[voice]'``); without it :func:`encoder` raises :class:`DvectorUnavailable` naming the package
and the extra.

Training data of the encoder: LibriSpeech train-other-500, VoxCeleb1 and VoxCeleb2. The speakers of the benchmark
(``../shared/realdata/librispeech/``: enrolled from test-other, strangers from train-clean-100) are disjoint from
it, so bench_real_speech.py does not test the encoder on voices it was trained on.

Scores (:func:`cosine_scores`): the cosine of an utterance's embedding with a speaker model, the normalised mean of
the embeddings of its enrollment signals (:func:`speaker_model`); S-norm against the cohort
(:func:`agents.acoustic.speaker.ubm.snorm`: the model against the cohort's room copies, the utterance against the
cohort's voice models). On the room draws of seed 1 of bench_real_speech.py (RT60 0.3-0.6 s, 10-20 dB) the d-vector
alone had an EER of 1.8-13 % (raw cosines 14-22 %), the GMM-UBM 3.2-8.2 %, their fusion
(:mod:`agents.acoustic.speaker.room_db`) 0-5 %.

Cohort embeddings (:class:`CohortEmbeddings`, ``.npz``, no pickles): one embedding per cohort signal, aligned with
the signals of the GMM-UBM cohort (:mod:`agents.acoustic.speaker.cohort`, same voices, same room copies, same
order), so that its calibration halves serve both; built by
``python -m agents.acoustic.speaker.dvector OUT.npz COHORT.npz FILE_OR_DIR ...``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

EMBEDDING_DIM = 256
ENCODER_FS_HZ = 16000
FORMAT = "dps-dvector-cohort"
VERSION = 1
DEFAULT_COHORT_EMBEDDINGS = Path(__file__).with_name("cohort") / "librispeech57_dvectors.npz"


class DvectorUnavailable(RuntimeError):
    """The d-vector backend is configured but its packages are not installed (message says what to install)."""


@lru_cache(maxsize=1)
def encoder():
    """The Resemblyzer voice encoder on the CPU (loaded once; its packaged weights). DvectorUnavailable when
    ``torch`` or ``resemblyzer`` cannot be imported."""
    import warnings
    missing = []
    for mod in ("torch", "resemblyzer"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")        # resemblyzer's webrtcvad imports the deprecated pkg_resources
                __import__(mod)
        except ImportError as e:
            missing.append(f"{mod} ({e})")
    if missing:
        raise DvectorUnavailable(
            "the d-vector speaker backend needs the packages resemblyzer and torch, missing: " + "; ".join(missing)
            + ". Install the 'voice' extra: .venv/bin/pip install -e '.[voice]'")
    from resemblyzer import VoiceEncoder
    return VoiceEncoder("cpu", verbose=False)


def embed(x: np.ndarray, fs_hz: int) -> np.ndarray | None:
    """The d-vector ``(256,)`` float32, unit norm, of a mono utterance ``x (N,)`` at ``fs_hz``; None when too little
    is left after Resemblyzer's preprocessing (volume normalisation, long silences trimmed) for one partial.

    Resemblyzer's own preprocessing (``preprocess_wav``) is used unchanged: the encoder was trained on its output.
    """
    enc = encoder()                                  # first: DvectorUnavailable, and the import's warnings muted
    from resemblyzer import preprocess_wav

    from agents.acoustic.speaker.features import mono_at
    y = mono_at(np.asarray(x, dtype=float), int(fs_hz), ENCODER_FS_HZ)
    y = np.where(np.isfinite(y), y, 0.0).astype(np.float32)
    if y.size < ENCODER_FS_HZ // 10 or not np.any(y):
        return None
    w = preprocess_wav(y, source_sr=ENCODER_FS_HZ)
    if w.size < ENCODER_FS_HZ // 10:
        return None
    return np.asarray(enc.embed_utterance(w), dtype=np.float32)


def unit(v: np.ndarray) -> np.ndarray:
    """Rows of ``v (..., D)`` scaled to unit length."""
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def speaker_model(E: np.ndarray) -> np.ndarray:
    """A speaker's model ``(D,)``: the unit-length mean of its enrollment signals' embeddings ``E (n, D)``."""
    return unit(np.asarray(E, dtype=float).reshape(-1, E.shape[-1]).mean(axis=0))


def cosine_scores(models: np.ndarray, tests: np.ndarray) -> np.ndarray:
    """``(M, T)`` cosines of unit models ``(M, D)`` with unit test embeddings ``(T, D)``."""
    return np.asarray(models, dtype=float) @ np.asarray(tests, dtype=float).T


@dataclass
class CohortEmbeddings:
    """One embedding per signal of a GMM-UBM cohort (:class:`agents.acoustic.speaker.cohort.Cohort`): ``E (K, D)``,
    with the cohort's ``speaker (K,)``, ``clean (K,)`` and voice ``names``."""
    E: np.ndarray
    speaker: np.ndarray
    clean: np.ndarray
    names: list[str]
    path: str = ""

    def voice_models(self, mask: np.ndarray | None = None) -> np.ndarray:
        """``(L', D)`` one model per voice from all its signals (of ``mask``, default all), voices in name order;
        voices without a signal in ``mask`` left out."""
        mask = np.ones(len(self.speaker), bool) if mask is None else mask
        return np.stack([speaker_model(self.E[mask & (self.speaker == j)]) for j in range(len(self.names))
                         if np.any(mask & (self.speaker == j))])

    def check_aligned(self, coh) -> None:
        """ValueError unless these are the embeddings of the signals of cohort ``coh``."""
        if (list(self.names) != list(coh.names) or self.speaker.shape != coh.speaker.shape
                or not np.array_equal(self.speaker, coh.speaker) or not np.array_equal(self.clean, coh.clean)):
            raise ValueError(f"{self.path}: the d-vector cohort is not aligned with the cohort {coh.path} "
                             "(other voices or signals; rebuild it: python -m agents.acoustic.speaker.dvector)")

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.stem + ".tmp.npz")
        np.savez_compressed(tmp, format=np.array(FORMAT), version=np.array(VERSION), E=self.E.astype(np.float32),
                            speaker=self.speaker.astype(np.int16), clean=self.clean.astype(bool),
                            names=np.array(self.names))
        tmp.replace(path)


def load_cohort(path: str | Path | None = None) -> CohortEmbeddings:
    """The cohort embeddings at ``path`` (default: the shipped ones); ValueError naming the file and the reason."""
    path = Path(path) if path else DEFAULT_COHORT_EMBEDDINGS
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != FORMAT or int(z["version"]) != VERSION:
                raise ValueError(f"{path}: not a {FORMAT} version {VERSION} file")
            c = CohortEmbeddings(z["E"].astype(float), z["speaker"].astype(int), z["clean"].astype(bool),
                                 [str(s) for s in z["names"]], str(path))
    except FileNotFoundError:
        raise ValueError(f"{path}: d-vector cohort file missing") from None
    except ValueError:
        raise
    except Exception as e:  # noqa: BLE001 - any decoding problem is a corrupt file
        raise ValueError(f"{path}: unreadable d-vector cohort ({type(e).__name__}: {e})") from None
    K = c.E.shape[0]
    if (c.E.ndim != 2 or c.E.shape[1] != EMBEDDING_DIM or c.speaker.shape != (K,) or c.clean.shape != (K,)
            or not np.all(np.isfinite(c.E)) or c.speaker.max(initial=-1) >= len(c.names)):
        raise ValueError(f"{path}: d-vector cohort arrays have inconsistent shapes or invalid values")
    return c


def build_cohort(voices: dict[str, list[tuple[np.ndarray, int]]], seed: int = 0, acfg=None, fcfg=None,
                 progress=None) -> CohortEmbeddings:
    """Embeddings of the signals that :func:`agents.acoustic.speaker.cohort.build` (same ``voices``, ``seed``,
    settings) makes its cohort of: the same room copies, kept by the same rule, in the same order."""
    from agents.acoustic.speaker import cohort as cohort_mod
    E, spk, clean = [], [], []
    for j, k, y, _X in cohort_mod.signals(voices, seed, acfg, fcfg, progress):
        e = embed(y, ENCODER_FS_HZ)
        E.append(np.zeros(EMBEDDING_DIM) if e is None else e)
        spk.append(j)
        clean.append(k == 0)
    return CohortEmbeddings(np.array(E, dtype=float), np.array(spk), np.array(clean), sorted(voices))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m agents.acoustic.speaker.dvector",
                                 description="Build the d-vector embeddings of a speaker cohort's signals.")
    ap.add_argument("out", help="output .npz")
    ap.add_argument("cohort", help="the GMM-UBM cohort file built from the same inputs (checked: same signals)")
    ap.add_argument("inputs", nargs="+", help="audio files (one voice each) or directories (one voice each)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    from agents.acoustic.speaker import cohort as cohort_mod

    def progress(done, total, what):
        print(f"\r  {what}: {done}/{total}", end="\n" if done == total else "", file=sys.stderr, flush=True)
    c = build_cohort(cohort_mod._voices_from(a.inputs), a.seed, progress=progress)
    c.check_aligned(cohort_mod.load(a.cohort))
    c.save(a.out)
    print(f"{a.out}: {len(c.names)} voices, {c.E.shape[0]} embeddings of {c.E.shape[1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
