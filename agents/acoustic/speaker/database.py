"""Speaker database directory: enrolled HMMs, their enrollment features and metadata (002 sec. 4.3).

Layout of ``DIR`` (default ``$DPS_SPEAKER_DB`` or ``~/.local/share/dps/speakers``)::

    meta.json               format, version, feature + model settings, threshold, calibration,
                            speakers: {name: {enrolled_utc, n_utterances, n_frames, sources}}
    models/<name>.npz       GMM-HMM parameters (startprob, transmat, weights, means, covars)
    models/_background.npz  background model (two or more speakers)
    folds/<name>.npz        the speaker's cross-validation fold models (f<k>_<array>): identification
                            averages the scores of the fold systems (agents/acoustic/speaker/decision.py)
    folds/_background.npz   the background of each fold (two or more speakers)
    features/<name>.npz     enrollment features (u<i>_c<j>: utterance i, copy j) and the SNR estimate of
                            each copy (snr_db, (utterances, copies)), for recalibration

Models are stored as arrays, never pickles. Any missing or unreadable piece raises
:class:`SpeakerDBError` naming the file and the reason.
"""

from __future__ import annotations

import functools
import json
import os
import re
import shutil
import tempfile
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from agents.acoustic.speaker import decision
from agents.acoustic.speaker import models as speaker_models
from agents.acoustic.speaker.features import FeatureConfig, features, snr_estimate_db

DB_FORMAT = "dps-speaker-db"
DB_VERSION = 6   # 2: cross-validated calibration over half-acquisitions; 3: stored fold models
                 # (text-independent impostor trials), 32 mixtures; 4: folds over whole acquisitions;
                 # 5: identification by the fold systems, SNR-dependent threshold (copy SNR estimates);
                 # 6: median-smoothed pitch track, threshold at a target false-reject rate
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
BACKGROUND = "_background"


def _pydantic_msg(e: Exception) -> str:
    """One line per pydantic error: ``field: reason``."""
    errs = getattr(e, "errors", None)
    if callable(errs):
        return "; ".join(f"{'.'.join(map(str, d.get('loc', ())))}: {d.get('msg')}" for d in errs())
    return str(e)


class SpeakerDBError(Exception):
    """The speaker database is missing, empty or corrupt (message names the file)."""


def default_db_dir() -> Path:
    env = os.environ.get("DPS_SPEAKER_DB")
    return Path(env) if env else Path.home() / ".local" / "share" / "dps" / "speakers"


_HMM_ARRAYS = ("startprob", "transmat", "weights", "means", "covars")


def _save_hmm(path: Path, m) -> None:
    _save_hmms(path, [m], prefix=False)


def _save_hmms(path: Path, models: list, prefix: bool = True) -> None:
    """Parameters of ``models`` in one npz (keys ``f<k>_<array>``, or bare names for one model)."""
    tmp = path.with_name(path.stem + ".tmp.npz")
    arrays = {(f"f{k}_{a}" if prefix else a): getattr(m, a + "_") for k, m in enumerate(models) for a in _HMM_ARRAYS}
    np.savez(tmp, **arrays)
    tmp.replace(path)


def _load_hmm(path: Path, prefix: str = ""):
    try:
        with np.load(path, allow_pickle=False) as z:
            p = {k: np.asarray(z[prefix + k], dtype=float) for k in _HMM_ARRAYS}
    except FileNotFoundError:
        raise SpeakerDBError(f"{path}: model file missing") from None
    except Exception as e:  # noqa: BLE001 - any decoding problem is a corrupt file
        raise SpeakerDBError(f"{path}: unreadable model ({type(e).__name__}: {e})") from None
    return _hmm_from_arrays(path, p)


def _load_folds(path: Path, n: int) -> list:
    """The ``n`` fold models stored by :func:`_save_hmms`."""
    return [_load_hmm(path, f"f{k}_") for k in range(n)]


def _hmm_from_arrays(path: Path, p: dict):
    from hmmlearn.hmm import GMMHMM
    S, K, D = p["means"].shape if p["means"].ndim == 3 else (0, 0, 0)
    ok = (S > 0 and p["startprob"].shape == (S,) and p["transmat"].shape == (S, S)
          and p["weights"].shape == (S, K) and p["covars"].shape == (S, K, D)
          and all(np.isfinite(v).all() for v in p.values()) and np.all(p["covars"] > 0))
    if not ok:
        raise SpeakerDBError(f"{path}: model arrays have inconsistent shapes or invalid values")
    m = GMMHMM(n_components=S, n_mix=K, covariance_type="diag")
    m.startprob_, m.transmat_, m.weights_, m.means_, m.covars_ = (
        p["startprob"], p["transmat"], p["weights"], p["means"], p["covars"])
    m.n_features = D
    return m


def usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:      # not on Linux
        return os.cpu_count() or 1


def _train_speaker_models(utt_sets: list[list[speaker_models.Utterance]], cfg: speaker_models.ModelConfig,
                          workers: int | None, progress=None) -> list:
    """``[speaker_models.speaker_model(u, cfg) for u in utt_sets]``, in a pool of ``workers`` processes (spawned:
    the training is deterministic, so the models do not depend on the number of workers)."""
    total = len(utt_sets)
    if total == 0:
        return []
    n = max(1, min(workers or usable_cpus(), total))

    def report(done):
        if progress is not None:
            progress(done, total, "training speaker models")
    report(0)
    if n == 1:
        out = []
        for u in utt_sets:
            out.append(speaker_models.speaker_model(u, cfg))
            report(len(out))
        return out
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    out = []
    with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn")) as pool:
        for p in pool.map(functools.partial(_speaker_model_arrays, cfg=cfg), utt_sets):
            out.append(_hmm_from_arrays(Path("<trained model>"), p))
            report(len(out))
    return out


def _speaker_model_arrays(utts: list[speaker_models.Utterance], cfg: speaker_models.ModelConfig) -> dict:
    """Worker of :func:`_train_speaker_models`: the model's parameter arrays (the model class is local to
    agents.acoustic.speaker.models and does not pickle)."""
    m = speaker_models.speaker_model(utts, cfg)
    return {a: getattr(m, a + "_") for a in _HMM_ARRAYS}


class SpeakerDB:
    """A speaker database directory. State: metadata, models and features loaded from ``root``."""

    def __init__(self, root: str | Path | None = None, model_cfg: speaker_models.ModelConfig | None = None,
                 feature_cfg: FeatureConfig | None = None, workers: int | None = None, progress=None):
        """root: the directory; model_cfg / feature_cfg: settings of a NEW database (an existing
        database keeps the settings stored in its meta.json); workers: processes that train the speaker
        HMMs at enrollment (default: the CPUs this process may use; the models are the same for any
        number); progress: ``f(done, total, what)`` called as models are trained."""
        self.root = Path(root) if root is not None else default_db_dir()
        self.workers = workers
        self.progress = progress
        self._new_model_cfg = model_cfg or speaker_models.ModelConfig()
        self._new_feature_cfg = feature_cfg or FeatureConfig()
        self.meta: dict = {}
        self.models: dict = {}
        self.folds: dict = {}          # name -> fold models
        self.background = None
        self.fold_backgrounds: list = []
        self.systems: list = []        # decision.fold_systems: what identification scores with

    # ----------------------------------------------------------------------------- load / save
    @property
    def meta_path(self) -> Path:
        return self.root / "meta.json"

    def exists(self) -> bool:
        return self.meta_path.exists()

    def load(self, require_speakers: bool = True) -> SpeakerDB:
        """Read metadata and models. Raises SpeakerDBError if missing, empty or corrupt."""
        if not self.meta_path.exists():
            if require_speakers:
                raise SpeakerDBError(f"{self.root}: no speaker database here (no meta.json); "
                                     f"enroll a speaker first with 'dps speaker enroll NAME FILE...'")
            self.meta = self._new_meta()
            return self
        try:
            meta = json.loads(self.meta_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise SpeakerDBError(f"{self.meta_path}: corrupt metadata ({e})") from None
        if not isinstance(meta, dict) or meta.get("format") != DB_FORMAT:
            raise SpeakerDBError(f"{self.meta_path}: not a DPS speaker database (field 'format')")
        if meta.get("version") != DB_VERSION:
            raise SpeakerDBError(f"{self.meta_path}: unsupported version {meta.get('version')!r} "
                                 f"(field 'version', expected {DB_VERSION}); re-enroll the speakers into a new "
                                 f"database (other model and calibration settings)")
        try:
            FeatureConfig.model_validate(meta.get("features"))
            speaker_models.ModelConfig.model_validate(meta.get("model"))
        except Exception as e:  # noqa: BLE001
            raise SpeakerDBError(f"{self.meta_path}: invalid settings ({_pydantic_msg(e)})") from None
        if not isinstance(meta.get("speakers"), dict):
            raise SpeakerDBError(f"{self.meta_path}: field 'speakers' missing or not an object")
        if not isinstance(meta.get("threshold"), (int, float)):
            raise SpeakerDBError(f"{self.meta_path}: field 'threshold' missing or not a number")
        self.meta = meta
        if require_speakers and not meta["speakers"]:
            raise SpeakerDBError(f"{self.root}: speaker database is empty; enroll a speaker first")
        self.models = {n: _load_hmm(self.root / "models" / f"{n}.npz") for n in meta["speakers"]}
        self.folds = {n: self._load_folds(n) for n in meta["speakers"]}
        self.background = (_load_hmm(self.root / "models" / f"{BACKGROUND}.npz")
                           if len(self.models) >= 2 else None)
        F = max((len(f) for f in self.folds.values()), default=0)
        self.fold_backgrounds = (_load_folds(self.root / "folds" / f"{BACKGROUND}.npz", F)
                                 if len(self.models) >= 2 else [None] * F)
        self.systems = decision.fold_systems(self.models, self.folds, self.fold_backgrounds)
        return self

    def _new_meta(self) -> dict:
        return {"format": DB_FORMAT, "version": DB_VERSION, "features": self._new_feature_cfg.model_dump(),
                "model": self._new_model_cfg.model_dump(), "threshold": float("-inf"), "calibration": {},
                "speakers": {}}

    @property
    def feature_cfg(self) -> FeatureConfig:
        return FeatureConfig.model_validate(self.meta["features"])

    @property
    def model_cfg(self) -> speaker_models.ModelConfig:
        return speaker_models.ModelConfig.model_validate(self.meta["model"])

    @property
    def threshold(self) -> float:
        """The threshold of all calibration trials pooled (an utterance gets :meth:`threshold_at` its SNR)."""
        return float(self.meta["threshold"])

    def threshold_at(self, snr_db: float | None) -> float:
        return decision.threshold_at({**self.meta.get("calibration", {}), "threshold": self.threshold}, snr_db)

    def names(self) -> list[str]:
        return sorted(self.meta.get("speakers", {}))

    def _load_features(self, name: str) -> list[speaker_models.Utterance]:
        path = self.root / "features" / f"{name}.npz"
        try:
            with np.load(path, allow_pickle=False) as z:
                keys = sorted((k for k in z.files if k != "snr_db"),
                              key=lambda k: tuple(int(v) for v in re.findall(r"\d+", k)))
                utts: dict[int, list] = {}
                for k in keys:
                    i, _ = (int(v) for v in re.findall(r"\d+", k))
                    utts.setdefault(i, []).append(np.asarray(z[k], dtype=float))
                snr = np.asarray(z["snr_db"], dtype=float) if "snr_db" in z.files else None
        except FileNotFoundError:
            raise SpeakerDBError(f"{path}: enrollment features missing") from None
        except Exception as e:  # noqa: BLE001
            raise SpeakerDBError(f"{path}: unreadable features ({type(e).__name__}: {e})") from None
        if snr is not None and snr.shape != (len(utts), len(utts[min(utts)]) if utts else 0):
            raise SpeakerDBError(f"{path}: field 'snr_db' has shape {snr.shape}, expected (utterances, copies)")
        return [speaker_models.Utterance(utts[i], [] if snr is None else [float(v) for v in snr[k]])
                for k, i in enumerate(sorted(utts))]

    def _load_folds(self, name: str) -> list:
        n = self.meta["speakers"][name].get("n_folds")
        if not isinstance(n, int) or n < 1:
            raise SpeakerDBError(f"{self.meta_path}: field 'speakers.{name}.n_folds' missing or invalid")
        return _load_folds(self.root / "folds" / f"{name}.npz", n)

    def _write(self, new_feats: dict[str, list[speaker_models.Utterance]], removed: list[str]) -> None:
        """Retrain the background, recalibrate and write everything (atomically per file)."""
        names = sorted(self.meta["speakers"])
        cfg = self.model_cfg
        all_feats = {n: new_feats.get(n) or self._load_features(n) for n in names}
        # each new speaker: its full model and its n_utt fold models (decision.fold_models), all in one pool
        jobs = [(n, f) for n, utts in new_feats.items() for f in range(-1, len(utts))]
        trained = _train_speaker_models(
            [new_feats[n] if f < 0 else decision.fold_split(new_feats[n], f)[0] for n, f in jobs], cfg,
            self.workers, self.progress)
        for n in new_feats:
            mine = [m for (k, f), m in zip(jobs, trained) if k == n]
            self.models[n], self.folds[n] = mine[0], mine[1:]
            self.meta["speakers"][n]["n_folds"] = len(self.folds[n])
        for n in removed:
            self.models.pop(n, None)
            self.folds.pop(n, None)
        self.background, self.fold_backgrounds = None, []
        if names:
            folds = {n: self.folds.get(n) or self._load_folds(n) for n in names}
            c = decision.calibrate(all_feats, folds, cfg, {n: self.models[n] for n in names}, self.progress)
            self.background, self.fold_backgrounds = c.background, c.fold_backgrounds
            g, i = c.genuine, c.impostor
            self.meta["threshold"] = c.threshold
            self.meta["calibration"] = {
                "genuine": [round(float(v), 4) for v in g], "impostor": [round(float(v), 4) for v in i],
                "eer": decision.eer(g, i)[0] if g.size and i.size else None,
                "score": "llr_vs_background" if len(names) >= 2 else "frame_loglik",
                "trials": [[f, n, k] for f, n, k in c.trials],     # fold, speaker, copy of each trial
                "copy_snr_db": [round(v, 2) for v in c.copy_snr_db],
                "copy_thresholds": [round(v, 4) for v in c.copy_thresholds],
                "rule": ("false_reject_target" if len(names) >= cfg.text_independent_min_speakers
                         else "equal_error"),
                "method": "cross-validation over acquisitions (fold a: acquisition a of every speaker held "
                          "out, each half a trial; genuine trials scored by the fold speaker model, impostor "
                          "trials by the other speakers' " + ("fold models (text-independent)" if len(names) >=
                          cfg.text_independent_min_speakers else "full models (text-dependent, conservative)")
                          + " against the fold background; an impostor trial's rival is the one with the best "
                          f"mean frame llr without its lowest {cfg.trim_fraction:g} of the frames; identification "
                          "averages the scores of the fold systems; threshold: " + (
                              f"the {cfg.false_reject_target:g} quantile of the genuine trials, each copy's "
                              "median genuine score plus the quantile of the pooled genuine scores minus "
                              "their copy's median, interpolated at the utterance's SNR estimate)"
                              if len(names) >= cfg.text_independent_min_speakers else
                              "equal-error point of all trials)"),
            }
        else:
            self.meta["threshold"], self.meta["calibration"] = float("-inf"), {}
        self.systems = decision.fold_systems(self.models, self.folds, self.fold_backgrounds)
        (self.root / "models").mkdir(parents=True, exist_ok=True)
        (self.root / "features").mkdir(parents=True, exist_ok=True)
        (self.root / "folds").mkdir(parents=True, exist_ok=True)
        for n, utts in new_feats.items():
            tmp = self.root / "features" / f"{n}.tmp.npz"
            arrays = {f"u{i}_c{j}": c.astype(np.float32) for i, u in enumerate(utts) for j, c in enumerate(u.copies)}
            if all(len(u.snr_db) == len(u.copies) == len(utts[0].copies) for u in utts):
                arrays["snr_db"] = np.array([u.snr_db for u in utts], dtype=float)
            np.savez(tmp, **arrays)
            tmp.replace(self.root / "features" / f"{n}.npz")
            _save_hmm(self.root / "models" / f"{n}.npz", self.models[n])
            _save_hmms(self.root / "folds" / f"{n}.npz", self.folds[n])
        if self.background is not None:
            _save_hmm(self.root / "models" / f"{BACKGROUND}.npz", self.background)
            _save_hmms(self.root / "folds" / f"{BACKGROUND}.npz", self.fold_backgrounds)
        for n in removed:
            for p in (self.root / "models" / f"{n}.npz", self.root / "features" / f"{n}.npz",
                      self.root / "folds" / f"{n}.npz"):
                p.unlink(missing_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.root, prefix=".meta", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(self.meta, f, indent=2, allow_nan=True)
        os.replace(tmp, self.meta_path)

    # ------------------------------------------------------------------------------- actions
    def enroll(self, name: str, signals: list[tuple[np.ndarray, int]], sources: list[str] | None = None) -> dict:
        """Enroll (or re-enroll) ``name`` from acquisitions ``[(x (N,), fs_hz), ...]``; returns its metadata."""
        return self.enroll_many({name: (signals, sources)})[name]

    def enroll_many(self, speakers: dict[str, tuple[list[tuple[np.ndarray, int]], list[str] | None]]) -> dict:
        """Enroll several speakers ``{name: (signals, sources)}`` with one background training and one
        calibration (enrolling them one by one gives the same database, slower); returns
        ``{name: metadata}``. Nothing is written if any input is invalid."""
        for name in speakers:
            if not NAME_RE.match(name or "") or name == decision.UNKNOWN or name.startswith("_"):
                raise ValueError(f"speaker name {name!r} invalid: use letters, digits, '_', '-', '.' "
                                 f"(not 'unknown', not starting with '_')")
        self.root.mkdir(parents=True, exist_ok=True)
        self.load(require_speakers=False)
        cfg = self.model_cfg
        new = {}
        for name, (signals, sources) in speakers.items():
            if len(signals) < cfg.min_utterances:
                raise ValueError(f"enrollment of {name!r} needs at least {cfg.min_utterances} utterances "
                                 f"(the paper uses five), got {len(signals)}")
            utts = []
            for k, (x, fs) in enumerate(signals):
                src = sources[k] if sources else f"#{k}"
                try:
                    utts += speaker_models.enrollment_features([(x, fs)], self.feature_cfg, cfg, f"{name}/{k}")
                except ValueError as e:
                    raise ValueError(f"enrollment utterance {src}: {e}") from None
            new[name] = utts
        for name, utts in new.items():
            self.meta["speakers"][name] = {
                "enrolled_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                "n_utterances": len(utts), "n_frames": int(sum(u.copies[0].shape[0] for u in utts)),
                "sources": list(speakers[name][1] or []),
                "n_folds": None,
            }
        self._write(new, [])
        return {n: self.meta["speakers"][n] for n in new}

    def recalibrate(self) -> float:
        """Retrain the background and recompute the threshold from the stored features."""
        self.load()
        self._write({}, [])
        return self.threshold

    def remove(self, name: str) -> None:
        self.load(require_speakers=False)
        if name not in self.meta["speakers"]:
            raise SpeakerDBError(f"{self.root}: no speaker named {name!r} (have: {', '.join(self.names()) or 'none'})")
        del self.meta["speakers"][name]
        self._write({}, [name])
        if not self.meta["speakers"]:
            (self.root / "models" / f"{BACKGROUND}.npz").unlink(missing_ok=True)
            (self.root / "folds" / f"{BACKGROUND}.npz").unlink(missing_ok=True)

    def identify(self, x: np.ndarray, fs_hz: int, threshold: float | None = None) -> decision.Identification:
        """Identify a mono utterance; ``name`` is ``unknown`` below the calibrated threshold at the
        utterance's SNR estimate (:meth:`threshold_at`), or below ``threshold`` if given."""
        if not self.models:
            self.load()
        X = features(x, fs_hz, self.feature_cfg)
        snr = snr_estimate_db(x, fs_hz)
        thr = self.threshold_at(snr) if threshold is None else float(threshold)
        return decision.identify_features(self.systems, thr, X, self.model_cfg.trim_fraction, snr,
                                     ranking_models=(self.models, self.background))

    def destroy(self) -> None:
        """Delete the whole database directory (tests, tools)."""
        shutil.rmtree(self.root, ignore_errors=True)
