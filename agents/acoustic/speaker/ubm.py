"""GMM-UBM speaker models: Baum-Welch statistics, MAP-adapted means, linear scoring, S-norm (pure functions).

A universal background model (UBM) is a diagonal GMM ``(w (C,), m (C, D), v (C, D))`` trained on voices that are
never enrolled (the shipped cohort, :mod:`agents.acoustic.speaker.cohort`). Every utterance is reduced to its
Baum-Welch statistics against the UBM; a speaker is the UBM with MAP-adapted means; a trial is scored by the
linear approximation of the log-likelihood ratio, then normalised against the cohort (S-norm).

References: D. A. Reynolds, T. F. Quatieri, R. B. Dunn, "Speaker verification using adapted Gaussian mixture
models", Digital Signal Processing 10 (2000) (eq. 7-14: statistics and MAP adaptation of the means);
O. Glembek, L. Burget, N. Dehak, N. Brummer, P. Kenny, "Comparison of scoring methods used in speaker
recognition with joint factor analysis", ICASSP 2009 (eq. 9-12: linear scoring); S. Shum, N. Dehak, R. Dehak,
J. Glass, "Unsupervised speaker adaptation based on the cosine similarity for text-independent speaker
verification", Odyssey 2010, and P. Kenny, "Bayesian speaker verification with heavy-tailed priors",
Odyssey 2010 (symmetric score normalisation, S-norm).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class UBM:
    """Diagonal GMM: weights ``(C,)``, means ``(C, D)``, variances ``(C, D)``."""
    weights: np.ndarray
    means: np.ndarray
    covars: np.ndarray


def train_ubm(X: np.ndarray, n_components: int, seed: int = 0, max_frames: int = 40000, max_iter: int = 40) -> UBM:
    """EM-trained diagonal GMM on the pooled frames ``X (T, D)`` (at most ``max_frames``, drawn with ``seed``),
    scikit-learn ``GaussianMixture`` (k-means++ start, variance floor 1e-3)."""
    from sklearn.mixture import GaussianMixture
    X = np.asarray(X, dtype=float)
    rng = np.random.default_rng(seed)
    if X.shape[0] > max_frames:
        X = X[rng.choice(X.shape[0], max_frames, replace=False)]
    g = GaussianMixture(min(n_components, max(1, X.shape[0] // 20)), covariance_type="diag", max_iter=max_iter,
                        reg_covar=1e-3, random_state=seed, init_params="k-means++")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g.fit(X)
    return UBM(g.weights_.copy(), g.means_.copy(), g.covariances_.copy())


def component_loglik(ubm: UBM, X: np.ndarray) -> np.ndarray:
    """``log w_c + log N(x_t; m_c, diag v_c)``, ``(T, C)`` (the quadratic form expanded into matrix products)."""
    X = np.asarray(X, dtype=float)
    p = 1.0 / ubm.covars
    quad = (X * X) @ p.T - 2.0 * X @ (ubm.means * p).T + np.sum(ubm.means ** 2 * p, axis=1)
    return np.log(ubm.weights) - 0.5 * np.sum(np.log(2.0 * np.pi * ubm.covars), axis=1) - 0.5 * quad


def bw_stats(ubm: UBM, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zeroth- and centred first-order Baum-Welch statistics of ``X (T, D)`` (Reynolds 2000 eq. 7-9):
    ``N_c = sum_t gamma_c(t)`` ``(C,)`` and ``F_c = sum_t gamma_c(t) (x_t - m_c)`` ``(C, D)``, with the UBM
    posteriors ``gamma_c(t)``. ``T = N.sum()``."""
    from scipy.special import logsumexp
    C, D = ubm.means.shape
    X = np.asarray(X, dtype=float).reshape(-1, D)
    if X.shape[0] == 0:
        return np.zeros(C), np.zeros((C, D))
    ll = component_loglik(ubm, X)
    g = np.exp(ll - logsumexp(ll, axis=1, keepdims=True))
    N = g.sum(axis=0)
    return N, g.T @ X - N[:, None] * ubm.means


def map_offsets(N: np.ndarray, F: np.ndarray, relevance: float) -> np.ndarray:
    """MAP adaptation of the means (Reynolds 2000 eq. 11-14, means only): the offset of the adapted means from
    the UBM's, ``m_hat_c - m_c = alpha_c (E_c[x] - m_c) = F_c / (N_c + r)`` with ``alpha_c = N_c / (N_c + r)``;
    ``N (..., C)``, ``F (..., C, D)`` -> ``(..., C, D)``."""
    return F / (N[..., None] + float(relevance))


def linear_scores(ubm: UBM, offsets: np.ndarray, N: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Linear-scoring log-likelihood ratio per frame of each model against each utterance (Glembek 2009 eq. 11):
    ``s(m, u) = [d_m' S^-1 F_u - 1/2 sum_c N_uc d_mc' S_c^-1 d_mc] / T_u`` with the model's mean offsets ``d_m``
    (:func:`map_offsets`) and the UBM variances ``S``.

    offsets ``(M, C, D)``, N ``(U, C)``, F ``(U, C, D)`` -> ``(M, U)`` (nats per frame).
    """
    p = 1.0 / ubm.covars
    M, U = offsets.shape[0], N.shape[0]
    A = (offsets * p).reshape(M, -1)
    q = np.sum(offsets ** 2 * p, axis=2)                       # (M, C)
    T = np.maximum(N.sum(axis=1), 1e-9)
    return (A @ F.reshape(U, -1).T - 0.5 * q @ N.T) / T[None, :]


def znorm(raw: np.ndarray, z_scores: np.ndarray) -> np.ndarray:
    """Model-side normalisation ``(s - mu_z) / sd_z``: ``raw (M, U)`` the trials, ``z_scores (M, K)`` each model
    against the K cohort utterances."""
    mz, sz = z_scores.mean(axis=1), np.maximum(z_scores.std(axis=1), 1e-6)
    return (raw - mz[:, None]) / sz[:, None]


def normalise(kind: str, raw: np.ndarray, z_scores: np.ndarray, t_scores: np.ndarray | None) -> np.ndarray:
    """``kind`` "z" (:func:`znorm`, ``t_scores`` unused) or "s" (:func:`snorm`)."""
    if kind == "z":
        return znorm(raw, z_scores)
    if kind == "s":
        return snorm(raw, z_scores, t_scores)
    raise ValueError(f"score normalisation {kind!r}: use 'z' or 's'")


def snorm(raw: np.ndarray, z_scores: np.ndarray, t_scores: np.ndarray) -> np.ndarray:
    """Symmetric normalisation ``1/2 [(s - mu_z) / sd_z + (s - mu_t) / sd_t]``: ``raw (M, U)`` the trials,
    ``z_scores (M, K)`` each model against the K cohort utterances (Z-norm), ``t_scores (U, L)`` each test
    utterance against the L cohort models (T-norm)."""
    mz, sz = z_scores.mean(axis=1), np.maximum(z_scores.std(axis=1), 1e-6)
    mt, st = t_scores.mean(axis=1), np.maximum(t_scores.std(axis=1), 1e-6)
    return 0.5 * ((raw - mz[:, None]) / sz[:, None] + (raw - mt[None, :]) / st[None, :])
