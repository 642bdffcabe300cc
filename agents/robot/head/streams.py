"""Auditory, visual and associated streams of seed 001 (SIG, Sec. 3.3 "Stream Formation and Association").

Pure logic with explicit times: the caller feeds events (:meth:`StreamTracker.add_auditory`,
:meth:`StreamTracker.add_visual`) and calls :meth:`StreamTracker.update` with the current time; nothing reads a
clock. Directions are azimuths in degrees in ONE frame that does not turn with the head (the robot's body frame,
or the site frame), chosen by the caller, so that a stream keeps its direction while the head pans; positions of
visual events are in the matching Cartesian frame (m).

The paper's rules (the numbers are the fields of :class:`StreamConfig`):

- an auditory event joins the nearest auditory stream within +-10 deg (and with a common or harmonic pitch when
  both have one); a visual event joins the nearest visual stream within 40 cm (and with the same face id when
  both have one); an event that joins no stream starts a new one;
- a stream that receives no event stays alive for 500 ms, then terminates;
- an auditory and a visual stream are associated when their directions are within +-10 deg for more than 50 %
  of the last 1 s;
- an associated stream is deassociated when one of its two streams has had no event for more than 3 s (the
  other remains), or when their directions have differed by more than 30 deg for 3 s (two separate streams).
  While associated, a stream without events is kept alive up to those 3 s (the person who stops talking, the
  face that is occluded).

:meth:`StreamTracker.records` gives what the robot publishes as ``bearing`` measurements: one
:class:`StreamRecord` per live stream that is not part of an association, and one per association (the visual
direction, with the video's tight variance; an auditory stream alone gets the audio's loose one), with
``speaking`` (the auditory stream had an event within ``speaking_hold_s``) and the stream id.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class StreamConfig(BaseModel):
    """Stream formation and association (001 Sec. 3.3); defaults are the paper's."""

    model_config = ConfigDict(extra="forbid")

    auditory_join_deg: float = Field(10.0, gt=0.0, le=90.0, description="auditory event joins a stream within")
    visual_join_m: float = Field(0.40, gt=0.0, le=5.0, description="visual event joins a stream within (m)")
    keep_alive_s: float = Field(0.5, gt=0.0, le=10.0, description="a stream without events lives this long (s)")
    associate_deg: float = Field(10.0, gt=0.0, le=90.0, description="directions within this to associate (deg)")
    associate_window_s: float = Field(1.0, gt=0.0, le=10.0, description="over this period (s)")
    associate_share: float = Field(0.5, gt=0.0, lt=1.0, description="for more than this share of it")
    deassociate_missing_s: float = Field(3.0, gt=0.0, le=30.0,
                                         description="deassociate when one side has no event for this long (s)")
    deassociate_deg: float = Field(30.0, gt=0.0, le=180.0, description="or differs by more than this (deg) ...")
    deassociate_apart_s: float = Field(3.0, gt=0.0, le=30.0, description="... for this long (s)")
    pitch_tolerance: float = Field(0.06, gt=0.0, lt=0.5, description="relative tolerance of a harmonic pitch")
    audio_sigma_deg: float = Field(6.0, gt=0.0, le=45.0, description="std of an auditory stream's bearing (deg)")
    video_sigma_deg: float = Field(1.0, gt=0.0, le=10.0, description="std of a visual stream's bearing (deg)")
    speaking_hold_s: float = Field(0.5, ge=0.0, le=5.0, description="speaking while an auditory event is this recent")
    smoothing: float = Field(0.5, gt=0.0, le=1.0, description="weight of a new event in the stream's direction")


@dataclass
class AuditoryEvent:
    """A sound's direction at ``t_s`` (001: pitch and the best directions with their reliability)."""

    t_s: float
    azimuth_deg: float
    pitch_hz: float | None = None
    reliability: float = 1.0


@dataclass
class VisualEvent:
    """A face at ``t_s``: its position ``(x_m, y_m)`` and direction, optionally its face id."""

    t_s: float
    x_m: float
    y_m: float
    azimuth_deg: float
    face_id: str | None = None
    reliability: float = 1.0


@dataclass
class Stream:
    id: int
    kind: Literal["auditory", "visual"]
    t_start_s: float
    t_last_s: float
    azimuth_deg: float
    x_m: float = math.nan
    y_m: float = math.nan
    pitch_hz: float | None = None
    face_id: str | None = None
    n_events: int = 0


@dataclass
class Association:
    id: int
    auditory: int
    visual: int
    t_start_s: float
    apart_since_s: float | None = None


@dataclass
class StreamRecord:
    """One direction to publish: azimuth (deg, the tracker's frame) and its variance, what it is made of."""

    stream_id: int
    kind: Literal["auditory", "visual", "associated"]
    t_s: float
    azimuth_deg: float
    var_rad2: float
    speaking: bool
    auditory_id: int | None = None
    visual_id: int | None = None
    attrs: dict = field(default_factory=dict)

    def bearing_rad(self, sensor_heading_deg: float) -> float:
        """The bearing in the frame of a sensor (the head) whose heading in the tracker's frame is given, wrapped
        to (-pi, pi] (the ``z`` of a ``bearing`` detection)."""
        return float(math.radians(wrap_deg(self.azimuth_deg - sensor_heading_deg)))

    def detection_attrs(self) -> dict:
        """``attrs`` of the published detection: ``speaking``, the stream id and kind."""
        return {"speaking": self.speaking, "stream": self.stream_id, "stream_kind": self.kind, **self.attrs}


def wrap_deg(a: float) -> float:
    """Angle wrapped to (-180, 180] degrees."""
    w = math.fmod(a + 180.0, 360.0)
    if w <= 0:
        w += 360.0
    return w - 180.0


def harmonic_pitch(a: float | None, b: float | None, tol: float) -> bool:
    """001: "common or harmonic pitch": equal or an integer ratio within ``tol``; an unknown pitch matches."""
    if a is None or b is None or not (a > 0 and b > 0):
        return True
    r = max(a, b) / min(a, b)
    return abs(r - round(r)) <= tol * round(r)


class StreamTracker:
    """Auditory and visual streams and their associations (001 Sec. 3.3), updated with explicit times."""

    def __init__(self, cfg: StreamConfig | None = None):
        self.cfg = cfg or StreamConfig()
        self._ids = itertools.count(1)
        self.streams: dict[int, Stream] = {}
        self.associations: dict[int, Association] = {}
        # (auditory id, visual id) -> deque of (t_s, within) samples of the association window
        self._closeness: dict[tuple[int, int], deque] = {}
        self.t_s = -math.inf
        self.counts = {"bad_event": 0}

    # ------------------------------------------------------------------------------------------ events
    def add_auditory(self, ev: AuditoryEvent) -> int | None:
        """Attach the event to the nearest auditory stream within the join angle (new stream otherwise).

        Returns the stream id, or ``None`` for a bad event (non-finite time or direction; counted)."""
        if not (math.isfinite(ev.t_s) and math.isfinite(ev.azimuth_deg)):
            self.counts["bad_event"] += 1
            return None
        best, best_d = None, math.inf
        for s in self.streams.values():
            if s.kind != "auditory":
                continue
            d = abs(wrap_deg(ev.azimuth_deg - s.azimuth_deg))
            if d <= self.cfg.auditory_join_deg and harmonic_pitch(ev.pitch_hz, s.pitch_hz, self.cfg.pitch_tolerance) \
                    and d < best_d:
                best, best_d = s, d
        if best is None:
            best = Stream(next(self._ids), "auditory", ev.t_s, ev.t_s, wrap_deg(ev.azimuth_deg),
                          pitch_hz=ev.pitch_hz)
            self.streams[best.id] = best
        else:
            a = self.cfg.smoothing
            best.azimuth_deg = wrap_deg(best.azimuth_deg + a * wrap_deg(ev.azimuth_deg - best.azimuth_deg))
            best.pitch_hz = ev.pitch_hz if ev.pitch_hz else best.pitch_hz
        best.t_last_s = max(best.t_last_s, ev.t_s)
        best.n_events += 1
        return best.id

    def add_visual(self, ev: VisualEvent) -> int | None:
        """Attach the event to the nearest visual stream within the join distance (same face id if both have
        one), or start a new stream. Returns the stream id, ``None`` for a bad event (counted)."""
        vals = (ev.t_s, ev.x_m, ev.y_m, ev.azimuth_deg)
        if not all(math.isfinite(v) for v in vals):
            self.counts["bad_event"] += 1
            return None
        best, best_d = None, math.inf
        for s in self.streams.values():
            if s.kind != "visual":
                continue
            if ev.face_id is not None and s.face_id is not None and ev.face_id != s.face_id:
                continue
            d = math.hypot(ev.x_m - s.x_m, ev.y_m - s.y_m)
            if d <= self.cfg.visual_join_m and d < best_d:
                best, best_d = s, d
        if best is None:
            best = Stream(next(self._ids), "visual", ev.t_s, ev.t_s, wrap_deg(ev.azimuth_deg), ev.x_m, ev.y_m,
                          face_id=ev.face_id)
            self.streams[best.id] = best
        else:
            best.azimuth_deg, best.x_m, best.y_m = wrap_deg(ev.azimuth_deg), ev.x_m, ev.y_m   # video is precise
            best.face_id = ev.face_id or best.face_id
        best.t_last_s = max(best.t_last_s, ev.t_s)
        best.n_events += 1
        return best.id

    # ------------------------------------------------------------------------------------------ time
    def _associated_ids(self) -> set[int]:
        return {i for a in self.associations.values() for i in (a.auditory, a.visual)}

    def update(self, t_s: float) -> None:
        """Advance to ``t_s``: deassociate, terminate silent streams, sample closeness and associate."""
        if not math.isfinite(t_s):
            raise ValueError(f"t_s: must be finite, got {t_s}")
        cfg = self.cfg
        self.t_s = t_s
        # 1. deassociation (001: one side without events for > 3 s, or > 30 deg apart for 3 s)
        for aid, a in list(self.associations.items()):
            au, vi = self.streams[a.auditory], self.streams[a.visual]
            diff = abs(wrap_deg(au.azimuth_deg - vi.azimuth_deg))
            if diff > cfg.deassociate_deg:
                a.apart_since_s = t_s if a.apart_since_s is None else a.apart_since_s
            else:
                a.apart_since_s = None
            missing = max(t_s - au.t_last_s, t_s - vi.t_last_s)
            apart = a.apart_since_s is not None and t_s - a.apart_since_s >= cfg.deassociate_apart_s
            if missing > cfg.deassociate_missing_s or apart:
                del self.associations[aid]
        # 2. termination: 500 ms without events (kept alive while associated)
        assoc = self._associated_ids()
        for sid, s in list(self.streams.items()):
            if sid not in assoc and t_s - s.t_last_s > cfg.keep_alive_s:
                del self.streams[sid]
        live = set(self.streams)
        self._closeness = {k: v for k, v in self._closeness.items() if k[0] in live and k[1] in live}
        # 3. association: within 10 deg for more than 50 % of the last 1 s
        assoc = self._associated_ids()
        auditory = [s for s in self.streams.values() if s.kind == "auditory"]
        visual = [s for s in self.streams.values() if s.kind == "visual"]
        for au in auditory:
            for vi in visual:
                key = (au.id, vi.id)
                hist = self._closeness.setdefault(key, deque())
                within = abs(wrap_deg(au.azimuth_deg - vi.azimuth_deg)) <= cfg.associate_deg
                hist.append((t_s, within))
                while hist and hist[0][0] < t_s - cfg.associate_window_s - 1e-9:
                    hist.popleft()
                if au.id in assoc or vi.id in assoc:
                    continue
                if self._share_within(hist, t_s) > cfg.associate_share:
                    a = Association(next(self._ids), au.id, vi.id, t_s)
                    self.associations[a.id] = a
                    assoc |= {au.id, vi.id}

    def _share_within(self, hist: deque, t_s: float) -> float:
        """Time share of the last window during which the pair was within the association angle.

        Each sample holds from its time to the next sample's; the window is the full ``associate_window_s``
        (a pair younger than the window cannot reach the share sooner than the rule allows)."""
        w = self.cfg.associate_window_s
        start = t_s - w
        total = 0.0
        samples = list(hist)
        for (t0, ok), nxt in zip(samples, samples[1:] + [(t_s, None)]):
            lo, hi = max(t0, start), nxt[0]
            if ok and hi > lo:
                total += hi - lo
        return total / w

    # ------------------------------------------------------------------------------------------ output
    def records(self) -> list[StreamRecord]:
        """What to publish now: one record per association and per stream outside an association."""
        cfg = self.cfg
        t = self.t_s
        out: list[StreamRecord] = []
        a_var = math.radians(cfg.audio_sigma_deg) ** 2
        v_var = math.radians(cfg.video_sigma_deg) ** 2
        in_assoc = self._associated_ids()
        for a in self.associations.values():
            au, vi = self.streams[a.auditory], self.streams[a.visual]
            visual_fresh = t - vi.t_last_s <= cfg.keep_alive_s
            az, var = (vi.azimuth_deg, v_var) if visual_fresh else (au.azimuth_deg, a_var)   # occluded face
            out.append(StreamRecord(a.id, "associated", t, az, var, t - au.t_last_s <= cfg.speaking_hold_s,
                                    au.id, vi.id, {"face_id": vi.face_id} if vi.face_id else {}))
        for s in self.streams.values():
            if s.id in in_assoc:
                continue
            if s.kind == "auditory":
                out.append(StreamRecord(s.id, "auditory", t, s.azimuth_deg, a_var,
                                        t - s.t_last_s <= cfg.speaking_hold_s, auditory_id=s.id))
            else:
                out.append(StreamRecord(s.id, "visual", t, s.azimuth_deg, v_var, False, visual_id=s.id,
                                        attrs={"face_id": s.face_id} if s.face_id else {}))
        out.sort(key=lambda r: r.stream_id)
        return out


def events_from_peaks(t_s: float, peaks: list[tuple[float, float]], head_heading_deg: float,
                      pitch_hz: float | None = None) -> list[AuditoryEvent]:
    """Auditory events of one localizer frame: its peaks (head-frame azimuths) turned into the tracker's frame by
    the head's heading in it, strength as the reliability (relative to the frame's strongest)."""
    if not peaks:
        return []
    top = max(p[1] for p in peaks) or 1.0
    return [AuditoryEvent(t_s, wrap_deg(az + head_heading_deg), pitch_hz, float(np.clip(s / top, 0, 1)))
            for az, s in peaks]
