"""Scoring the audio-visual fusion against a simulator's ground truth (issue 23, item 8: the benchmark's AV rows).

The benchmark (``tests/benchmarks/bench_binaural.py``) renders a scene (``agents/sim/binaural.py`` and
``face_camera.py``), runs a localizer on the ear signals and the face detector on the frames, and hands the plain
results to :func:`av_case`; :func:`av_benchmark_rows` turns many cases into table rows. Nothing here knows the
simulator (an agent never imports it): the truth comes in as :class:`TalkerTruth`.

Per case and per Algorithm I segment (0.5 s): the audio curve summed over the segment's frames is fused with the
faces (active or not in that segment) by Algorithm II (Algorithm I gets the Eq. 6 power toward the audio-only
peaks of the whole case's curve too, for its unseen-source leakage test, and the per-frame curve, on which its
louder-face leakage test judges which face is louder); each audible talker's error is the distance from its true
azimuth to the nearest reported speaker, audio-only and audio-visual. Activity accuracy: every (face matched to a
talker, valid segment) scored against the talker's truth (audible and speaking in that segment).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from agents.robot.head.av import ActivityConfig, FaceInView, audio_only, fuse, speaker_activity
from agents.robot.head.faces import FaceSeries


@dataclass(frozen=True)
class TalkerTruth:
    """A talker's truth: ``azimuth_deg`` relative to the head (+ left), ``audible`` (speaks), ``lips_move``,
    ``in_view`` (in the camera's field of view and not occluded), ``active_segments`` (S,) bool per Algorithm I
    segment when known (None: ``audible`` in every segment)."""

    id: str
    azimuth_deg: float
    audible: bool
    lips_move: bool
    in_view: bool
    active_segments: np.ndarray | None = field(default=None, compare=False, hash=False)


@dataclass
class AvCaseResult:
    """One case's numbers: errors (deg) of the audible talkers per segment, audio-only (all talkers within the
    +-90 grid) and audio-visual split by whether the talker's face was in view; activity decisions."""

    label: str
    audio_err_deg: list[float] = field(default_factory=list)
    av_err_in_view_deg: list[float] = field(default_factory=list)
    av_err_not_in_view_deg: list[float] = field(default_factory=list)
    activity_correct: int = 0
    activity_total: int = 0
    false_lip_correct: int = 0
    false_lip_total: int = 0
    faces_matched: int = 0
    faces_unmatched: int = 0
    fused_segments: int = 0
    audio_spurious: int = 0
    av_spurious: int = 0


def av_case(label: str, audio_times_s, audio_curve, extract_power: Callable[[float], np.ndarray], video_times_s,
            faces: list[FaceSeries], truth: list[TalkerTruth], cfg: ActivityConfig = ActivityConfig(),
            sigma_deg: float = 5.0, match_deg: float = 4.0, power_times_s=None,
            spurious_deg: float = 5.0) -> AvCaseResult:
    """Score one rendered case.

    ``audio_times_s`` (F,) frame times and ``audio_curve`` (F, 181) the localizer's per-frame azimuth curve (000
    Eq. 5 or 001's belief), ``extract_power(azimuth_deg)`` -> (F,) the audio extracted for a direction (000 Eq. 6,
    e.g. ``lambda az: binaural_bob.extract_speaker(frames, az, range_deg)[0]``), ``video_times_s`` (N,) and
    ``faces`` from :func:`agents.robot.head.faces.track_faces`, ``truth`` the talkers. Faces are matched to the
    nearest talker within ``match_deg`` (unmatched ones are counted, not scored). ``power_times_s``: the frame
    times of the extracted power when another localizer made it (e.g. seed 001's curve scored with seed 000's
    Eq. 6 extraction); it is interpolated onto ``audio_times_s``. A reported speaker farther than
    ``spurious_deg`` from every talker speaking in its segment is counted as spurious (the errors above only
    measure the talkers' distance to the nearest reported speaker, so an extra one would go unseen there)."""
    ta = np.asarray(audio_times_s, dtype=float)
    curve = np.asarray(audio_curve, dtype=float)
    if curve.ndim != 2 or curve.shape != (len(ta), 181):
        raise ValueError(f"audio_curve: ({len(ta)}, 181) expected, got {curve.shape}")
    res = AvCaseResult(label)
    matched: dict[str, tuple[FaceSeries, TalkerTruth]] = {}
    for s in faces:
        az = s.mean_azimuth_deg()
        near = [t for t in truth if abs(t.azimuth_deg - az) <= match_deg and t.id not in matched]
        if not near:
            res.faces_unmatched += 1
            continue
        t = min(near, key=lambda t: abs(t.azimuth_deg - az))
        matched[t.id] = (s, t)
    res.faces_matched = len(matched)
    def power(az: float) -> np.ndarray:
        p = np.asarray(extract_power(az), dtype=float)
        return p if power_times_s is None else np.interp(ta, np.asarray(power_times_s, dtype=float), p)

    act = {}
    if matched:
        srcs = {sp.azimuth_deg: power(sp.azimuth_deg) for sp in audio_only(curve.sum(axis=0))}
        act = speaker_activity(ta, {k: power(s.mean_azimuth_deg()) for k, (s, _) in matched.items()},
                               video_times_s, {k: s.mouth_dark_px for k, (s, _) in matched.items()}, cfg,
                               {k: s.mean_azimuth_deg() for k, (s, _) in matched.items()}, srcs, curve)
    dt = float(np.median(np.diff(ta)))
    per_seg = max(2, int(round(cfg.segment_s / dt)))
    n_seg = len(ta) // per_seg
    for k, (s, t) in matched.items():
        a = act[k]
        want = t.active_segments if t.active_segments is not None else np.full(len(a.active), t.audible)
        for j in range(min(len(a.active), len(want))):
            if not a.valid[j]:
                continue
            ok = bool(a.active[j]) == bool(want[j])
            res.activity_total += 1
            res.activity_correct += ok
            if t.lips_move and not t.audible:
                res.false_lip_total += 1
                res.false_lip_correct += ok
    for j in range(n_seg):
        a_seg = curve[j * per_seg:(j + 1) * per_seg].sum(axis=0)
        if not np.any(a_seg > 0):
            continue
        in_view = [FaceInView(k, s.mean_azimuth_deg(), bool(act[k].active[j]) if j < len(act[k].active) else None)
                   for k, (s, _) in matched.items() if j < len(act[k].valid) and act[k].valid[j]]
        fused = [sp.azimuth_deg for sp in fuse(a_seg, in_view, sigma_deg).speakers]
        alone = [sp.azimuth_deg for sp in audio_only(a_seg)]
        # a reported speaker farther than spurious_deg from every talker speaking in this segment is spurious
        speaking = [t.azimuth_deg for t in truth if (t.active_segments[j] if t.active_segments is not None
                                                     and j < len(t.active_segments) else t.audible)]
        res.fused_segments += 1
        res.audio_spurious += sum(all(abs(x - az) > spurious_deg for az in speaking) for x in alone)
        res.av_spurious += sum(all(abs(x - az) > spurious_deg for az in speaking) for x in fused)
        for t in truth:
            audible = t.active_segments[j] if t.active_segments is not None and j < len(t.active_segments) \
                else t.audible
            if not audible or abs(t.azimuth_deg) > 90.0:
                continue
            res.audio_err_deg.append(min((abs(x - t.azimuth_deg) for x in alone), default=math.inf))
            err = min((abs(x - t.azimuth_deg) for x in fused), default=math.inf)
            (res.av_err_in_view_deg if t.id in matched and t.in_view else res.av_err_not_in_view_deg).append(err)
    return res


def _mean(xs: list[float]) -> float:
    return float(np.mean(xs)) if xs else math.nan


def av_benchmark_rows(method: str, results: list[AvCaseResult], av_floor_deg: float = 1.0,
                      activity_floor: float = 0.97) -> list[dict]:
    """Table rows, one per case label (cases with the same label pooled): ``method``, ``case``, ``audio_err_deg``
    (mean), ``av_err_in_view_deg`` (mean, floor ``av_floor_deg``), ``av_err_not_in_view_deg``, ``activity_acc``
    (floor ``activity_floor``, judged only where a false-lip-movement talker is present, as in the issue),
    ``false_lip_acc``, ``segments``, ``audio_spurious_per_seg`` and ``av_spurious_per_seg`` (reported speakers
    more than 5 deg from every speaking talker, per segment), ``ok``."""
    by_label: dict[str, list[AvCaseResult]] = {}
    for r in results:
        by_label.setdefault(r.label, []).append(r)
    rows = []
    for label, rs in by_label.items():
        av_in = [e for r in rs for e in r.av_err_in_view_deg]
        total = sum(r.activity_total for r in rs)
        fl_total = sum(r.false_lip_total for r in rs)
        acc = sum(r.activity_correct for r in rs) / total if total else math.nan
        row = {
            "method": method, "case": label,
            "audio_err_deg": _mean([e for r in rs for e in r.audio_err_deg]),
            "av_err_in_view_deg": _mean(av_in),
            "av_err_not_in_view_deg": _mean([e for r in rs for e in r.av_err_not_in_view_deg]),
            "activity_acc": acc,
            "false_lip_acc": sum(r.false_lip_correct for r in rs) / fl_total if fl_total else math.nan,
            "segments": total,
            "audio_spurious_per_seg": sum(r.audio_spurious for r in rs) / max(1, sum(r.fused_segments for r in rs)),
            "av_spurious_per_seg": sum(r.av_spurious for r in rs) / max(1, sum(r.fused_segments for r in rs)),
        }
        ok = not av_in or row["av_err_in_view_deg"] <= av_floor_deg
        if fl_total:
            ok = ok and acc >= activity_floor
        row["ok"] = bool(ok)
        rows.append(row)
    return rows
