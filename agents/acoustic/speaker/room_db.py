"""Speaker database of the GMM-UBM method (``method: gmm-ubm``): speaker id that holds in a room (issue 21).

Enrollment: each acquisition and ``AugmentConfig.n_copies`` (8) copies of it through simulated rooms (RT60
0.2-0.8 s, 1-4 m) with white noise (5-30 dB) (:mod:`agents.acoustic.speaker.augment`) -> features on the
frames the WebRTC VAD calls speech (:func:`agents.acoustic.speaker.features.room_features`) -> Baum-Welch
statistics against the cohort's UBM (:mod:`agents.acoustic.speaker.ubm`). A speaker's model is the UBM with
MAP-adapted means from all its statistics (computed at load; only statistics are stored).

Identification of an utterance: its statistics, the linear-scoring log-likelihood ratio against every model,
normalised against the cohort (``UBMSpeakerConfig.score_norm``): Z-norm (the model against the cohort's room
copies, the default) or S-norm (its mean with the T-norm, the utterance against the cohort's voices). Z-norm
because the T-norm half hurt in rooms: on the room draws of seed 1 of bench_real_speech.py (5 conditions, RT60
0.3-0.6 s, 10-20 dB, 8 enrollment copies) the enrolled voices rejected at 5 % of the strangers accepted were
8.8 % (mean; worst condition 16 %) with Z-norm, 11.4 % (20 %) with S-norm, 24.6 % (43 %) with T-norm alone.
Best speaker = the highest normalised score; ``unknown`` below the threshold;
``too little speech`` (``Identification.status``) when the VAD finds less than ``min_speech_s`` of speech.

Calibration (once per enrollment batch, :func:`calibrate`), on reverberant trials only:

* genuine: each enrolled acquisition's room copies against its speaker's model trained WITHOUT that
  acquisition (leave one acquisition out), in the full system (the cohort's UBM and normalisation);
* impostor: strangers to the scoring system, as an intruder is to the full system. The cohort file holds two
  calibration halves (:class:`agents.acoustic.speaker.cohort.CalibrationHalf`); half ``k`` is a system of its
  own: a UBM trained on the voices of half ``k`` only, the enrolled speakers' models MAP-adapted from it (their
  statistics against it are computed at enrollment and stored), the Z-norm on the room copies of half ``k``
  and the T-norm on its voices' models. The room copies of the OTHER half's voices, which that system has
  never seen, are its impostor trials; the open-set score of a trial is the best enrolled model's;
* threshold: the operating point of the two targets, :func:`agents.acoustic.speaker.decision.balanced_threshold`:
  ``t`` minimising ``max(FR(t) / false_reject_target, FA(t) / false_accept_target)`` over the genuine trials and
  the impostor trials of both halves (``UBMSpeakerConfig``: 0.10 and 0.05). The genuine trials' fraction
  rejected at ``t`` is stored and printed by ``dps speaker list``.

Why halves: scored against the full system, a cohort voice is in the UBM even when it is left out of the
normalisation, and its impostor scores ran lower than a real stranger's (cohort of 30 LibriSpeech voices, rooms
at 5-30 dB: impostor median 0.55-1.15, 90th percentile 1.3-1.9; 30 strangers never seen by the UBM, same rooms:
median 1.44, 90th percentile 2.7-3.0, tests/benchmarks/bench_real_speech.py): that threshold let 13 % of the
strangers in at RT60 0.6 s, 10 dB, against a target of 2 % (issue 21).

Why both targets (issue 21): a half system has half the cohort's voices in its UBM and normalisation and scores
its strangers higher than the full system scores a stranger (bench_real_speech.py, half cohorts of 30 voices, room
draws of seeds 1 and 2, RT60 0.3-0.6 s, 10-20 dB: calibration impostors' 95 % point 3.26-3.30, the strangers'
2.27-2.93), so the impostor quantile alone ran conservative: 0-1.7 % of the strangers accepted, 13-44 % of the
enrolled rejected. The genuine trials, the enrollment's own room copies, describe the enrolled voices in rooms
about as the test does (10 % point 2.9 against 2.5-3.1), so they pull the threshold down where the impostor
trials allow: with (0.10, 0.05) enrolled rejected 18.8 % mean (worst 31 %), strangers accepted 1.2 % (3.3 %) on
those draws (UBMSpeakerConfig.false_reject_target gives the other pairs tried); on seed 21, not tuned on
(``bench_real_speech.py --systems dps-ubm``, RT60 0.3-0.6 s, 10-20 dB): enrolled rejected 13-31 % (16-36 % with
the impostor quantile alone), strangers accepted 0-3.3 %, closed set 95-98 %, EER 1.8-10 %.
Open: at 10 dB the enrolled and stranger scores overlap (EER 6-12 %): even the threshold of each condition chosen
on its own test trials misses one of the floors (enrolled rejected <= 10 %, strangers accepted <= 5 %) at RT60
0.6 s, 10 dB on seed 2, and the best pair tried, (0.05, 0.10), passed 5 of the 10 conditions. Tried on seeds 1
and 2 without gain in separation: NAP on the mean supervectors (10 and 30 room directions), feature
warping (3 s), spectral subtraction (mel domain, over-subtraction 2), relevance 4-8, adaptive T-norm (top 5-20).

Backend ``dvector`` (``UBMSpeakerConfig.backend``, ``dps speaker enroll --method dvector``; the ``voice`` extra):
every score above, genuine, impostor and test alike, is fused (:func:`fuse`) with the S-normalised cosine of
Resemblyzer d-vectors (:mod:`agents.acoustic.speaker.dvector`) of the same signal: ``w d + (1 - w) g`` with
``dvector_weight`` w = 0.5 (not tuned: both scores are in units of the cohort's spread). Enrollment embeds each
room copy too (stored beside its statistics); the d-vector models are the mean embeddings; their S-norm uses the
shipped cohort's d-vectors (``cohort/librispeech57_dvectors.npz``, the same signals as the cohort, so each
calibration half is a d-vector scoring system too). Why both: on the room draws of seeds 1 and 2 of
bench_real_speech.py (RT60 0.3-0.6 s, 10-20 dB) the EER of the GMM-UBM alone was 1.8-11.8 %, of the d-vector
alone 1.8-13.2 % (S-norm; Z-norm 11.8-23.7 % on seed 1, raw cosines 8.2-21.8 %), of the fusion 0-5 %: the two err on
different trials. The d-vector alone at its own calibrated threshold rejected 19-25 % of the enrolled voices at
10 dB (floor 10 %; scratch runs, leave-one-voice-out impostors). A clip in which Resemblyzer's preprocessing
finds nothing to embed is ``too little speech``.

Layout of ``DIR``::

    meta.json           format, version, method "gmm-ubm", settings, cohort (file, sha256), threshold,
                        calibration, speakers: {name: {enrolled_utc, n_utterances, n_frames, sources}}
    stats/<name>.npz    N (utterances, copies, C) and F (utterances, copies, C, D), float32, against the full
                        UBM; N_half0, F_half0, N_half1, F_half1 the same against each calibration half's UBM;
                        E (utterances, copies, 256) float32 the d-vectors of the same signals (backend dvector)
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.acoustic.speaker import cohort as cohort_mod
from agents.acoustic.speaker import dvector as DV
from agents.acoustic.speaker import ubm as U
from agents.acoustic.speaker.augment import AugmentConfig, copies
from agents.acoustic.speaker.decision import UNKNOWN, Identification
from agents.acoustic.speaker.features import FeatureConfig, resample, room_features, snr_estimate_db
from agents.acoustic.speaker.vad import TOO_LITTLE_SPEECH, speech_seconds

DB_FORMAT = "dps-speaker-db"
DB_VERSION = 8          # 8: statistics against the cohort's calibration halves too; 7: the first GMM-UBM
                        # databases (meta "method": "gmm-ubm"); 6 and below: the HMM method
METHOD = "gmm-ubm"


class UBMSpeakerConfig(BaseModel):
    """Settings of a GMM-UBM speaker database; stored in its meta.json."""
    model_config = ConfigDict(extra="forbid")
    augment: AugmentConfig = Field(default_factory=AugmentConfig, description="room + noise copies at enrollment")
    vad_mode: int = Field(2, ge=0, le=3, description="WebRTC VAD aggressiveness (0-3)")
    min_speech_s: float = Field(1.0, gt=0, description="less speech than this is 'too little speech'")
    false_accept_target: float = Field(
        0.05, gt=0, lt=0.5, description="threshold: the fraction of the calibration's impostor trials accepted (cohort "
        "voices in rooms, scored by the calibration half that has not seen them) that counts as one unit of cost in "
        "decision.balanced_threshold (with false_reject_target). Those impostors score higher than a stranger to the "
        "full system (whose UBM and normalisation have twice the voices): on the room draws of seeds 1 and 2 of "
        "bench_real_speech.py their 95 % point was 3.3 against 2.3-2.9 for the strangers")
    false_reject_target: float | None = Field(
        0.10, gt=0, lt=0.5, description="threshold: the fraction of the calibration's genuine trials (room copies of "
        "each enrolled acquisition against its speaker's model without it) rejected that counts as one unit of cost; "
        "the threshold minimises max(FR / false_reject_target, FA / false_accept_target) over the calibration trials "
        "(decision.balanced_threshold); None: the impostor quantile 1 - false_accept_target alone. Seeds 1 and 2 of "
        "bench_real_speech.py (RT60 0.3-0.6 s, 10-20 dB, 10 condition draws), enrolled rejected / strangers accepted, "
        "mean (worst): (0.10, 0.05) 18.8 (31) / 1.2 (3.3) %; the impostor quantile at 0.05: 23.9 (44) / 0.8 (1.7) %; "
        "(0.05, 0.10) 9.2 (13) / 3.5 (6.7) % but it let the stranger 7190-90542-0000 of "
        "tests/speaker/test_real_speech.py in at 10 dB through a 0.4 s room (score 2.15, threshold 1.75 with the "
        "shipped cohort and two enrolled speakers; 2.27 with (0.10, 0.05))")
    min_utterances: int = Field(3, ge=2, description="enrollment needs at least this many acquisitions")
    score_norm: Literal["z", "s"] = Field(
        "z", description="score normalisation against the cohort: 'z' (each model against the cohort's room "
        "copies) or 's' (S-norm: the mean of that and the utterance against the cohort's voices)")
    backend: Literal["gmm-ubm", "dvector"] = Field(
        "gmm-ubm", description="'gmm-ubm': the GMM-UBM score alone; 'dvector': fused with the S-normalised cosine "
        "of Resemblyzer d-vectors (agents/acoustic/speaker/dvector.py, the 'voice' extra), "
        "dvector_weight * d-vector + (1 - dvector_weight) * GMM-UBM")
    dvector_weight: float = Field(
        0.5, ge=0.0, le=1.0, description="weight of the d-vector score in the fused score (backend 'dvector'); both "
        "scores are cohort-normalised (in units of the cohort's spread), 0.5 weighs them equally (not tuned)")

    @classmethod
    def for_backend(cls, backend: str = "gmm-ubm") -> UBMSpeakerConfig:
        """The default settings of ``backend``. 'dvector' sets the threshold's targets to (false_reject_target
        0.05, false_accept_target 0.10): its calibration impostors, scored by a half system, score higher than
        a stranger to the full system, more so than the GMM-UBM's, so the (0.10, 0.05) of the GMM-UBM ran
        conservative. On the room draws of seed 1 of bench_real_speech.py (RT60 0.3-0.6 s, 10-20 dB), enrolled
        rejected / strangers accepted, worst condition: (0.10, 0.05) 20 / 3.3 %, (0.05, 0.05) 14 / 5 %,
        (0.05, 0.10) 9 / 5 %; seed 2: 17 / 1.7 %, 10 / 1.7 %, 8 / 1.7 %."""
        if backend == "dvector":
            return cls(backend="dvector", false_reject_target=0.05, false_accept_target=0.10)
        return cls(backend=backend)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for b in iter(lambda: f.read(1 << 20), b""):
            h.update(b)
    return h.hexdigest()


def calibrate(coh: cohort_mod.Cohort, stats: dict[str, tuple[np.ndarray, np.ndarray]],
              half_stats: dict[str, list[tuple[np.ndarray, np.ndarray]]], false_accept_target: float,
              norm: str = "z", false_reject_target: float | None = None, dvec=None,
              embeddings: dict[str, np.ndarray] | None = None, dvector_weight: float = 0.5) -> dict:
    """Genuine and impostor trials on room copies and the threshold (module docstring).

    stats: ``{name: (N (U, K, C), F (U, K, C, D))}`` against the full UBM, copy 0 of each acquisition the clean
    one; half_stats: ``{name: [(N, F) against the UBM of calibration half 0, (N, F) of half 1]}``; norm: the
    score normalisation (:func:`agents.acoustic.speaker.ubm.normalise`); dvec: the cohort's d-vectors
    (:class:`agents.acoustic.speaker.dvector.CohortEmbeddings`) and embeddings ``{name: E (U, K, D)}`` (the same
    copies as ``stats``): the trials are scored with the fused score (:func:`fuse`), the d-vector half of each
    trial scored like its GMM-UBM half (leave one acquisition out; each calibration half's voices as the S-norm
    cohort of the other half's impostor trials). Returns
    ``{"threshold", "genuine", "impostor", "eer", "false_reject", "false_accept_target"}``.
    """
    r = coh.relevance
    names = sorted(stats)
    coh_off = coh.model_offsets()                                   # (L, C, D)
    rev = ~coh.clean
    Nz, Fz = coh.N[rev], coh.F[rev]
    genuine = []
    for n in names:
        N, F = stats[n]
        if N.shape[0] < 2 or N.shape[1] < 2:
            continue
        for i in range(N.shape[0]):
            others = np.arange(N.shape[0]) != i
            off = U.map_offsets(N[others].sum(axis=(0, 1)), F[others].sum(axis=(0, 1)), r)[None]
            Nt, Ft = N[i, 1:], F[i, 1:]
            g = U.normalise(norm, U.linear_scores(coh.ubm, off, Nt, Ft), U.linear_scores(coh.ubm, off, Nz, Fz),
                            U.linear_scores(coh.ubm, coh_off, Nt, Ft).T)[0]
            if dvec is not None:
                E = embeddings[n]
                m = DV.speaker_model(E[others])[None]
                g = fuse(g, dvector_scores(m, E[i, 1:], dvec, rev)[0], dvector_weight)
            genuine.append(g)
    genuine = np.concatenate(genuine) if genuine else np.zeros(0)
    impostor = []
    for k, h in enumerate(coh.halves):
        own = coh.voice_half[coh.speaker] == k                      # (K,) signals of the half's voices
        models = np.stack([U.map_offsets(half_stats[n][k][0].sum(axis=(0, 1)), half_stats[n][k][1].sum(axis=(0, 1)), r)
                           for n in names])
        t_models = coh.model_offsets(h.N, h.F)[coh.voice_half == k]
        test = ~own & rev                                           # the other half's room copies: strangers
        s = U.normalise(norm, U.linear_scores(h.ubm, models, h.N[test], h.F[test]),
                        U.linear_scores(h.ubm, models, h.N[own & rev], h.F[own & rev]),
                        U.linear_scores(h.ubm, t_models, h.N[test], h.F[test]).T)
        if dvec is not None:
            dm = np.stack([DV.speaker_model(embeddings[n]) for n in names])
            s = fuse(s, dvector_scores(dm, dvec.E[test], dvec, own & rev, own), dvector_weight)
        impostor.append(s.max(axis=0))
    impostor = np.concatenate(impostor) if impostor else np.zeros(0)
    from agents.acoustic.speaker.decision import balanced_threshold, eer
    if false_reject_target is not None and genuine.size and impostor.size:
        thr = balanced_threshold(genuine, impostor, false_reject_target, false_accept_target)
    else:
        thr = float(np.quantile(impostor, 1.0 - false_accept_target)) if impostor.size else 0.0
    return {"threshold": thr, "genuine": genuine, "impostor": impostor,
            "eer": eer(genuine, impostor)[0] if genuine.size and impostor.size else None,
            "false_reject": float(np.mean(genuine < thr)) if genuine.size else None,
            "false_accept_target": false_accept_target, "false_reject_target": false_reject_target}


def dvector_scores(models: np.ndarray, tests: np.ndarray, dvec, z_mask: np.ndarray,
                   t_voices: np.ndarray | None = None) -> np.ndarray:
    """S-normalised cosines ``(M, T)`` of d-vector models ``(M, D)`` with test embeddings ``(T, D)`` against the
    cohort ``dvec``: Z-norm over its signals ``z_mask`` (room copies), T-norm over the models of the voices with a
    signal in ``t_voices`` (a signal mask; default all) (:func:`agents.acoustic.speaker.ubm.snorm`)."""
    t_models = dvec.voice_models(t_voices)
    return U.snorm(DV.cosine_scores(models, tests), DV.cosine_scores(models, dvec.E[z_mask]),
                   DV.cosine_scores(tests, t_models))


def fuse(ubm_scores: np.ndarray, dvector_scores_: np.ndarray, weight: float) -> np.ndarray:
    """The fused score ``w * d-vector + (1 - w) * GMM-UBM`` of two cohort-normalised scores of the same trials."""
    return weight * np.asarray(dvector_scores_) + (1.0 - weight) * np.asarray(ubm_scores)


class RoomSpeakerDB:
    """A GMM-UBM speaker database directory. State: metadata, the cohort, the speakers' statistics and models."""

    def __init__(self, root: str | Path | None = None, cohort: str | Path | None = None,
                 cfg: UBMSpeakerConfig | None = None, progress=None, dvector_cohort: str | Path | None = None):
        """root: the directory (default ``$DPS_SPEAKER_DB`` or ``~/.local/share/dps/speakers``); cohort: the cohort
        file of a NEW database (default: the shipped one); cfg: settings of a NEW database; progress:
        ``f(done, total, what)``; dvector_cohort: the d-vector cohort file of a NEW database of backend
        'dvector' (default: the shipped one, aligned with the shipped cohort)."""
        self._new_dvec = str(dvector_cohort) if dvector_cohort else None
        self.dvec: DV.CohortEmbeddings | None = None
        self.embeddings: dict[str, np.ndarray] = {}
        from agents.acoustic.speaker.database import default_db_dir
        self.root = Path(root) if root is not None else default_db_dir()
        self.meta_path = self.root / "meta.json"
        self._new_cohort = str(cohort) if cohort else None
        self._new_cfg = cfg or UBMSpeakerConfig()
        self.progress = progress
        self.meta: dict = {}
        self.cohort: cohort_mod.Cohort | None = None
        self.stats: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.half_stats: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}

    # ------------------------------------------------------------------ state
    @property
    def cfg(self) -> UBMSpeakerConfig:
        return UBMSpeakerConfig.model_validate(self.meta["settings"]["ubm"])

    @property
    def feature_cfg(self) -> FeatureConfig:
        return FeatureConfig.model_validate(self.meta["settings"]["features"])

    @property
    def threshold(self) -> float:
        return float(self.meta.get("threshold", float("inf")))

    def names(self) -> list[str]:
        return sorted(self.meta.get("speakers", {}))

    def _error(self, msg: str):
        from agents.acoustic.speaker.database import SpeakerDBError
        return SpeakerDBError(msg)

    def _cohort_path(self) -> Path:
        p = self.meta["cohort"]["file"]
        return cohort_mod.DEFAULT_COHORT if p == "default" else Path(p)

    def load(self, require_speakers: bool = True) -> RoomSpeakerDB:
        """Read meta.json, the cohort and every speaker's statistics; SpeakerDBError naming the file."""
        if not self.meta_path.exists():
            if require_speakers:
                raise self._error(f"{self.root}: no speaker database here (run 'dps speaker enroll' first)")
            self._new_meta()
            return self
        try:
            self.meta = json.loads(self.meta_path.read_text())
        except (OSError, ValueError) as e:
            raise self._error(f"{self.meta_path}: corrupt metadata ({e})") from None
        if self.meta.get("format") != DB_FORMAT or self.meta.get("method") != METHOD:
            raise self._error(f"{self.meta_path}: not a {METHOD} speaker database")
        if self.meta.get("version") != DB_VERSION:
            raise self._error(f"{self.meta_path}: field 'version': {self.meta.get('version')}, this is version "
                              f"{DB_VERSION} (enroll the speakers again into a new database)")
        try:
            self.cfg, self.feature_cfg   # noqa: B018 - validation
        except Exception as e:  # noqa: BLE001
            raise self._error(f"{self.meta_path}: invalid settings ({e})") from None
        self._load_cohort()
        if self.cfg.backend == "dvector":
            self._load_dvec()
        if require_speakers and not self.names():
            raise self._error(f"{self.root}: the speaker database is empty (run 'dps speaker enroll')")
        loaded = {n: self._load_stats(n) for n in self.names()}
        self.stats = {n: v[0] for n, v in loaded.items()}
        self.half_stats = {n: v[1] for n, v in loaded.items()}
        self.embeddings = {n: v[2] for n, v in loaded.items() if v[2] is not None}
        self._prepare()
        return self

    def _new_meta(self) -> None:
        path = Path(self._new_cohort) if self._new_cohort else cohort_mod.DEFAULT_COHORT
        self.cohort = self._read_cohort(path)
        fcfg = FeatureConfig.model_validate(self.cohort.settings["features"])
        self.meta = {"format": DB_FORMAT, "version": DB_VERSION, "method": METHOD,
                     "settings": {"ubm": self._new_cfg.model_dump(), "features": fcfg.model_dump()},
                     "cohort": {"file": "default" if self._new_cohort is None else str(path.resolve()),
                                "sha256": _sha256(path), "voices": len(self.cohort.names)},
                     "threshold": float("inf"), "calibration": {}, "speakers": {}}
        self.stats, self.half_stats, self.embeddings = {}, {}, {}
        if self._new_cfg.backend == "dvector":
            dpath = Path(self._new_dvec) if self._new_dvec else DV.DEFAULT_COHORT_EMBEDDINGS
            self.meta["dvector_cohort"] = {"file": "default" if self._new_dvec is None else str(dpath.resolve()),
                                           "sha256": _sha256(dpath) if dpath.exists() else None}
            self._load_dvec()

    def _load_dvec(self) -> None:
        """The d-vector cohort named in meta.json, checked against its sha256 and aligned with the cohort."""
        try:
            DV.encoder()                         # the packages are there (DvectorUnavailable says what to install)
        except DV.DvectorUnavailable as e:
            raise self._error(f"{self.root}: backend 'dvector': {e}") from None
        m = self.meta.get("dvector_cohort") or {}
        path = DV.DEFAULT_COHORT_EMBEDDINGS if m.get("file") in (None, "default") else Path(m["file"])
        if not path.exists():
            raise self._error(f"{self.meta_path}: field 'dvector_cohort.file': {path} missing")
        if m.get("sha256") and _sha256(path) != m["sha256"]:
            raise self._error(f"{self.meta_path}: field 'dvector_cohort.sha256': {path} is not the d-vector cohort "
                              "this database was enrolled with (re-enroll the speakers)")
        try:
            self.dvec = DV.load_cohort(path)
            self.dvec.check_aligned(self.cohort)
        except ValueError as e:
            raise self._error(str(e)) from None

    def _read_cohort(self, path: Path) -> cohort_mod.Cohort:
        try:
            return cohort_mod.load(path)
        except cohort_mod.CohortError as e:
            raise self._error(str(e)) from None

    def _load_cohort(self) -> None:
        path = self._cohort_path()
        if not path.exists():
            raise self._error(f"{self.meta_path}: field 'cohort.file': {path} missing")
        if _sha256(path) != self.meta["cohort"].get("sha256"):
            raise self._error(f"{self.meta_path}: field 'cohort.sha256': {path} is not the cohort this database "
                              "was enrolled with (re-enroll the speakers)")
        self.cohort = self._read_cohort(path)

    def _load_stats(self, name: str):
        """``((N, F) against the full UBM, [(N, F) against each calibration half's UBM], E (U, K, D) or None)``."""
        path = self.root / "stats" / f"{name}.npz"
        try:
            with np.load(path, allow_pickle=False) as z:
                out = [(z[f"N{p}"].astype(float), z[f"F{p}"].astype(float)) for p in ("", "_half0", "_half1")]
                E = z["E"].astype(float) if "E" in z.files else None
        except FileNotFoundError:
            raise self._error(f"{path}: statistics file missing") from None
        except Exception as e:  # noqa: BLE001
            raise self._error(f"{path}: unreadable statistics ({type(e).__name__}: {e})") from None
        for (N, F), ubm in zip(out, [self.cohort.ubm] + [h.ubm for h in self.cohort.halves], strict=True):
            C, D = ubm.means.shape
            if (N.ndim != 3 or N.shape[2] != C or N.shape != out[0][0].shape[:2] + (C,) or F.shape != (*N.shape, D)
                    or not np.all(np.isfinite(F))):
                raise self._error(f"{path}: statistics have inconsistent shapes or invalid values")
        if self.cfg.backend == "dvector" and (E is None or E.shape != (*out[0][0].shape[:2], DV.EMBEDDING_DIM)
                                              or not np.all(np.isfinite(E))):
            raise self._error(f"{path}: d-vectors missing or of the wrong shape (re-enroll {name!r})")
        return out[0], out[1:], E

    def _prepare(self) -> None:
        """Models, their Z-norm moments and the cohort models from the loaded statistics."""
        c, r = self.cohort, self.cohort.relevance
        names = self.names()
        self.coh_offsets = c.model_offsets()
        if names:
            self.offsets = np.stack([U.map_offsets(self.stats[n][0].sum(axis=(0, 1)),
                                                   self.stats[n][1].sum(axis=(0, 1)), r) for n in names])
            rev = ~c.clean
            self.z_scores = U.linear_scores(c.ubm, self.offsets, c.N[rev], c.F[rev])
        else:
            self.offsets = np.zeros((0, *c.ubm.means.shape))
            self.z_scores = np.zeros((0, 1))
        if self.dvec is not None and names:
            self.dvec_models = np.stack([DV.speaker_model(self.embeddings[n]) for n in names])

    # ------------------------------------------------------------------ actions
    def enroll(self, name: str, signals: list[tuple[np.ndarray, int]], sources: list[str] | None = None) -> dict:
        return self.enroll_many({name: (signals, sources)})[name]

    def enroll_many(self, speakers: dict[str, tuple[list[tuple[np.ndarray, int]], list[str] | None]]) -> dict:
        """Enroll several speakers ``{name: (signals, sources)}`` and calibrate once; ``{name: metadata}``.
        Nothing is written if any input is invalid (ValueError naming the speaker and the utterance)."""
        from agents.acoustic.speaker.database import NAME_RE
        for name in speakers:
            if not NAME_RE.match(name or "") or name == UNKNOWN or name.startswith("_"):
                raise ValueError(f"speaker name {name!r} invalid: use letters, digits, '_', '-', '.' "
                                 f"(not 'unknown', not starting with '_')")
        self.root.mkdir(parents=True, exist_ok=True)
        self.load(require_speakers=False)
        cfg, fcfg = self.cfg, self.feature_cfg
        use_dvec = cfg.backend == "dvector"
        total = sum(len(s) for s, _ in speakers.values())
        done = 0
        new = {}
        for name, (signals, sources) in speakers.items():
            if len(signals) < cfg.min_utterances:
                raise ValueError(f"enrollment of {name!r} needs at least {cfg.min_utterances} utterances, "
                                 f"got {len(signals)}")
            Ns, Fs, Es, n_frames = [], [], [], 0
            for k, (x, fs) in enumerate(signals):
                src = sources[k] if sources else f"#{k}"
                x = np.asarray(x, dtype=float)
                x = resample(x.mean(axis=1) if x.ndim == 2 else x, fs, fcfg.fs_hz)
                ys = copies(x, cfg.augment, f"{name}/{k}", fcfg.fs_hz)
                feats = [room_features(y, fcfg.fs_hz, fcfg, cfg.vad_mode) for y in ys]
                if speech_seconds(feats[0].shape[0], fcfg.hop_s) < cfg.min_speech_s:
                    raise ValueError(f"enrollment utterance {src} of {name!r}: {TOO_LITTLE_SPEECH} "
                                     f"({feats[0].shape[0]} speech frames, need {cfg.min_speech_s:g} s)")
                # against the full UBM (the models) and each calibration half's (the threshold, calibrate())
                ubms = [self.cohort.ubm] + [h.ubm for h in self.cohort.halves]
                st = [[U.bw_stats(ubm, X) for X in feats] for ubm in ubms]
                if use_dvec:
                    es = [DV.embed(y, fcfg.fs_hz) for y in ys]
                    if any(e is None for e in es):
                        raise ValueError(f"enrollment utterance {src} of {name!r}: {TOO_LITTLE_SPEECH} for the "
                                         "d-vector encoder")
                    Es.append(np.stack(es))
                Ns.append([np.stack([s[0] for s in sys_]) for sys_ in st])
                Fs.append([np.stack([s[1] for s in sys_]) for sys_ in st])
                n_frames += feats[0].shape[0]
                done += 1
                if self.progress:
                    self.progress(done, total, "enrollment utterances (with room copies)")
            per = [(np.stack([a[p] for a in Ns]), np.stack([b[p] for b in Fs])) for p in range(len(Ns[0]))]
            new[name] = (per, n_frames, list(sources or []), np.stack(Es) if use_dvec else None)
        for name, (per, n_frames, sources, E) in new.items():
            self.stats[name], self.half_stats[name] = per[0], per[1:]
            if E is not None:
                self.embeddings[name] = E
            N = per[0][0]
            self.meta["speakers"][name] = {"enrolled_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                                           "n_utterances": int(N.shape[0]), "n_frames": int(n_frames),
                                           "sources": sources}
        self._write(list(new), [])
        return {n: self.meta["speakers"][n] for n in new}

    def _write(self, changed: list[str], removed: list[str]) -> None:
        """Recalibrate and write the changed speakers' statistics and meta.json (atomically per file)."""
        if self.progress:
            self.progress(0, 1, "calibration")
        if self.names():
            c = calibrate(self.cohort, {n: self.stats[n] for n in self.names()},
                          {n: self.half_stats[n] for n in self.names()}, self.cfg.false_accept_target,
                          self.cfg.score_norm, self.cfg.false_reject_target, self.dvec,
                          {n: self.embeddings[n] for n in self.names()} if self.dvec is not None else None,
                          self.cfg.dvector_weight)
            self.meta["threshold"] = c["threshold"]
            self.meta["calibration"] = {
                "genuine": [round(float(v), 3) for v in c["genuine"]],
                "impostor": [round(float(v), 3) for v in c["impostor"]],
                "eer": c["eer"], "false_reject": c["false_reject"],
                "false_accept_target": c["false_accept_target"], "false_reject_target": c["false_reject_target"],
                "method": f"{self.cfg.score_norm.upper()}-normalised linear-scoring llr; genuine: room copies of each acquisition against its "
                          "speaker's model without it; impostor: in each calibration half of the cohort (its own "
                          "UBM and normalisation), the room copies of the other half's voices against every "
                          "enrolled model; threshold: decision.balanced_threshold of false_reject_target and "
                          "false_accept_target (the impostor quantile 1 - false_accept_target without a "
                          "false_reject_target)" + ("; each score fused with the S-normalised d-vector cosine "
                                                    f"(weight {self.cfg.dvector_weight:g})"
                                                    if self.cfg.backend == "dvector" else "")}
        else:
            self.meta["threshold"], self.meta["calibration"] = float("inf"), {}
        if self.progress:
            self.progress(1, 1, "calibration")
        (self.root / "stats").mkdir(parents=True, exist_ok=True)
        for n in changed:
            arrays = {}
            for p, (N, F) in zip(("", "_half0", "_half1"), [self.stats[n], *self.half_stats[n]], strict=True):
                arrays |= {f"N{p}": N.astype(np.float32), f"F{p}": F.astype(np.float32)}
            if n in self.embeddings:
                arrays["E"] = self.embeddings[n].astype(np.float32)
            tmp = self.root / "stats" / f"{n}.tmp.npz"
            np.savez(tmp, **arrays)
            tmp.replace(self.root / "stats" / f"{n}.npz")
        for n in removed:
            (self.root / "stats" / f"{n}.npz").unlink(missing_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.root, prefix=".meta", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(self.meta, f, indent=2, allow_nan=True)
        os.replace(tmp, self.meta_path)
        self._prepare()

    def recalibrate(self) -> float:
        self.load()
        self._write([], [])
        return self.threshold

    def remove(self, name: str) -> None:
        self.load(require_speakers=False)
        if name not in self.meta["speakers"]:
            raise self._error(f"{self.root}: no speaker named {name!r} (have: {', '.join(self.names()) or 'none'})")
        del self.meta["speakers"][name]
        self.stats.pop(name, None)
        self.half_stats.pop(name, None)
        self.embeddings.pop(name, None)
        self._write([], [name])

    def identify(self, x: np.ndarray, fs_hz: int, threshold: float | None = None) -> Identification:
        """Identify a mono utterance (module docstring): a speaker's name, ``unknown``, or ``too little speech``
        (``status``) when the VAD finds less than ``min_speech_s`` of speech."""
        if self.cohort is None:
            self.load()
        if not self.names():
            raise self._error(f"{self.root}: the speaker database is empty (run 'dps speaker enroll')")
        fcfg, cfg = self.feature_cfg, self.cfg
        x = np.asarray(x, dtype=float)
        X = room_features(x, fs_hz, fcfg, cfg.vad_mode)
        thr = self.threshold if threshold is None else float(threshold)
        snr = snr_estimate_db(x, fs_hz)
        snr = None if not np.isfinite(snr) else snr
        if speech_seconds(X.shape[0], fcfg.hop_s) < cfg.min_speech_s:
            return Identification(TOO_LITTLE_SPEECH, None, float("nan"), thr, {}, int(X.shape[0]), {}, snr,
                                  status=TOO_LITTLE_SPEECH)
        c = self.cohort
        N, F = U.bw_stats(c.ubm, X)
        raw = U.linear_scores(c.ubm, self.offsets, N[None], F[None])
        s = U.normalise(cfg.score_norm, raw, self.z_scores,
                        U.linear_scores(c.ubm, self.coh_offsets, N[None], F[None]).T)[:, 0]
        names = self.names()
        if self.dvec is not None:
            e = DV.embed(x, fs_hz)
            if e is None:
                return Identification(TOO_LITTLE_SPEECH, None, float("nan"), thr, {}, int(X.shape[0]), {}, snr,
                                      status=TOO_LITTLE_SPEECH)
            s = fuse(s, dvector_scores(self.dvec_models, e[None], self.dvec, ~self.dvec.clean)[:, 0],
                     cfg.dvector_weight)
        k = int(np.argmax(s))
        return Identification(names[k] if s[k] >= thr else UNKNOWN, names[k], float(s[k]), thr,
                              {n: float(v) for n, v in zip(names, s)}, int(X.shape[0]),
                              {n: float(v) for n, v in zip(names, raw[:, 0])}, snr)

    def destroy(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)


def is_room_db(root: str | Path) -> bool:
    """True when ``root/meta.json`` is a GMM-UBM database."""
    try:
        return json.loads((Path(root) / "meta.json").read_text()).get("method") == METHOD
    except (OSError, ValueError, AttributeError):
        return False


def open_db(root: str | Path | None = None, **kwargs):
    """The speaker database at ``root`` (default ``$DPS_SPEAKER_DB`` or ``~/.local/share/dps/speakers``) with the
    class of its method: :class:`RoomSpeakerDB` for a GMM-UBM database, else the HMM ``SpeakerDB`` (also for a
    missing directory, whose errors name it). Both have ``load``, ``names``, ``identify``, ``threshold``."""
    from agents.acoustic.speaker.database import SpeakerDB, default_db_dir
    root = Path(root) if root is not None else default_db_dir()
    if is_room_db(root):
        return RoomSpeakerDB(root, progress=kwargs.get("progress"))
    return SpeakerDB(root, **kwargs)
