"""The open-set decision of the identification (package docstring): per-speaker scores against the
background, the known/unknown threshold at the utterance's SNR, and its calibration by cross-validation
over the enrollment acquisitions (folds, genuine and impostor trials, equal-error and false-reject
operating points)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agents.acoustic.speaker.models import (ModelConfig, Utterance, background_model, frame_loglik,
                                            frame_logliks, speaker_model, trimmed_mean)

UNKNOWN = "unknown"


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
    status: str = "ok"             # "ok", or "too little speech" (name too; GMM-UBM method, speaker/vad.py)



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


def balanced_threshold(genuine: np.ndarray, impostor: np.ndarray, false_reject_target: float,
                       false_accept_target: float) -> float:
    """The threshold of the operating point asked for by two targets: ``t`` minimising
    ``max(FR(t) / false_reject_target, FA(t) / false_accept_target)`` over the calibration trials, with
    ``FR(t) = P(genuine < t)`` and ``FA(t) = P(impostor >= t)`` (the minimax, Neyman-Pearson-like compromise
    between the two error rates, each in units of its target; at equal targets the equal-error point of
    :func:`eer`). Among the thresholds of minimal cost, the middle of the first and last. ValueError when
    either set of trials is empty."""
    g = np.sort(np.asarray(genuine, dtype=float))
    i = np.sort(np.asarray(impostor, dtype=float))
    if g.size == 0 or i.size == 0:
        raise ValueError("balanced_threshold needs genuine and impostor trials")
    cand = np.unique(np.concatenate([g, i, [i[-1] + 1e-9]]))
    fr = np.searchsorted(g, cand, side="left") / g.size              # P(g < t)
    fa = 1.0 - np.searchsorted(i, cand, side="left") / i.size        # P(i >= t)
    cost = np.maximum(fr / false_reject_target, fa / false_accept_target)
    k = np.flatnonzero(cost <= cost.min() + 1e-12)
    return float(0.5 * (cand[k[0]] + cand[k[-1]]))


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
