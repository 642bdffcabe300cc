"""Stream formation and association of seed 001 on scripted event sequences (001 Sec. 3.3 timings)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.robot.head.streams import AuditoryEvent, StreamConfig, StreamTracker, VisualEvent, events_from_peaks

DT = 0.05   # update period of the scripts (s)


def ticks(t0, t1):
    return [round(t, 6) for t in np.arange(t0, t1 + 1e-9, DT)]


def test_events_join_within_10_deg_and_40_cm():
    tr = StreamTracker()
    a = tr.add_auditory(AuditoryEvent(0.0, 20.0))
    assert tr.add_auditory(AuditoryEvent(0.05, 29.0)) == a          # 9 deg: joins
    b = tr.add_auditory(AuditoryEvent(0.1, 45.0))                  # > 10 deg from the stream: a new one
    assert b != a
    assert tr.add_auditory(AuditoryEvent(0.12, 35.0, pitch_hz=150.0)) in (a, b)
    v = tr.add_visual(VisualEvent(0.0, 2.0, 0.0, 0.0))
    assert tr.add_visual(VisualEvent(0.1, 2.0, 0.35, 10.0)) == v    # 35 cm: joins
    assert tr.add_visual(VisualEvent(0.2, 2.0, 0.80, 21.8)) != v    # 45 cm: new stream
    assert tr.add_visual(VisualEvent(0.3, 2.0, 0.35, 10.0, face_id="bob")) == v
    assert tr.add_visual(VisualEvent(0.4, 2.0, 0.35, 10.0, face_id="eve")) != v   # another face id
    # pitch: an auditory event with a non-harmonic pitch does not join
    c = tr.add_auditory(AuditoryEvent(0.5, -60.0, pitch_hz=120.0))
    assert tr.add_auditory(AuditoryEvent(0.55, -58.0, pitch_hz=240.0)) == c      # harmonic
    assert tr.add_auditory(AuditoryEvent(0.6, -58.0, pitch_hz=170.0)) != c       # neither common nor harmonic


def test_a_stream_lives_500_ms_without_events():
    tr = StreamTracker()
    s = tr.add_auditory(AuditoryEvent(1.0, 0.0))
    tr.update(1.5)
    assert s in tr.streams
    tr.update(1.55)
    assert s not in tr.streams and tr.records() == []


def run_pair(tr, t0, t1, au_deg, vi_deg, talking=lambda t: True, seen=lambda t: True, log=None, probe=None):
    """Events every DT from an auditory source at au_deg(t) and a face at vi_deg(t) (2 m away), then update."""
    for t in ticks(t0, t1):
        if talking(t):
            tr.add_auditory(AuditoryEvent(t, au_deg(t)))
        if seen(t):
            az = vi_deg(t)
            tr.add_visual(VisualEvent(t, 2 * math.cos(math.radians(az)), 2 * math.sin(math.radians(az)), az))
        if probe is not None:
            probe(t)
        tr.update(t)
        if log is not None:
            log.append((t, len(tr.associations), tr.records()))


def test_association_after_half_of_one_second():
    tr = StreamTracker()
    log = []
    run_pair(tr, 0.0, 1.0, lambda t: 12.0, lambda t: 15.0, log=log)
    first = next(t for t, n, _ in log if n == 1)
    # within 10 deg for more than 50 % of the last second: the first update past 0.5 s after the pair appeared
    assert first == pytest.approx(0.5 + DT, abs=1e-6)
    recs = log[-1][2]
    assert len(recs) == 1 and recs[0].kind == "associated"
    r = recs[0]
    assert r.azimuth_deg == pytest.approx(15.0) and r.speaking
    assert r.var_rad2 == pytest.approx(math.radians(StreamConfig().video_sigma_deg) ** 2)
    # a pair 20 deg apart never associates
    tr2 = StreamTracker()
    log2 = []
    run_pair(tr2, 0.0, 2.0, lambda t: 0.0, lambda t: 20.0, log=log2)
    assert all(n == 0 for _, n, _ in log2)
    kinds = sorted(r.kind for r in log2[-1][2])
    assert kinds == ["auditory", "visual"]
    au = next(r for r in log2[-1][2] if r.kind == "auditory")
    assert au.var_rad2 == pytest.approx(math.radians(StreamConfig().audio_sigma_deg) ** 2) and au.var_rad2 > 10 * \
        math.radians(StreamConfig().video_sigma_deg) ** 2


def test_deassociation_3_s_after_the_voice_stops():
    tr = StreamTracker()
    log = []
    run_pair(tr, 0.0, 8.0, lambda t: 12.0, lambda t: 15.0, talking=lambda t: t <= 2.0, log=log)
    assoc = {t: n for t, n, _ in log}
    assert assoc[2.0] == 1 and assoc[round(2.0 + 3.0, 6)] == 1          # kept 3 s (the auditory stream too)
    assert assoc[round(2.0 + 3.0 + DT, 6)] == 0                         # then deassociated
    recs_quiet = next(r for t, _, r in log if t == 3.0)
    assert recs_quiet[0].kind == "associated" and not recs_quiet[0].speaking   # still who it is, not speaking
    last = log[-1][2]
    assert [r.kind for r in last] == ["visual"]                         # only the visual stream remains


def test_occluded_face_keeps_the_association_on_audio():
    tr = StreamTracker()
    log = []
    run_pair(tr, 0.0, 6.0, lambda t: 12.0, lambda t: 15.0, seen=lambda t: t <= 2.0, log=log)
    at3 = next(r for t, _, r in log if t == 3.0)
    assert at3[0].kind == "associated" and at3[0].azimuth_deg == pytest.approx(12.0)   # audio only
    assert at3[0].var_rad2 == pytest.approx(math.radians(StreamConfig().audio_sigma_deg) ** 2)
    assert {t: n for t, n, _ in log}[round(5.0 + DT, 6)] == 0


def test_deassociation_after_3_s_more_than_30_deg_apart():
    tr = StreamTracker()
    log = []
    apart_at = []

    def probe(t):   # before the update of time t: are the associated streams more than 30 deg apart?
        for a in tr.associations.values():
            if abs(tr.streams[a.auditory].azimuth_deg - tr.streams[a.visual].azimuth_deg) > 30.0:
                apart_at.append(t)
    # the voice drifts 2 deg per step from 12 to 70 deg (each event within 10 deg of its stream) and stays
    run_pair(tr, 0.0, 10.0, lambda t: min(70.0, 12.0 + max(0.0, t - 2.0) / DT * 2.0), lambda t: 15.0, log=log,
             probe=probe)
    t_end = next(t for t, n, _ in log if t > 1.0 and n == 0)
    assert apart_at and t_end - apart_at[0] == pytest.approx(3.0, abs=1e-6)
    assert sorted(r.kind for r in log[-1][2]) == ["auditory", "visual"]   # two separate streams


def test_records_bearings_and_bad_events():
    tr = StreamTracker()
    tr.add_auditory(AuditoryEvent(0.0, 170.0))
    tr.update(0.0)
    (r,) = tr.records()
    # the head turned to 90 deg in the tracker's frame: the bearing in the head frame is 80 deg
    assert r.bearing_rad(90.0) == pytest.approx(math.radians(80.0))
    assert r.bearing_rad(-170.0) == pytest.approx(math.radians(-20.0))    # wrapped through +-180
    assert r.detection_attrs()["speaking"] is True and r.detection_attrs()["stream"] == r.stream_id
    assert tr.add_auditory(AuditoryEvent(math.nan, 0.0)) is None
    assert tr.add_visual(VisualEvent(0.0, math.inf, 0.0, 0.0)) is None
    assert tr.counts["bad_event"] == 2
    with pytest.raises(ValueError, match="t_s"):
        tr.update(math.nan)
    evs = events_from_peaks(1.0, [(10.0, 4.0), (-30.0, 2.0)], head_heading_deg=175.0)
    assert [e.azimuth_deg for e in evs] == pytest.approx([-175.0, 145.0])
    assert [e.reliability for e in evs] == pytest.approx([1.0, 0.5])
