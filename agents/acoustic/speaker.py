"""HMM speaker identification with open-set rejection (002 sec. 4.3).

Each enrolled speaker is a GMM-HMM (hmmlearn ``GMMHMM``, diagonal covariances) trained on the MFCC
features (:mod:`agents.acoustic.speaker_features`) of five acquisitions, as in the paper. A background
model (one-state GMM-HMM, the "UBM") is trained on all enrolled speakers pooled.

The known/unknown decision on an utterance with features ``X (T, D)`` uses the models of the
calibration folds (below), not the full models: with ``F`` folds, system ``f`` is every speaker's
fold-``f`` model and the fold-``f`` background (:func:`fold_systems`), and:

* each frame's share of the log-likelihood of every speaker model and of the background,
  ``l_k(t) = log p(x_t | x_<t, lambda_k)`` (:func:`frame_logliks`, the forward algorithm);
* open-set score ``s_k``: the mean over frames of ``l_k(t) - l_ubm(t)`` (nats per frame, the
  log-likelihood ratio per frame), averaged over the ``F`` systems (:func:`ensemble_scores`);
* ranking score ``r_k``: the same mean without the ``ModelConfig.trim_fraction`` lowest frames of
  that speaker (:func:`trimmed_mean`), with the FULL models and background (all the enrollment data:
  the closed-set choice needs no calibration, and they rank better under an interfering talker,
  :func:`identify_features`): frames where an interfering talker masks the voice say nothing about
  who is speaking, and a few of them decided the plain mean (:func:`speaker_scores`);
* best speaker ``k* = argmax_k r_k`` (closed set); the voice is ``unknown`` when ``s_k*`` is below the
  threshold at the utterance's SNR estimate (open set, :func:`threshold_at`): the frames that fit ``k*``
  worst are the evidence against it and stay in that score. (Trimming the open-set score too let an
  unenrolled voice through in tests/robot/test_voice.py.)

The threshold is calibrated on the enrollment data alone (:func:`calibrate`) by cross-validation
over acquisitions: fold ``a`` holds out acquisition ``a`` of EVERY speaker, whole. Every speaker model
is retrained without it (:func:`fold_models`, once per speaker at enrollment, stored) and so is the
background (:func:`calibrate`, per fold: a background that has seen the held-out audio scores it too
well and makes the genuine llr pessimistic). Each half of the held-out acquisition (about one sentence,
2-3 s like a test utterance) is a trial: genuine against its speaker's fold model and the fold
background, for the clean copy and each noisy copy (the conditions the models are trained for);
impostor against the OTHER speakers' fold models and the same fold background.
No model of a trial has heard its acquisition, which was recorded at its own talker position and
distance: a test utterance comes from elsewhere too. (Folds over half-acquisitions, until session 6:
the other half of the same recording, same position and room response, was in the fold model, and
10 instead of 5 fold models per speaker took twice the enrollment time.)
Enrollment prompts are usually the same sentences for everybody (they are in the benchmark), and the
fold holds out the same sentence of every speaker, so no model of a trial has heard its text: the
trials are text-independent like a real test utterance. (Scoring impostors with the other speakers'
full models, which have heard that sentence, raised the best impostor score by 1.4-2.2 nats/frame on
average and put the threshold far too high: 17 % of enrolled voices rejected at 10 dB and 46 % at
0 dB, bench_speaker.py --held-out.) With few enrolled speakers the impostor trials fall back to the
other speakers' full models (``ModelConfig.text_independent_min_speakers``): two or three clearly
different enrolled voices stand in badly for the unknown ones, and the higher threshold of the
text-dependent trials is the safer error there.

Why identification scores with the fold systems: the threshold must describe the scores it is applied
to. A full model has one acquisition more than a fold model and, with 96 Gaussians on about 2000
speech frames, fits unseen speech better: on the test voices of bench_speaker.py it scored 1-2
nats/frame higher than the fold models, genuine and unknown voices alike, by an amount that varies
with the draw and that no held-out trial can measure. Until session 7 the full models were
thresholded; the calibration then needed a compensating bias (impostor trials against a background
trained without the impostor, which raises their llr by about 2 nats/frame, while an unknown voice,
heard by no background, scores like an impostor the background has heard) and the two did not cancel
on every draw (held-out seed 4: 89 % of the unknown voices rejected at 10 dB).

Threshold: the equal-error point of the trials of each copy (:func:`choose_threshold`; a quarter of
the gap above the best impostor when the two classes do not overlap), at the copy's median SNR
estimate (:func:`agents.acoustic.speaker_features.snr_estimate_db`), interpolated at the SNR estimate
of the utterance (:func:`threshold_at`): genuine and impostor scores both rise with the noise (every
model has the noisy copies; an impostor's frames drown in the noise all models share), so one
threshold for all copies is too high for a clean utterance and too low for a noisy one. Below
``text_independent_min_speakers`` speakers, one threshold over all copies (see :func:`calibrate`).
With a single enrolled speaker there is no background; the score is then ``s_k*`` itself and the
threshold comes from the genuine trials only (weaker rejection).

Enrollment copies each utterance with white noise at ``augment_snr_db`` (multi-condition training)
so that models trained on clean acquisitions still match noisier ones (the 5 dB copy is what keeps
the closed-set accuracy at 0 dB SNR with an interfering talker; the 0 dB copy took the held-out voice
set of bench_speaker.py from 97.9 to 99.0 % at 0 dB SNR without one).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.acoustic.speaker_features import FeatureConfig, features, snr_estimate_db

UNKNOWN = "unknown"
# Mixture count cap of a speaker model: at least this many distinct (clean-copy) frames per Gaussian
# and state. The noisy copies of an acquisition are the same frames again and do not count. Binds only
# for short enrollments (under ~1000 frames, 10 s of speech, at 32 mixtures and 3 states).
FRAMES_PER_GAUSSIAN = 10


class ModelConfig(BaseModel):
    """Speaker HMM settings; stored in the speaker database."""
    model_config = ConfigDict(extra="forbid")
    n_states: int = Field(3, ge=1, le=16, description="HMM states per speaker model")
    n_mix: int = Field(32, ge=1, le=64, description="Gaussian mixtures per state (32: the open-set equal "
                       "error rate at 10 dB is 2.4-4.2 %, against 4.2-6.6 % with 16, on three voice sets and "
                       "draws of bench_speaker.py; fewer when the enrollment is short, FRAMES_PER_GAUSSIAN)")
    n_iter: int = Field(10, ge=1, le=500, description="Baum-Welch iterations (speaker models, also those "
                        "of the calibration folds, trained from scratch)")
    ubm_mix: int = Field(32, ge=1, le=256, description="mixtures of the background model")
    ubm_iter: int = Field(40, ge=1, le=500, description="EM iterations of the background model")
    augment_snr_db: list[float] = Field(default_factory=lambda: [20.0, 10.0, 5.0, 0.0],
                                        description="extra noisy copies of each enrollment utterance (dB SNR)")
    min_utterances: int = Field(3, ge=1, description="enrollment needs at least this many utterances")
    text_independent_min_speakers: int = Field(
        6, ge=2, description="calibrate with text-independent impostor trials (other speakers' fold models) "
        "from this many enrolled speakers on; below, with the other speakers' full models (they heard the "
        "held-out sentence: impostor scores too high, a conservative threshold) and one equal-error threshold "
        "for every SNR; from it on, SNR-dependent thresholds at false_reject_target. A few enrolled voices that "
        "differ clearly stand in badly for unknown ones: with 3 the text-independent threshold accepted two "
        "unenrolled voices (tests/robot/test_voice.py); with 8 the thresholds at false_reject_target reject "
        "92-99 % of them at 0.5-4.2 % enrolled rejected (bench_speaker.py, 10 dB, the default set and "
        "held-out seeds 1-9); 6 lies between, not measured")
    trim_fraction: float = Field(
        0.3, ge=0.0, lt=1.0, description="the best speaker is the one whose per-frame log-likelihood ratio "
        "(speaker vs background), averaged without this fraction of its lowest frames (where another sound "
        "masks the voice), is highest; 0: the plain average. The known/unknown decision uses the plain "
        "average. 0.2: closed set with an interfering talker on the held-out draws of bench_speaker.py, "
        "seed 3 at 0 dB 96.9 -> 99.0 %, seed 2 at 5 dB 96.9 -> 99.0 %, seeds 1 and 4 99-100 % either way. "
        "0.3 with the smoothed pitch (FeatureConfig.pitch_smooth_frames): seed 3 at 0 dB 97.9 -> 99.0 % (peggy "
        "taken for judy), seeds 1, 2, 4, 6, 7 and 8 the same as with 0.2 at 0 and 5 dB")
    false_reject_target: float = Field(
        0.05, gt=0.0, lt=0.5, description="operating point of the known/unknown decision from "
        "text_independent_min_speakers enrolled speakers on: the fraction of the calibration's genuine trials "
        "(held-out enrollment acquisitions) that the threshold rejects, pooled over the noisy copies after "
        "each copy's median genuine score is subtracted (calibrate). 0.05 rejected 0.5-4.2 % of the enrolled "
        "voices and 92-96 % of the unknown ones at 10 dB on held-out seeds 1, 2, 4, 6 and 7 of "
        "bench_speaker.py (replayed scores), where the equal-error point of the enrolled voices' impostor "
        "trials rejected 86-96 % and 0-3 %: those impostors are other enrolled voices, whose scores say little "
        "about a stranger who resembles one of them, while the genuine trials' scores match the test "
        "utterances' (median 3.4-4.1 against 3.4-4.1 nats/frame at 10 dB)")
    seed: int = Field(0, description="random seed for training and augmentation")


@dataclass
class Utterance:
    """Features of one enrollment acquisition: ``copies[0]`` clean, then the noisy copies ``(T, D)``;
    ``snr_db[j]``: the SNR estimate of copy j's signal (:func:`speaker_features.snr_estimate_db`), or
    empty when unknown (then the threshold does not depend on the SNR)."""
    copies: list[np.ndarray]
    snr_db: list[float] = field(default_factory=list)


@dataclass
class Identification:
    """Result of :func:`identify`. ``score`` is the open-set score of the best speaker."""
    name: str                     # best speaker, or "unknown"
    best: str | None              # best speaker even when rejected
    score: float                  # nats per frame (llr, or per-frame log-likelihood without background)
    threshold: float
    scores: dict[str, float] = field(default_factory=dict)   # per-speaker open-set scores
    n_frames: int = 0
    ranking: dict[str, float] = field(default_factory=dict)  # per-speaker scores that chose ``best``
    snr_db: float | None = None   # the utterance's SNR estimate that chose ``threshold`` (None: not used)


def _gmmhmm_class():
    """hmmlearn's GMMHMM without its k-means initialisation (we set all parameters before fit)."""
    global _GMMHMM
    if _GMMHMM is None:
        from hmmlearn.hmm import GMMHMM

        class PresetGMMHMM(GMMHMM):
            def _init(self, X, lengths=None):
                super(GMMHMM, self)._init(X, lengths)   # BaseHMM: n_features, nothing to initialise
                self._init_covar_priors()
                self._fix_priors_shape()

            def _do_mstep(self, stats):
                super()._do_mstep(stats)
                # variance floor at every re-estimation (hmmlearn applies min_covar at initialisation
                # only; a Gaussian that captures a few identical frames would collapse to variance 0)
                self.covars_ = np.maximum(self.covars_, self.min_covar)

        _GMMHMM = PresetGMMHMM
    return _GMMHMM


_GMMHMM = None


def _quiet_fit(model, X, lengths):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(X, lengths)
    return model


def _kmeans(X: np.ndarray, k: int, rng: np.random.Generator, n_iter: int = 8) -> np.ndarray:
    """Plain Lloyd k-means ``(k, D)`` centres (k-means++ seeding) on at most 3000 frames."""
    if X.shape[0] > 3000:
        X = X[rng.choice(X.shape[0], 3000, replace=False)]
    C = [X[rng.integers(X.shape[0])]]
    d2 = np.sum((X - C[0]) ** 2, axis=1)
    for _ in range(1, k):
        C.append(X[rng.choice(X.shape[0], p=d2 / d2.sum()) if d2.sum() > 0 else rng.integers(X.shape[0])])
        d2 = np.minimum(d2, np.sum((X - C[-1]) ** 2, axis=1))
    C = np.array(C)
    for _ in range(n_iter):
        lab = np.argmin(((X[:, None, :] - C[None]) ** 2).sum(-1), axis=1)
        for j in range(k):
            if np.any(lab == j):
                C[j] = X[lab == j].mean(axis=0)
    return C


def train_hmm(seqs: list[np.ndarray], n_states: int, n_mix: int, n_iter: int, seed: int, init=None,
              n_distinct: int | None = None):
    """GMM-HMM (diagonal) trained by Baum-Welch on a list of ``(T_i, D)`` feature sequences.

    Mixtures per state: at most one per ``FRAMES_PER_GAUSSIAN`` distinct frames per state
    (``n_distinct``: frames that are not noisy copies of others, default all of them).

    Initialisation: ``init`` (a trained GMMHMM, warm start) or k-means centres of all frames split
    over the states in order of their first coefficient (c0 ~ loudness), uniform weights, global
    variances, ergodic transitions with self-loop 0.8.
    """
    GMMHMM = _gmmhmm_class()
    X = np.vstack(seqs)
    if init is not None:
        S, K = init.n_components, init.n_mix
    else:
        S = n_states
        n = X.shape[0] if n_distinct is None else n_distinct
        K = max(1, min(n_mix, n // (FRAMES_PER_GAUSSIAN * n_states)))   # few frames -> fewer mixtures
    m = GMMHMM(n_components=S, n_mix=K, covariance_type="diag", n_iter=n_iter, random_state=seed,
               min_covar=1e-3, init_params="")
    if init is not None:
        m.startprob_, m.transmat_ = init.startprob_.copy(), init.transmat_.copy()
        m.weights_, m.means_, m.covars_ = init.weights_.copy(), init.means_.copy(), init.covars_.copy()
    else:
        rng = np.random.default_rng(seed)
        C = _kmeans(X, S * K, rng)
        C = C[np.argsort(C[:, 0])]
        m.startprob_ = np.full(S, 1.0 / S)
        m.transmat_ = np.full((S, S), 0.2 / max(1, S - 1)) if S > 1 else np.ones((1, 1))
        if S > 1:
            np.fill_diagonal(m.transmat_, 0.8)
        m.weights_ = np.full((S, K), 1.0 / K)
        m.means_ = C.reshape(S, K, -1)
        m.covars_ = np.broadcast_to(np.maximum(X.var(axis=0), 1e-3), (S, K, X.shape[1])).copy()
    return _quiet_fit(m, X, [len(s) for s in seqs])


def speaker_model(utts: list[Utterance], cfg: ModelConfig):
    """The HMM of one speaker from its enrollment utterances (all copies)."""
    seqs = [c for u in utts for c in u.copies]
    return train_hmm(seqs, cfg.n_states, cfg.n_mix, cfg.n_iter, cfg.seed,
                     n_distinct=sum(u.copies[0].shape[0] for u in utts))


def background_model(all_utts: list[list[Utterance]], cfg: ModelConfig):
    """One-state GMM-HMM on the pooled enrollment data of several speakers (the UBM).

    A one-state HMM is a GMM, so it is fitted with scikit-learn's (vectorised) EM and wrapped as a
    GMMHMM with the same parameters.
    """
    from sklearn.mixture import GaussianMixture
    X = np.vstack([c for utts in all_utts for u in utts for c in u.copies])
    K = max(1, min(cfg.ubm_mix, X.shape[0] // 20))
    g = GaussianMixture(K, covariance_type="diag", max_iter=cfg.ubm_iter, reg_covar=1e-3,
                        random_state=cfg.seed, init_params="k-means++")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g.fit(X)
    m = _gmmhmm_class()(n_components=1, n_mix=K, covariance_type="diag", min_covar=1e-3, init_params="")
    m.startprob_, m.transmat_ = np.ones(1), np.ones((1, 1))
    m.weights_, m.means_, m.covars_ = g.weights_[None].copy(), g.means_[None].copy(), g.covariances_[None].copy()
    m.n_features = X.shape[1]
    return m


def frame_loglik(model, X: np.ndarray) -> float:
    """Per-frame log-likelihood ``log p(X | model) / T`` (nats/frame)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(model.score(X)) / max(1, X.shape[0])


def frame_logliks(model, X: np.ndarray) -> np.ndarray:
    """Each frame's share of the log-likelihood, ``log p(x_t | x_1 .. x_{t-1}, model)`` ``(T,)``.

    The scaled forward algorithm (Rabiner 1989, eq. 19-20 with the scaling of eq. 91-92): the shares
    are the logs of the scale factors and sum to ``log p(X | model)``. Emissions: the state's
    diagonal-covariance Gaussian mixture, from the model's parameters (the quadratic form expanded
    into matrix products).
    """
    from scipy.special import logsumexp
    X = np.asarray(X, dtype=float)
    w, mu, var = model.weights_, model.means_, model.covars_          # (S, K), (S, K, D), (S, K, D)
    S, K, D = mu.shape
    prec = 1.0 / var.reshape(S * K, D)
    m = mu.reshape(S * K, D)
    quad = (X * X) @ prec.T - 2.0 * X @ (m * prec).T + np.sum(m * m * prec, axis=1)   # (T, S K)
    with np.errstate(divide="ignore"):
        const = np.log(w).reshape(S * K) - 0.5 * np.sum(np.log(2 * np.pi * var.reshape(S * K, D)), axis=1)
    log_b = logsumexp((const - 0.5 * quad).reshape(-1, S, K), axis=-1)   # (T, S) emission log-densities
    top = np.max(log_b, axis=1)
    b = np.exp(log_b - top[:, None])
    A = model.transmat_
    out = np.empty(X.shape[0])
    alpha = model.startprob_ * b[0]
    for t in range(X.shape[0]):
        if t:
            alpha = (alpha @ A) * b[t]
        c = alpha.sum()
        out[t] = np.log(c) + top[t] if c > 0 else -np.inf
        alpha = alpha / c if c > 0 else np.full(S, 1.0 / S)
    return out


def trimmed_mean(v: np.ndarray, trim_fraction: float) -> float:
    """Mean of ``v`` without its ``trim_fraction`` lowest values (at least one value is kept)."""
    v = np.sort(np.asarray(v, dtype=float))
    return float(np.mean(v[min(int(trim_fraction * v.size), v.size - 1):]))


def enrollment_features(signals: list[tuple[np.ndarray, int]], fcfg: FeatureConfig,
                        cfg: ModelConfig, name: str = "") -> list[Utterance]:
    """Features of each enrollment acquisition ``(x (N,), fs_hz)`` plus its noisy copies.

    Noise is white Gaussian at ``cfg.augment_snr_db`` relative to the speech-frame power of the
    utterance, seeded by (cfg.seed, name, index) so enrollment is reproducible.
    """
    out = []
    for i, (x, fs) in enumerate(signals):
        x = np.asarray(x, dtype=float)
        if x.ndim == 2:
            x = x.mean(axis=1)
        copies, snrs = [features(x, fs, fcfg)], [snr_estimate_db(x, fs)]
        p = _speech_power(x, fs)
        rng = np.random.default_rng([cfg.seed, i, *name.encode()])
        for snr_db in cfg.augment_snr_db:
            noisy = x + rng.standard_normal(x.size) * np.sqrt(p / 10 ** (snr_db / 10))
            copies.append(features(noisy, fs, fcfg))
            snrs.append(snr_estimate_db(noisy, fs))
        out.append(Utterance(copies, snrs))
    return out


def _speech_power(x: np.ndarray, fs_hz: int, frame_s: float = 0.02) -> float:
    """Mean power over frames within 30 dB of the loudest (the speech level)."""
    n = max(1, int(frame_s * fs_hz))
    k = max(1, x.size // n)
    e = np.mean(np.resize(x, k * n).reshape(k, n) ** 2, axis=1)
    return float(np.mean(e[e >= np.max(e) * 1e-3])) if np.max(e) > 0 else 0.0


# ------------------------------------------------------------------------------- decisions
def open_set_scores(models: dict, ubm, X: np.ndarray) -> dict[str, float]:
    """Per-speaker open-set scores (nats/frame): ``s_k - s_ubm``, or ``s_k`` without background."""
    u = frame_loglik(ubm, X) if ubm is not None else 0.0
    return {name: frame_loglik(m, X) - u for name, m in models.items()}


def speaker_scores(models: dict, ubm, X: np.ndarray, trim_fraction: float = 0.0) -> tuple[dict, dict]:
    """``(open-set scores, ranking scores)`` per speaker (nats/frame).

    Open-set score: :func:`open_set_scores`, the mean over ALL frames of ``l_k(t) - l_ubm(t)``
    (:func:`frame_logliks`): the frames that fit speaker k worst are the evidence that the voice is
    not k, so the known/unknown decision keeps them. Ranking score: the same mean without the
    ``trim_fraction`` lowest frames of each speaker (:func:`trimmed_mean`), so that frames masked by
    an interfering talker do not decide WHICH enrolled speaker it is. Equal when ``trim_fraction`` is 0.
    """
    if trim_fraction <= 0.0:
        s = open_set_scores(models, ubm, X)
        return s, dict(s)
    u = frame_logliks(ubm, X) if ubm is not None else 0.0
    llr = {name: frame_logliks(m, X) - u for name, m in models.items()}
    return ({n: float(np.mean(v)) for n, v in llr.items()},
            {n: trimmed_mean(v, trim_fraction) for n, v in llr.items()})


def decide(scores: dict[str, float], threshold: float, n_frames: int = 0,
           ranking: dict[str, float] | None = None) -> Identification:
    """Best speaker (highest ``ranking``, default ``scores``), rejected as ``unknown`` when its open-set
    score ``scores[best]`` is below ``threshold``."""
    if not scores:
        raise ValueError("no speaker models to score against")
    rank = ranking if ranking is not None else scores
    best = max(rank, key=rank.get)
    s = scores[best]
    return Identification(best if s >= threshold else UNKNOWN, best, s, threshold, dict(scores), n_frames,
                          dict(rank))


def fold_systems(models: dict, folds: dict[str, list], fold_backgrounds: list) -> list[tuple[dict, object]]:
    """The scoring systems of the calibration folds: ``[(speaker models of fold f, background of fold f)]``.

    Fold ``f``: each speaker's fold model ``f`` (:func:`fold_models`), or its full model from ``models``
    when it has no acquisition ``f`` to hold out (then fold ``f`` trained on all of it), and the
    background trained on the fold's training data (:func:`calibrate`; None with one speaker).
    """
    return [({n: folds[n][f] if f < len(folds[n]) else models.get(n, folds[n][-1]) for n in sorted(models)}, u)
            for f, u in enumerate(fold_backgrounds)]


def ensemble_scores(systems: list[tuple[dict, object]], X: np.ndarray,
                    trim_fraction: float = 0.0) -> tuple[dict, dict]:
    """``(open-set scores, ranking scores)`` of :func:`speaker_scores` averaged over the fold ``systems``.

    The calibration trials are scored by fold systems (a model that has not heard the trial), so
    identification scores with the same systems: the threshold then describes the scores it is applied
    to. The full models, trained on one acquisition more, score every utterance higher (genuine and
    unknown alike, 1-2 nats/frame on the test voices of bench_speaker.py, by an amount that varies
    with the draw) and no held-out trial can measure by how much. Open-set equal error rate at 10 dB
    (bench_speaker.py, score minus threshold): 2.2-4.4 % on the default set and held-out seeds 1-6,
    against 3.1-6.2 % on the default set and seeds 1-4 with the full models and session 7's calibration.
    """
    per = [speaker_scores(m, u, X, trim_fraction) for m, u in systems]
    if not per:
        raise ValueError("no speaker models to score against")
    names = list(per[0][0])
    return ({n: float(np.mean([p[0][n] for p in per])) for n in names},
            {n: float(np.mean([p[1][n] for p in per])) for n in names})


def threshold_at(calibration: dict, snr_db: float | None) -> float:
    """The open-set threshold for an utterance with SNR estimate ``snr_db`` (nats/frame).

    ``calibration``: ``threshold`` (all trials pooled) and, when the enrollment copies have SNR
    estimates, ``copy_snr_db`` / ``copy_thresholds`` (:func:`calibrate`): the threshold is interpolated
    linearly in the SNR between the copies' thresholds (the ends are held beyond the range). Without
    them, or for an unknown SNR, the pooled threshold.
    """
    x, y = calibration.get("copy_snr_db") or [], calibration.get("copy_thresholds") or []
    if snr_db is None or not np.isfinite(snr_db) or len(x) == 0 or len(x) != len(y):
        return float(calibration["threshold"])
    o = np.argsort(x)
    return float(np.interp(snr_db, np.asarray(x, dtype=float)[o], np.asarray(y, dtype=float)[o]))


def identify_features(systems: list[tuple[dict, object]], threshold: float, X: np.ndarray,
                      trim_fraction: float = 0.0, snr_db: float | None = None,
                      ranking_models: tuple[dict, object] | None = None) -> Identification:
    """:func:`decide` on the open-set :func:`ensemble_scores` of ``X`` against ``threshold``.

    ``ranking_models``: ``(models, background)`` whose :func:`speaker_scores` ranking picks the best
    speaker (the full models: with all the enrollment data they rank better under an interfering
    talker: closed set at 0 dB with a talker 97.9 % with the fold systems' ranking, 100 % with the full
    models', bench_speaker.py held-out seed 4); default: the ranking of the fold systems.
    """
    scores, ranking = ensemble_scores(systems, X, trim_fraction)
    if ranking_models is not None:
        ranking = speaker_scores(ranking_models[0], ranking_models[1], X, trim_fraction)[1]
    r = decide(scores, threshold, X.shape[0], ranking)
    r.snr_db = snr_db
    return r


def choose_threshold(genuine: np.ndarray, impostor: np.ndarray, gap_fraction: float = 0.25) -> float:
    """Decision threshold from calibration scores: the equal-error point when the classes overlap.

    When they are separable every point of the gap is an equal-error (zero-error) point; the one at
    ``gap_fraction`` of the gap above the best impostor is taken, because the calibration trials are
    recorded like the enrollment while a test utterance (other distance, noise, new text) loses
    more of its genuine score. Without impostor trials: 0.5 nat/frame below the lowest genuine score.
    """
    g = np.sort(np.asarray(genuine, dtype=float))
    i = np.sort(np.asarray(impostor, dtype=float))
    if g.size == 0:
        raise ValueError("no genuine calibration scores")
    if i.size == 0:
        return float(g[0] - 0.5)
    return float(i[-1] + gap_fraction * (g[0] - i[-1])) if g[0] > i[-1] else eer(g, i)[1]


def eer(genuine: np.ndarray, impostor: np.ndarray) -> tuple[float, float]:
    """Equal error rate and its threshold: ``FR(t) = P(g < t)`` meets ``FA(t) = P(i >= t)``."""
    g = np.asarray(genuine, dtype=float)
    i = np.asarray(impostor, dtype=float)
    cand = np.unique(np.concatenate([g, i]))
    cand = np.concatenate([cand, [cand[-1] + 1e-9]])
    fr = np.array([np.mean(g < t) for t in cand])
    fa = np.array([np.mean(i >= t) for t in cand])
    k = int(np.argmin(np.abs(fr - fa) + 1e-6 * (fr + fa)))
    return float(0.5 * (fr[k] + fa[k])), float(cand[k])


def _half(X: np.ndarray, h: int) -> np.ndarray:
    """First (``h = 0``) or second half of the frames of ``X (T, D)``."""
    m = X.shape[0] // 2
    return X[:m] if h == 0 else X[m:]


def fold_split(utts: list[Utterance], fold: int) -> tuple[list[Utterance], list[np.ndarray] | None]:
    """Training utterances and held-out trials ``[(T', D)]`` of fold ``fold`` (one acquisition).

    Held out: acquisition ``fold``, whole; its trials are the first and second half of each copy (clean
    copy first: half 0, half 1, then the noisy copies in order). Training: every other acquisition (all
    copies). A speaker with fewer than ``fold + 1`` acquisitions has nothing held out in that fold
    (None, all utterances train).
    """
    if fold >= len(utts):
        return list(utts), None
    return [u for k, u in enumerate(utts) if k != fold], [_half(c, h) for c in utts[fold].copies for h in (0, 1)]


def n_folds(db_utts: dict[str, list[Utterance]]) -> int:
    return max((len(u) for u in db_utts.values()), default=0)


def fold_models(utts: list[Utterance], cfg: ModelConfig) -> list:
    """The speaker's model of each cross-validation fold, ``n_utt`` of them (:func:`fold_split`).

    Fold ``a``: a model trained from scratch on every acquisition but ``a``. Depends on this speaker
    only, so it is computed once at enrollment and stored with the database.
    """
    return [speaker_model(fold_split(utts, f)[0], cfg) for f in range(len(utts))]


@dataclass
class Calibration:
    """Result of :func:`calibrate`. ``trials[k] = (fold, speaker, copy)`` of ``genuine[k]`` (and of
    ``impostor[k]`` when there are impostor trials); ``copy_snr_db[j]`` / ``copy_thresholds[j]``: the
    median SNR estimate and the threshold of the trials of copy ``j`` (empty when the SNRs are unknown)."""
    genuine: np.ndarray
    impostor: np.ndarray
    trials: list
    threshold: float
    copy_snr_db: list[float]
    copy_thresholds: list[float]
    background: object
    fold_backgrounds: list


def calibrate(db_utts: dict[str, list[Utterance]], folds: dict[str, list], cfg: ModelConfig,
              models: dict | None = None, progress=None) -> Calibration:
    """Open-set calibration on enrollment data (:class:`Calibration`).

    ``folds[name]``: :func:`fold_models` of each speaker (:func:`fold_systems` for a speaker with fewer
    acquisitions than folds). Per fold ``f`` a background is trained on the fold's training data of all
    speakers (:func:`fold_split`); for each held-out trial ``X`` of speaker ``n``: genuine trial
    ``s(fold model n, X) - s(fold background, X)``, impostor trial: the open-set score of the rival that
    :func:`speaker_scores` ranks first among the other speakers' fold models (two or more speakers),
    against the same fold background, which has heard ``n``: an unknown voice, heard by no background,
    scores like that (median best-rival llr of the test voices of bench_speaker.py, held-out seeds 1
    and 4, fold 0: unknown -2.9 / -3.2, enrolled voice against the other speakers -3.5 / -3.8 nats/frame,
    but -1.6 / -1.8 against a background trained without it, which is the background the calibration
    of session 7 used and which put the threshold too high). No model of a trial has heard its
    acquisition.
    With fewer than ``cfg.text_independent_min_speakers`` speakers the impostor trials use the other
    speakers' full ``models`` instead (conservative, see ModelConfig). With one speaker there is no
    background: genuine scores are plain log-likelihoods, no impostors.

    Thresholds from ``cfg.text_independent_min_speakers`` speakers on: one per copy (the clean acquisition
    and each noisy copy of ``cfg.augment_snr_db``) at the copy's median SNR estimate (``Utterance.snr_db``),
    at the target false-reject rate ``cfg.false_reject_target`` of the genuine trials
    (:func:`copy_thresholds`): the scores of genuine and impostor trials both rise with the noise (all
    models share the noisy copies), so the threshold of a clean utterance is too high for a noisy one
    and the other way round (:func:`threshold_at`); and, for an utterance without an SNR estimate, the
    same quantile of all genuine trials. The impostor trials give the equal error rate that
    ``dps speaker list`` reports; they no longer place the threshold (see ModelConfig.false_reject_target).
    Below ``cfg.text_independent_min_speakers`` one threshold over all copies, :func:`choose_threshold`:
    a few clearly different voices are separable in each copy, and a quarter of the gap above their best
    impostor (per copy) let two unenrolled voices through in
    tests/speaker/test_speaker_id.py (3 speakers, clean copy: -9.6 nats/frame against a pooled 0.3,
    raised by the impostor trials of the noisiest copy). With one speaker the per-copy rule (half a
    nat/frame under the copy's lowest genuine trial) also rejected a held-out sentence of the speaker.
    """
    names = sorted(db_utts)
    ubm = background_model([db_utts[n] for n in names], cfg) if len(names) >= 2 else None
    text_independent = len(names) >= cfg.text_independent_min_speakers
    if not text_independent and models is None and len(names) >= 2:
        raise ValueError("calibrate: full speaker models needed below text_independent_min_speakers")
    genuine, impostor, trials, fold_ubms = [], [], [], []
    F = n_folds(db_utts)
    for f in range(F):
        split = {n: fold_split(db_utts[n], f) for n in names}
        held = {n: x for n, (_, x) in split.items() if x is not None}
        fm = {n: folds[n][f] if f < len(folds[n]) else (models or {}).get(n, folds[n][-1]) for n in names}
        ubm_f = background_model([tr for tr, _ in split.values()], cfg) if ubm is not None else None
        fold_ubms.append(ubm_f)
        other = fm if text_independent else models
        for n, Xs in held.items():
            rivals = {k: m for k, m in other.items() if k != n}
            for j, X in enumerate(Xs):
                trials.append((f, n, j // 2))
                genuine.append(open_set_scores({n: fm[n]}, ubm_f, X)[n])
                if ubm_f is not None:     # the open-set score of the rival that identification would pick
                    scores, ranking = speaker_scores(rivals, ubm_f, X, cfg.trim_fraction)
                    impostor.append(scores[max(ranking, key=ranking.get)])
        if progress is not None:
            progress(f + 1, F, "calibration folds")
    g, i = np.array(genuine), np.array(impostor)
    if not g.size:
        thr = float("-inf")
    elif text_independent:
        thr = float(np.quantile(g, cfg.false_reject_target))
    else:
        thr = choose_threshold(g, i)
    snrs, thrs = [], []
    n_copies = {len(u.copies) for n in names for u in db_utts[n]}
    if text_independent and len(n_copies) == 1 and all(len(u.snr_db) == len(u.copies) for n in names for u in db_utts[n]):
        copy = np.array([c for _, _, c in trials])
        J = n_copies.pop()
        snrs = [float(np.median([u.snr_db[j] for n in names for u in db_utts[n]])) for j in range(J)]
        thrs = copy_thresholds(g, copy, J, cfg.false_reject_target)
    return Calibration(g, i, trials, thr, snrs, thrs, ubm, fold_ubms)


def copy_thresholds(genuine: np.ndarray, copy: np.ndarray, n_copies: int, false_reject_target: float) -> list[float]:
    """Per-copy thresholds at a target false-reject rate: ``t_j = m_j + q``.

    ``m_j``: median genuine score of copy ``j``; ``q``: the ``false_reject_target`` quantile of the genuine
    scores minus their copy's median, pooled over the copies (all genuine trials estimate one tail, instead
    of a few per copy: 80 genuine trials per copy in bench_speaker.py, whose 5 % quantile alone moved the
    threshold by about 0.5 nat/frame from copy to copy). The open-set rule of 002 sec. 4.3 (reject below a
    likelihood threshold) with the operating point set by the enrolled speakers' own held-out trials.
    """
    g = np.asarray(genuine, dtype=float)
    m = np.array([np.median(g[copy == j]) if np.any(copy == j) else np.nan for j in range(n_copies)])
    if np.isnan(m).any():
        raise ValueError("copy_thresholds: a copy has no genuine trial")
    q = float(np.quantile(g - m[copy], false_reject_target))
    return [float(v + q) for v in m]


# ------------------------------------------------------------------------------- streaming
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

    Per track: an MVDR :class:`agents.acoustic.mvdr.StreamingBeamformer` steered at the track position
    on every block, a noise covariance accumulated from blocks the caller marks as target-silent
    (or set with :meth:`set_noise_covariance`), and a :class:`SpeakerStream` over the output.

    ``identify`` is ``SpeakerDB(...).load().identify`` (any ``(x, fs) -> Identification``), or None to
    only beamform.
    """

    def __init__(self, mic_xy: np.ndarray, fs_hz: int, identify=None, window_s: float = 3.0,
                 hop_s: float = 1.0, loading: float | None = None, n_fft: int | None = None, hop: int | None = None,
                 steer_tol_m: float = 0.0, noise_refresh_s: float = 0.0, noise_stride: int = 1):
        from agents.acoustic.mvdr import DEFAULT_HOP, DEFAULT_LOADING, DEFAULT_N_FFT, StreamingBeamformer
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
