"""Tracker state: per-track bookkeeping (:class:`TrackMeta`), the scan (:class:`Scan`), the checkpointed
state of all tracks (:class:`TrackerState`) and the folding of detection attributes into a track.

002 Sec. 5 (tracks with accumulated attributes: colours, speaker, contributing sensors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np


@dataclass(slots=True)
class TrackMeta:
    """Bookkeeping of one track (all fields replaced, never mutated in place, so clones can share them)."""

    id: int
    status: str  # tentative | confirmed | coasting
    entity: str | None
    t_start: float
    t_last: float
    n_updates: int = 1
    hits: int = 1  # bit k set = hit k opportunities ago (bit 0 newest); tentative: the initiating hit
    n_opp: int = 0  # opportunities seen while tentative
    recent: tuple = ()  # times of the last quality_min_updates updates
    sources: frozenset = frozenset()
    colours: tuple | None = None  # ((r, g, b), (r, g, b), (r, g, b)) running means
    n_colours: int = 0
    speakers: tuple = ()  # ((label, best_score, count, score_sum), ...)
    kinds: frozenset = frozenset()
    birth: tuple = ()  # (t, agent, seq, kind, index) of the detection that started it, or ("entity", name)
    last: tuple = ()  # (agent, seq) of the last measurement that updated it
    opps: tuple = ()  # times of the last quality_min_updates scans *with a coverage* that could have seen it
    early: tuple = ()  # birth keys (t, agent, seq, kind, index) of the detections that updated it while tentative
    post: tuple | None = None  # (x (4,), P (4, 4)): the estimate at t_last, right after that update (own arrays)

    def clone(self) -> TrackMeta:
        return TrackMeta(
            self.id, self.status, self.entity, self.t_start, self.t_last, self.n_updates, self.hits, self.n_opp,
            self.recent, self.sources, self.colours, self.n_colours, self.speakers, self.kinds, self.birth, self.last,
            self.opps, self.early, self.post,
        )


class LostTrack(NamedTuple):
    """An established intruder track the tracker deleted without merge, kept ``reacquire_window_s`` for track
    continuation (:func:`fusion_server.maintenance.reacquire`). Immutable: checkpoints share it."""

    id: int
    t_lost: float  # time of the deletion (tracker clock), s
    t_last: float  # time of its last update, s
    x_m: float  # estimated position at t_last (site frame), m
    y_m: float
    t_start: float  # birth of the id, s
    n_updates: int
    sources: frozenset
    kinds: frozenset
    colours: tuple | None
    n_colours: int
    speakers: tuple


@dataclass(slots=True)
class Scan:
    """One validated Measurement ready for the tracker."""

    t: float
    agent: str
    seq: int
    groups: list  # list[Group] of unknown-target detections, one per kind
    entity_groups: list  # list[Group] of known-entity detections (one detection each)
    cover: object = None  # the sensor's coverage (fusion_server.coverage): None (whole site), AUDIBLE or a Sector
    source: object = None  # the Measurement it was made from (a snapshot saves the window as measurements)


@dataclass
class TrackerState:
    """Everything the window checkpoints. X (N, 4), P (N, 4, 4) rows aligned with ``meta``."""

    t: float = -math.inf
    t_prev: float = -math.inf  # time of the previous step (merge schedule)
    X: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    P: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    meta: list = field(default_factory=list)
    # IMM only (motion == "imm"): per-model states and mode probabilities; X, P hold the combination
    Xm: np.ndarray | None = None  # (N, r, 4)
    Pm: np.ndarray | None = None  # (N, r, 4, 4)
    mu: np.ndarray | None = None  # (N, r)
    pool: tuple = ()  # Pending bearings
    # Per-step outputs (reset by the owner after each push; not semantically state but cloned cheaply)
    log: list = field(default_factory=list)  # (kind, track_id, t, text) events in processing order
    changed: set = field(default_factory=set)  # ids updated since the owner last cleared it
    deleted: list = field(default_factory=list)  # (meta, x, P, t) of deleted tracks
    site_opps: tuple = ()  # times of the last quality_min_updates scans with detections of whole-site sensors
    lost: tuple = ()  # LostTrack records of the last reacquire_window_s, oldest first (track continuation)

    def clone(self) -> TrackerState:
        imm = (None, None, None) if self.mu is None else (self.Xm.copy(), self.Pm.copy(), self.mu.copy())
        return TrackerState(
            self.t, self.t_prev, self.X.copy(), self.P.copy(), list(map(TrackMeta.clone, self.meta)), *imm, self.pool,
            [], set(), [], self.site_opps, self.lost,
        )

    def append_rows(self, X: np.ndarray, P: np.ndarray, mu0: np.ndarray | None) -> None:
        """Add tracks: X (k, 4), P (k, 4, 4); with IMM every model starts from (X, P) with probabilities mu0."""
        self.X = np.concatenate([self.X, X])
        self.P = np.concatenate([self.P, P])
        if mu0 is not None:
            r = len(mu0)
            Xm, Pm = np.repeat(X[:, None], r, axis=1), np.repeat(P[:, None], r, axis=1)
            mu = np.tile(mu0, (len(X), 1))
            if self.mu is None:
                self.Xm, self.Pm, self.mu = Xm, Pm, mu
            else:
                self.Xm, self.Pm = np.concatenate([self.Xm, Xm]), np.concatenate([self.Pm, Pm])
                self.mu = np.concatenate([self.mu, mu])

    def keep_rows(self, k: np.ndarray) -> None:
        self.X, self.P = self.X[k], self.P[k]
        if self.mu is not None:
            self.Xm, self.Pm, self.mu = self.Xm[k], self.Pm[k], self.mu[k]
        self.meta = [self.meta[i] for i in k.tolist()]


_PERMS3 = ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))


def _aligned(means: tuple, c: tuple) -> tuple:
    """``c`` (three RGB colours) reordered so that the sum of squared RGB distances to ``means`` is smallest
    (identity first: ties keep the agent's order)."""
    d = [[sum((u - v) ** 2 for u, v in zip(a, b)) for b in c] for a in means]
    best = min(_PERMS3, key=lambda p: d[0][p[0]] + d[1][p[1]] + d[2][p[2]])
    return c if best == (0, 1, 2) else tuple(c[j] for j in best)


def accumulate(m: TrackMeta, attrs: dict) -> None:
    """Fold detection attributes into the track: running mean of the three principal colours (slot-wise, each
    new colour in the slot of the nearest mean under the best pairing: the vision agent sorts colours by pixel
    share, which swaps when two shares are close, and slot-wise means of swapped colours are no one's colours);
    per speaker label the best score, the count and the sum of scores (the label with the largest sum is
    the track's speaker)."""
    cols = attrs.get("colours")
    if cols is not None:
        try:
            c = tuple(tuple(float(v) for v in col[:3]) for col in cols[:3])
            if len(c) == 3 and all(len(v) == 3 and all(0.0 <= u <= 255.0 for u in v) for v in c):  # (NaN fails)
                n = m.n_colours + 1
                if m.colours is None:
                    m.colours = c
                else:
                    c = _aligned(m.colours, c)
                    m.colours = tuple(
                        tuple(o + (u - o) / n for o, u in zip(old, new)) for old, new in zip(m.colours, c)
                    )
                m.n_colours = n
        except (TypeError, ValueError):
            pass
    spk = attrs.get("speaker")
    if isinstance(spk, str) and spk:
        score = attrs.get("speaker_score", 0.0)
        score = float(score) if isinstance(score, (int, float)) and abs(score) <= 1e6 else 0.0  # (NaN: 0)
        d = {s[0]: s[1:] for s in m.speakers}
        best, n, total = d.get(spk, (-math.inf, 0, 0.0))
        d[spk] = (max(best, score), n + 1, total + score)
        m.speakers = tuple(sorted((k, *v) for k, v in d.items()))
