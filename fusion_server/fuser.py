"""The fusion owner: validation -> exact out-of-order window -> tracker core -> Track/Event messages.

One instance is owned by one thread (the service's owner thread, or the offline replay loop). Bad input
never raises: it is counted in :attr:`Fuser.rejected` by reason and the rest keeps being processed.

Two clocks. The tracker itself runs on the measurement clock (the newest measurement time): offline
(``dps fusion replay``) that is the only clock, and tracks coast and die as measurements advance it. The
live server also ages the tracks on its own clock (:meth:`Fuser.age`, called with the server's corrected
UNIX time): a track without a measurement for ``coast_after_s + clock_grace_s`` is published ``coasting``,
beyond ``delete_after_s + clock_grace_s`` (tentative: ``tentative_delete_after_s``, known entity:
``entity_delete_after_s``) it is published ``deleted`` with a ``track_lost`` event and leaves
:meth:`Fuser.live_ids`, even when no measurement at all arrives. Such a track may still be in the
checkpointed tracker state (the window is never edited from outside, so re-runs stay exact); it stays
hidden until a measurement newer than its last update updates it again.
"""

from __future__ import annotations

import math
from collections import Counter, OrderedDict
from dataclasses import dataclass, field

import numpy as np

from common.messages import Event, Measurement, Track
from fusion_server import measurement_models as mm
from fusion_server.motion import cv_F, cv_Q
from fusion_server.coverage import BadCoverage, parse_coverage
from fusion_server.oosm import DUPLICATE, TOO_LATE, ReorderingWindow
from fusion_server.site_area import outside_rows
from fusion_server.tracker import Scan, TrackerCore, TrackerState, TrackMeta
from fusion_server.tracker_config import TrackerConfig


@dataclass
class IngestResult:
    """What one measurement did: its class (in_order, late, too_late, duplicate, rejected), the ids of
    tracks whose state changed, ids deleted, and new events."""

    status: str
    changed: list[int] = field(default_factory=list)
    deleted: list[Track] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    reason: str = ""
    kinds: list[str] = field(default_factory=list)  # class of each measurement, in input order


def scan_from_measurement(meas: Measurement, rejected: Counter) -> Scan:
    """Validate a Measurement into a :class:`Scan`; bad detections are dropped and counted by reason, a
    malformed ``attrs["coverage"]`` is ignored (whole site) and counted as ``bad_coverage``.
    Raises :class:`measurement_models.Rejected` when the measurement itself is unusable."""
    if not isinstance(meas, Measurement):
        raise mm.Rejected("unexpected_type", "", type(meas).__name__)
    if not isinstance(meas.agent, str) or not meas.agent:
        raise mm.Rejected("bad_value", "agent", "empty or not a string")
    if isinstance(meas.seq, bool) or not isinstance(meas.seq, int):
        raise mm.Rejected("wrong_type", "seq")
    if isinstance(meas.t, bool) or not isinstance(meas.t, (int, float)):
        raise mm.Rejected("wrong_type", "t")
    if not math.isfinite(meas.t):
        raise mm.Rejected("non_finite", "t")
    if not isinstance(meas.detections, list):
        raise mm.Rejected("wrong_type", "detections")
    sensor, cov = mm.prepare_sensor(meas)
    try:
        cover = parse_coverage(meas.attrs, sensor)
    except BadCoverage:
        rejected["bad_coverage"] += 1  # ignored: the sensor is taken to see the whole site; measurement kept
        cover = None
    groups = mm.prepare_detections(meas.detections, sensor, cov, rejected)
    plain = [g for g in groups if g.entity is None]
    return Scan(float(meas.t), meas.agent, meas.seq, plain, [g for g in groups if g.entity is not None], cover,
                meas)


def track_message(
    m: TrackMeta, x: np.ndarray, P: np.ndarray, t: float, status: str | None = None, copy: bool = True,
    now: float | None = None,
) -> Track:
    """Build the Track message of one track row (``copy=False``: x, P are already the message's own).

    ``attrs["age_s"]`` = ``now`` (default: the state time ``t``) minus the track's last update, s (>= 0; a
    measurement stamped slightly ahead of the server clock gives 0)."""
    age_s = (t if now is None else now) - m.t_last
    attrs: dict = {"n_updates": m.n_updates, "t_start": m.t_start, "t_last_update": m.t_last,
                   "age_s": age_s if age_s > 0.0 else 0.0,
                   "kinds": sorted(m.kinds), "born": list(m.birth), "last_meas": list(m.last)}
    if m.colours is not None:
        attrs["colours"] = [[int(round(min(255.0, max(0.0, v)))) for v in c] for c in m.colours]
    if m.speakers:
        label, score, n, _ = max(m.speakers, key=lambda s: s[3])
        attrs["speaker"], attrs["speaker_score"], attrs["speaker_count"] = label, score, n
    if copy:
        x, P = x.copy(), P.copy()
    return Track(m.id, t, x, P, status or m.status, sorted(m.sources), attrs, m.entity)


class Fuser:
    """Owner of the tracker state. ``ingest(meas)`` per arrival; ``tracks()`` for the live picture."""

    def __init__(self, cfg: TrackerConfig | None = None, max_future_s: float = 1.0, clock_grace_s: float = 0.5):
        self.cfg = cfg or TrackerConfig()
        self.clock_grace_s = float(clock_grace_s)  # :meth:`age`: allowance for capture -> arrival latency, s
        self.core = TrackerCore(self.cfg)
        self.window = ReorderingWindow(TrackerState(), self.core.step, self.cfg.window_s, self.cfg.checkpoint_period_s)
        self.max_future_s = max_future_s
        self.rejected: Counter = Counter()
        self.accepted = 0
        self._emitted: dict[int, set[str]] = {}  # track id -> event kinds already published
        self._deleted_ids: dict[int, float] = {}  # track id -> time its deletion was published
        self._last: dict[int, tuple[TrackMeta, np.ndarray, np.ndarray, float]] = {}  # last published state
        self._aged_out: dict[int, float] = {}  # track id -> its t_last when deleted by the server clock
        self._n_ingest = 0
        self._refused_seen: OrderedDict = OrderedDict()  # (entity track id, t) of refused entity labels counted
        self._site = None if self.cfg.site_polygon_m is None else np.asarray(self.cfg.site_polygon_m, float)
        self._t_resumed = -math.inf  # server clock of a restore: the silence while the server was down is not aging

    @property
    def too_late(self) -> int:
        return self.window.counters[TOO_LATE]

    @property
    def t(self) -> float:
        """Tracker clock: the newest measurement time processed (s)."""
        return self.window.state.t

    def ingest(self, meas: Measurement, now: float | None = None) -> IngestResult:
        """Process one arriving measurement. ``now`` (the server's clock, UNIX s): measurements stamped beyond
        ``now + max_future_s`` are refused as ``future``, and the too-late horizon is ``now - window_s``
        (without ``now``, offline: the newest measurement time)."""
        return self.ingest_many([meas], now)

    def ingest_many(self, measurements: list[Measurement], now: float | None = None) -> IngestResult:
        """Process measurements that arrived together (at most one rollback). The result merges them:
        ``status`` is the class of the last one (or "batch" for several)."""
        scans, last_status, reason = [], "rejected", ""
        per_meas = ["rejected"] * len(measurements)
        index = []  # position in ``measurements`` of each scan
        for i, meas in enumerate(measurements):
            try:
                scan = scan_from_measurement(meas, self.rejected)
            except mm.Rejected as e:
                self.rejected[e.reason] += 1
                last_status, reason = "rejected", e.reason
                continue
            except Exception as e:  # (AttributeError, TypeError, ValueError, ArithmeticError...): never the owner's end
                self.rejected["malformed"] += 1
                self.rejected[f"malformed:{type(e).__name__}"] += 1
                last_status, reason = "rejected", "malformed"
                continue
            if now is not None and scan.t > now + self.max_future_s:
                self.rejected["future"] += 1  # (its sender's clock is ahead: it must not move anyone's horizon)
                last_status, reason = "rejected", "future"
                per_meas[i] = "future"
                continue
            if self._site is not None:
                self._drop_outside_site(scan)
            scans.append(scan)
            index.append(i)
        if not scans:
            return IngestResult(last_status, reason=reason, kinds=per_meas)
        live_before = {m.id for m in self.window.state.meta}
        kinds = self._push(scans, now)
        for i, kind in zip(index, kinds):
            per_meas[i] = kind
            if kind in (TOO_LATE, DUPLICATE):
                self.rejected[kind] += 1
            elif kind == "rejected":
                last_status, reason = "rejected", "tracker_error"
            else:
                self.accepted += 1
        if len(measurements) == 1:
            last_status = kinds[0]
            reason = kinds[0] if kinds[0] in (TOO_LATE, DUPLICATE) else ""
        else:
            last_status = "batch"
        if all(k in (TOO_LATE, DUPLICATE, "rejected") for k in kinds):
            return IngestResult(last_status, reason=reason, kinds=per_meas)
        st = self.window.state
        res = IngestResult(last_status, reason=reason, kinds=per_meas)
        for ev_kind, tid, t, text in st.log:
            done = self._emitted.setdefault(tid, set())
            # A track may be lost and re-acquired more than once: a re-acquisition is known by its time, and
            # it re-arms the loss (a re-run repeats both, both already known then).
            if ev_kind == "entity_refused":  # counted once per scan (a re-run repeats it: known by its time)
                seen = self._refused_seen
                if (tid, t) not in seen:
                    seen[(tid, t)] = None
                    if len(seen) > 4096:
                        seen.popitem(last=False)  # bounded memory under a persistent liar
                    self.rejected["entity_refused"] += 1
                    if "entity_refused" not in done:  # one event tells the guard, the counter the rest
                        done.add("entity_refused")
                        res.events.append(Event(t=t, kind=ev_kind, track_id=tid, text=text, source="fusion"))
                continue
            key = (ev_kind, t) if ev_kind == "track_reacquired" else ev_kind
            if key not in done:
                done.add(key)
                if key is not ev_kind:
                    done.discard("track_lost")
                res.events.append(Event(t=t, kind=ev_kind, track_id=tid, text=text, source="fusion"))
        live = {m.id: i for i, m in enumerate(st.meta)}
        aged = self._aged_out
        if aged:  # deleted by the server clock: back only when a newer measurement updated it
            for tid in [i for i in live if i in aged]:
                m = st.meta[live[tid]]
                if m.t_last > aged[tid] and (now is None or now - m.t_last <= self._clock_limit_s(m)):
                    del aged[tid]
                    self._deleted_ids.pop(tid, None)
                    self._emitted.get(tid, set()).discard("track_lost")  # a later loss is reported again
                    st.changed.add(tid)
        for m, x, P, t in st.deleted:
            if m.id not in live and m.id not in self._deleted_ids:
                self._deleted_ids[m.id] = t
                res.deleted.append(track_message(m, x, P, t, status="deleted", now=now))
        deleted_ids = self._deleted_ids  # (iterate over the few live ids, never over this long dict)
        for tid in sorted(i for i in live_before if i not in live and i not in deleted_ids):  # vanished in a re-run
            self._deleted_ids[tid] = st.t
            if tid in self._last:
                m, x, P, t = self._last[tid]
                msg = track_message(m, x, P, t, status="deleted", now=now)
                msg.id = tid  # (a re-acquisition renamed that meta: the provisional id is the one that vanished)
                res.deleted.append(msg)
        for tid in [i for i in live if i in deleted_ids and i not in aged]:  # a re-run revived a deleted track
            del self._deleted_ids[tid]
        for tr in res.deleted:
            self._last.pop(tr.id, None)
        res.changed = sorted(i for i in st.changed if i in live and i not in aged)
        if res.changed:
            rows = [live[tid] for tid in res.changed]
            Xc, Pc = st.X[rows], st.P[rows]  # one gather, then a small own copy per track (bounded memory)
            for k, tid in enumerate(res.changed):
                self._last[tid] = (st.meta[rows[k]], Xc[k].copy(), Pc[k].copy(), st.t)
        st.log, st.changed, st.deleted = [], set(), []
        self._n_ingest += 1
        if self._n_ingest % 256 == 0:  # bounded memory: forget what can no longer be re-run
            old = self.window.horizon_t() - self.cfg.window_s
            self.core.forget_births_before(old)
            if aged:  # forget clock deletions of tracks that left the state before the re-run horizon
                for i in [i for i, t_last in aged.items() if t_last < old and i not in live]:
                    del aged[i]
            gone = [i for i, t in self._deleted_ids.items() if t < old and i not in aged]
            for i in gone:
                del self._deleted_ids[i]
                self._emitted.pop(i, None)
        return res

    def _drop_outside_site(self, scan: Scan) -> None:
        """Remove the position detections of ``scan`` that lie outside the site (:mod:`fusion_server.site_area`),
        counted as ``outside_site``; the rest of the scan stays (it still counts as the sensor's look)."""
        kept = []
        for g in scan.groups:
            if g.kind != "position" or not len(g.Z):
                kept.append(g)
                continue
            out = outside_rows(g.Z, g.R, self._site, self.cfg.site_margin_m)
            if not out.any():
                kept.append(g)
                continue
            self.rejected["outside_site"] += int(out.sum())
            keep = ~out
            if keep.any():
                kept.append(mm.Group(g.kind, g.Z[keep], g.R[keep], [a for a, k in zip(g.attrs, keep) if k], g.sensor))
        scan.groups = kept

    def _push(self, scans: list[Scan], now: float | None) -> list[str]:
        """Push validated scans into the window (one rollback at most). Should the tracker raise on one (a bug
        that some input reaches), the window has already undone the batch: the scans are then pushed one by
        one, so that only the scan that fails is refused (class "rejected", counted as ``tracker_error`` and
        ``tracker_error:<Type>``) and every other one is kept."""
        items = [((s.t, s.agent, s.seq), s) for s in scans]
        try:
            return self.window.push_many(items, now)
        except Exception as e:
            if len(items) == 1:
                self._tracker_error(e)
                return ["rejected"]
        kinds = []
        for item in items:
            try:
                kinds += self.window.push_many([item], now)
            except Exception as e:
                self._tracker_error(e)
                kinds.append("rejected")
        return kinds

    def _tracker_error(self, e: BaseException) -> None:
        self.rejected["tracker_error"] += 1
        self.rejected[f"tracker_error:{type(e).__name__}"] += 1

    # -- the server clock ------------------------------------------------------------------------------
    def _clock_limit_s(self, m: TrackMeta) -> float:
        """Time without update after which the server clock deletes this track, s (grace included)."""
        cfg = self.cfg
        if m.entity is not None:
            limit = cfg.entity_delete_after_s
        elif m.status == "tentative":
            limit = cfg.tentative_delete_after_s
        else:
            limit = cfg.delete_after_s
        return limit + self.clock_grace_s

    def age(self, now: float) -> IngestResult:
        """Age the tracks on the server clock ``now`` (UNIX s): every live track whose last update is older
        than its deletion time + ``clock_grace_s`` is deleted from the published picture (a Track with
        status ``deleted`` at ``now``, its state predicted to ``now`` with the CV model, and a
        ``track_lost`` event for an established or entity track). Returns them in ``deleted``/``events``."""
        res = IngestResult("aged")
        if not math.isfinite(now):
            return res
        st = self.window.state
        aged = self._aged_out
        q = self.cfg.q_m2ps3
        resumed = self._t_resumed
        for row, m in enumerate(st.meta):
            if m.id in aged:
                continue
            age_s = now - m.t_last
            if now - (m.t_last if m.t_last > resumed else resumed) <= self._clock_limit_s(m):
                continue
            aged[m.id] = m.t_last
            self._deleted_ids[m.id] = now
            self._last.pop(m.id, None)
            dt = now - st.t
            x, P = st.X[row].copy(), st.P[row].copy()
            if dt > 0:
                F = cv_F(dt)
                x, P = F @ x, F @ P @ F.T + cv_Q(dt, q)  # x = F x, P = F P F' + Q
            res.deleted.append(track_message(m, x, P, now, status="deleted", copy=False, now=now))
            if m.status != "tentative" or m.entity is not None:
                done = self._emitted.setdefault(m.id, set())
                if "track_lost" not in done:
                    done.add("track_lost")
                    res.events.append(Event(t=now, kind="track_lost", track_id=m.id, source="fusion",
                                            text=f"track {m.id} lost: no measurement for {age_s:.1f} s"))
        return res

    def live_ids(self) -> list[int]:
        """Ids of the live tracks, in row order (without those the server clock deleted)."""
        aged = self._aged_out
        return [m.id for m in self.window.state.meta if m.id not in aged]

    def track_messages(self, ids: list[int] | None = None, now: float | None = None) -> list[Track]:
        """Track messages of the live tracks (all, or those in ``ids``) at the tracker clock.

        With ``now`` (the server clock, UNIX s): ``attrs["age_s"]`` is measured from ``now``, and an
        established track without update for more than ``coast_after_s + clock_grace_s`` is ``coasting``
        (the tracker itself only knows the measurement clock). Tracks deleted by :meth:`age` are left out. Each track
        is published with its estimate at its last update, ``t`` = that update's time (:meth:`_state`)."""
        st = self.window.state
        meta = st.meta
        aged = self._aged_out
        if ids is None:
            rows = [i for i, m in enumerate(meta) if m.id not in aged] if aged else list(range(len(meta)))
        else:
            want = set(ids)
            rows = [i for i, m in enumerate(meta) if m.id in want and m.id not in aged]
        if not rows:
            return []
        if now is None:  # (age on the tracker clock)
            return [track_message(meta[i], *self._state(meta[i], st, i), now=st.t) for i in rows]
        coast_s = self.cfg.coast_after_s + self.clock_grace_s
        out = []
        for i in rows:
            m = meta[i]
            status = "coasting" if m.status == "confirmed" and now - m.t_last > coast_s else None
            out.append(track_message(m, *self._state(m, st, i), status=status, now=now))
        return out

    @staticmethod
    def _state(m: TrackMeta, st: TrackerState, row: int) -> tuple[np.ndarray, np.ndarray, float]:
        """(x, P, t) a track is published with: its estimate at its last update (``t_last``), not predicted to the
        tracker clock. (Another sensor's measurement moves the tracker clock without telling anything about this
        track; the live server would then publish a camera frame that arrived after it labelled with the later
        time, while the replay labels it with its own: consumers predict a state to their time anyway.)"""
        if m.post is not None:
            return m.post[0], m.post[1], m.t_last
        return st.X[row], st.P[row], st.t

    # -- persistence (fusion_server/snapshot.py encodes this to disk) -------------------------------------
    def export_state(self, max_window_items: int, max_tracks: int) -> dict:
        """What a restarted server needs to continue exactly where this one is (independent copies):
        the window's base state and the measurements after it (:meth:`ReorderingWindow.export`), the id
        registry, and the published-event bookkeeping. Bounds: at most ``max_window_items`` measurements;
        beyond them, or with more than ``max_tracks`` tracks, the current state alone (no window: a measurement
        older than the snapshot is too late after a restore), and beyond ``max_tracks`` only the established
        tracks, most recently updated first (``dropped_tracks`` says how many were left out)."""
        w = self.window
        base_key, base, items = w.export(max_window_items)
        msgs = [(k, s.source) for k, s in items]
        dropped = 0
        if len(base.meta) > max_tracks or len(w.state.meta) > max_tracks or any(m is None for _, m in msgs):
            base_key, base, msgs = w.last_key, w.state.clone(), []
            if len(base.meta) > max_tracks:
                order = sorted(range(len(base.meta)),
                               key=lambda i: (base.meta[i].status == "tentative", -base.meta[i].t_last))
                dropped = len(base.meta) - max_tracks
                base.keep_rows(np.array(sorted(order[:max_tracks]), dtype=int))
        registry, next_id = self.core.export_ids()
        keep = {m.id for m in w.state.meta} | set(self._deleted_ids) | set(self._aged_out)
        return {
            "base_key": base_key, "base_state": base, "items": msgs, "ids": registry, "next_id": next_id,
            "emitted": {i: sorted(v, key=repr) for i, v in self._emitted.items() if i in keep},
            "deleted_ids": dict(self._deleted_ids), "aged_out": dict(self._aged_out),
            "tracker_t": w.state.t, "live_ids": self.live_ids(), "dropped_tracks": dropped,
        }

    def restore_state(self, data: dict, now: float | None = None) -> None:
        """Continue from :meth:`export_state` of an earlier run (this Fuser fresh). The window's measurements
        are validated again into scans and re-run from the base state: the tracker state, the ids and the
        re-run behaviour of late measurements are those the earlier server had. Tracks are not aged by the
        server clock for the time it was down (``now``: the restart, server clock). Raises on inconsistent
        data (the caller then keeps a fresh Fuser)."""
        core, w = self.core, self.window
        core.import_ids(data["ids"], data["next_id"])
        items = []
        for key, meas in data["items"]:
            scan = scan_from_measurement(meas, Counter())
            if (scan.t, scan.agent, scan.seq) != tuple(key):
                raise ValueError(f"window item {key!r} does not match its measurement")
            if self._site is not None:
                self._drop_outside_site(scan)
            items.append(((scan.t, scan.agent, scan.seq), scan))
        w.restore(tuple(data["base_key"]), data["base_state"], items, now)
        st = w.state
        st.log, st.changed, st.deleted = [], set(), []
        self._emitted = {int(i): set(v) for i, v in data["emitted"].items()}
        self._deleted_ids = {int(i): float(t) for i, t in data["deleted_ids"].items()}
        self._aged_out = {int(i): float(t) for i, t in data["aged_out"].items()}
        self._last = {}
        for row, m in enumerate(st.meta):
            x, P, _ = self._state(m, st, row)
            self._last[m.id] = (m, np.array(x, copy=True), np.array(P, copy=True), st.t)
        self.rejected.clear()  # (the validation counts of the re-run belong to the earlier run)
        if now is not None and math.isfinite(now):
            self._t_resumed = float(now)

    def counters(self) -> dict[str, int]:
        c = dict(self.window.counters)
        c["accepted"] = self.accepted
        c["live_tracks"] = len(self.live_ids())
        c["buffered_scans"] = len(self.window)
        return c
