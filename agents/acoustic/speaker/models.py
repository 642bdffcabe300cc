"""Speaker models of the identification (package docstring): one GMM-HMM per enrolled speaker and a
background model, trained on MFCC features (:mod:`agents.acoustic.speaker.features`) of the enrollment
acquisitions and their noisy copies; per-frame log-likelihoods by the forward algorithm."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.acoustic.speaker.features import FeatureConfig, features, snr_estimate_db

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
    ``snr_db[j]``: the SNR estimate of copy j's signal (:func:`agents.acoustic.speaker.features.snr_estimate_db`), or
    empty when unknown (then the threshold does not depend on the SNR)."""
    copies: list[np.ndarray]
    snr_db: list[float] = field(default_factory=list)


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
