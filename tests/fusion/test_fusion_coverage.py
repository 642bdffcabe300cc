"""Coverage-aware M-of-N: a scan counts as a miss only from a sensor that could have seen the target.

Three cameras each look at their own corner of a 20 m x 20 m site (sector coverages that exclude the other
corners) and each sees one person; an acoustic array ("audible" coverage) reports the bearing of a sound
elsewhere at twice the cameras' rate. Every person is seen by one sensor of four.
"""

import math

import numpy as np
import pytest

from common.messages import Detection, Measurement, Pose2D
from fusion_server.coverage import AUDIBLE, BadCoverage, Sector, could_see, parse_coverage, sector_holds
from fusion_server.fuser import Fuser
from fusion_server.tracker_config import TrackerConfig

SIGMA_M = 0.1
SIGMA_RAD = 0.02
#: camera -> (pose (x, y, heading), the person it sees); sectors of 8 m, 60 deg
CAMERAS = {
    "cam1": ((0.0, 0.0, 0.0), (5.0, 1.0)),
    "cam2": ((20.0, 0.0, math.pi / 2), (19.0, 6.0)),
    "cam3": ((10.0, 20.0, -math.pi / 2), (10.0, 14.0)),
}
SECTOR = {"kind": "sector", "range_m": 8.0, "fov_rad": math.radians(60)}
ARRAY_POSE, SOUND_XY = (0.0, 20.0, 0.0), (2.0, 18.0)


def scenario(duration_s=3.0, cam_cover=None, array_cover=None, seed=3, t0=1000.0):
    """Measurements in time order: each camera at 10 Hz (staggered) with one person, the array at 20 Hz.
    ``cam_cover(agent)`` / ``array_cover``: the coverage dict to declare (None: declare none)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(duration_s * 10)):
        for j, (agent, (pose, xy)) in enumerate(CAMERAS.items()):
            z = np.array(xy) + rng.normal(0, SIGMA_M, 2)
            cov = cam_cover(agent) if cam_cover else None
            out.append(Measurement(agent=agent, seq=k, t=t0 + 0.1 * k + 0.03 * j, sensor=Pose2D(*pose),
                                   detections=[Detection("position", z, np.eye(2) * SIGMA_M**2)],
                                   attrs={} if cov is None else {"coverage": cov}))
    a_true = math.atan2(SOUND_XY[1] - ARRAY_POSE[1], SOUND_XY[0] - ARRAY_POSE[0]) - ARRAY_POSE[2]
    for k in range(int(duration_s * 20)):
        a = a_true + rng.normal(0, SIGMA_RAD)
        out.append(Measurement(agent="arr1", seq=k, t=t0 + 0.05 * k + 0.015, sensor=Pose2D(*ARRAY_POSE),
                               detections=[Detection("bearing", np.array([a]), np.array([[SIGMA_RAD**2]]))],
                               attrs={} if array_cover is None else {"coverage": array_cover}))
    return sorted(out, key=lambda m: (m.t, m.agent, m.seq))


def run(measurements):
    f = Fuser(TrackerConfig())
    confirmed = {}  # track id -> (time of confirmation, position then)
    for m in measurements:
        r = f.ingest(m)
        for ev in r.events:
            if ev.kind == "track_confirmed":
                tr = f.track_messages([ev.track_id])
                confirmed[ev.track_id] = (ev.t, tr[0].x[:2] if tr else None)
    return f, confirmed


def confirmed_people(confirmed):
    """Which people (by camera) got a confirmed track, with the confirmation time."""
    got = {}
    for t, xy in confirmed.values():
        for agent, (_, p) in CAMERAS.items():
            if xy is not None and math.dist(xy, p) < 0.5:
                got.setdefault(agent, t)
    return got


def test_target_seen_by_one_sensor_of_several_is_confirmed():
    ms = scenario(cam_cover=lambda a: SECTOR, array_cover={"kind": "audible"})
    f, confirmed = run(ms)
    got = confirmed_people(confirmed)
    assert sorted(got) == ["cam1", "cam2", "cam3"]
    t0 = ms[0].t
    # 3 hits of the camera's own 10 Hz scans: confirmed at its third scan (0.2 s after the first)
    for agent, t in got.items():
        assert t - t0 <= 0.2 + 0.03 * 2 + 1e-9, (agent, t - t0)
    assert len(confirmed) == 3  # one track per person, nothing else
    assert f.rejected.get("bad_coverage", 0) == 0
    live = [t for t in f.track_messages() if t.status == "confirmed"]
    assert len(live) == 3


@pytest.mark.parametrize("variant", ["whole_site", "array_not_audible", "sectors_hold_everything"])
def test_the_same_target_is_not_confirmed_when_other_sensors_count_as_misses(variant):
    """The test above can fail: the same detections, with today's whole-site behaviour (no coverage), with
    an array whose silence counts, or with camera sectors that hold every person, give no confirmed track
    (1 hit in 3 or 4 opportunities never reaches 3 of 5)."""
    cover = {
        "whole_site": (None, None),
        "array_not_audible": (lambda a: SECTOR, None),
        "sectors_hold_everything": (lambda a: {"kind": "sector", "range_m": 40.0, "fov_rad": 2 * math.pi},
                                    {"kind": "audible"}),
    }[variant]
    f, confirmed = run(scenario(cam_cover=cover[0], array_cover=cover[1]))
    assert confirmed == {}
    assert not any(t.status == "confirmed" for t in f.track_messages())
    assert f.counters()["accepted"] == 3 * 30 + 60  # every measurement was used


def test_coverage_keeps_out_of_order_processing_exact():
    """A shuffled arrival (inside the window) with coverages gives the in-order tracks exactly."""
    ms = scenario(duration_s=6.0, cam_cover=lambda a: SECTOR, array_cover={"kind": "audible"}, seed=8)
    rng = np.random.default_rng(1)
    arrival = sorted(ms, key=lambda m: m.t + (rng.uniform(0, 1.0) if rng.random() < 0.4 else 0.0))
    assert arrival != ms
    fa, fb = run(arrival)[0], run(ms)[0]
    assert fa.counters()["late"] > 20 and fa.too_late == 0
    ta = sorted(fa.track_messages(), key=lambda t: t.attrs["born"])
    tb = sorted(fb.track_messages(), key=lambda t: t.attrs["born"])
    assert [t.attrs["born"] for t in ta] == [t.attrs["born"] for t in tb] and len(ta) == 3
    for a, b in zip(ta, tb):
        assert a.status == b.status == "confirmed" and a.t == b.t and a.attrs["n_updates"] == b.attrs["n_updates"]
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.P, b.P, rtol=0, atol=1e-9)


@pytest.mark.parametrize("bad", [
    "sector", ["kind", "sector"], {"kind": "cone", "range_m": 5.0, "fov_rad": 1.0},
    {"kind": "sector", "fov_rad": 1.0}, {"kind": "sector", "range_m": -1.0, "fov_rad": 1.0},
    {"kind": "sector", "range_m": 5.0, "fov_rad": 0.0}, {"kind": "sector", "range_m": float("nan"), "fov_rad": 1.0},
    {"kind": "sector", "range_m": "far", "fov_rad": 1.0}, {"kind": "sector", "range_m": True, "fov_rad": 1.0},
    {"range_m": 5.0}, {"kind": "sector", "range_m": 10**400, "fov_rad": 1.0},
])
def test_malformed_coverage_is_counted_and_ignored(bad):
    with pytest.raises(BadCoverage):
        parse_coverage({"coverage": bad}, (0.0, 0.0, 0.0))
    # in the tracker: counted, the measurement is kept, and it behaves as whole-site (same as declaring none)
    ms = scenario(duration_s=1.5, cam_cover=lambda a: bad)
    f, confirmed = run(ms)
    assert f.rejected["bad_coverage"] == 3 * 15
    assert f.counters()["accepted"] == len(ms)
    g, confirmed_none = run(scenario(duration_s=1.5))
    assert [t.attrs["born"] for t in f.track_messages()] == [t.attrs["born"] for t in g.track_messages()]
    assert confirmed == confirmed_none == {}


def test_sector_geometry():
    pose = (1.0, 2.0, math.pi)  # looking towards -x: the sector straddles the +-pi wrap
    s = parse_coverage({"coverage": {"kind": "sector", "range_m": 5.0, "fov_rad": math.radians(90)}}, pose)
    assert s == Sector(1.0, 2.0, math.pi, 5.0, math.radians(45))
    assert sector_holds(s, -3.0, 2.0)  # straight ahead, 4 m
    assert sector_holds(s, 1.0 - 3.0, 2.0 + 2.9)  # 44 deg left of the axis
    assert sector_holds(s, 1.0 - 3.0, 2.0 - 2.9)  # 44 deg right (across the wrap)
    assert not sector_holds(s, 1.0 - 3.0, 2.0 + 3.1)  # 46 deg
    assert not sector_holds(s, -4.1, 2.0)  # 5.1 m
    assert sector_holds(s, -4.0, 2.0)  # exactly at the range
    assert not sector_holds(s, 3.0, 2.0)  # behind
    assert sector_holds(s, 1.0, 2.0)  # at the apex
    disc = parse_coverage({"coverage": {"kind": "sector", "range_m": 3.0, "fov_rad": 2 * math.pi}}, pose)
    assert could_see(disc, 3.0, 2.0) and could_see(disc, 1.0, -0.9) and not could_see(disc, 4.1, 2.0)
    far = parse_coverage({"coverage": {"kind": "sector", "range_m": math.inf, "fov_rad": 0.2}}, (0.0, 0.0, 0.0))
    assert could_see(far, 1e6, 1e4) and not could_see(far, 1e6, 2e5)
    assert parse_coverage({"coverage": {"kind": "audible"}}, pose) == AUDIBLE and not could_see(AUDIBLE, 1.0, 2.0)
    assert parse_coverage({}, pose) is None and parse_coverage(None, pose) is None and could_see(None, 1e9, 1e9)


def _slow_camera(cam2_cover, rate_hz=2.0, duration_s=20.0, seed=4, t0=1000.0):
    """cam1 at ``rate_hz`` (frame jitter 0-40 ms) sees a person; cam2 at 10 Hz sees another one elsewhere."""
    rng = np.random.default_rng(seed)
    pose1, p1 = CAMERAS["cam1"]
    pose2, p2 = CAMERAS["cam2"]
    ms = []
    for k in range(int(duration_s * rate_hz)):
        ms.append(Measurement(agent="cam1", seq=k, t=t0 + k / rate_hz + rng.uniform(0, 0.04), sensor=Pose2D(*pose1),
                              detections=[Detection("position", np.array(p1) + rng.normal(0, SIGMA_M, 2),
                                                    np.eye(2) * SIGMA_M**2)], attrs={"coverage": SECTOR}))
    for k in range(int(duration_s * 10)):
        ms.append(Measurement(agent="cam2", seq=k, t=t0 + 0.1 * k + 0.03, sensor=Pose2D(*pose2),
                              detections=[Detection("position", np.array(p2) + rng.normal(0, SIGMA_M, 2),
                                                    np.eye(2) * SIGMA_M**2)],
                              attrs={} if cam2_cover is None else {"coverage": cam2_cover}))
    return sorted(ms, key=lambda m: (m.t, m.agent, m.seq))


@pytest.mark.parametrize("rate_hz", [2.0, 2.5])
def test_a_person_seen_only_by_a_slow_camera_keeps_one_track(rate_hz):
    """A camera at 2-2.5 frames/s (a busy vision agent) gives fewer than 4 updates in 1.5 s: the clutter rule
    counts that against the opportunities to see the person (its own scans only, the other camera looks
    elsewhere), so the person keeps one confirmed track for 20 s instead of one every few seconds."""
    f, confirmed = run(_slow_camera(SECTOR, rate_hz))
    ids = [tid for tid, (_, xy) in confirmed.items() if math.dist(xy, CAMERAS["cam1"][1]) < 0.5]
    assert len(ids) == 1
    assert ids[0] in f.live_ids() and f.track_messages([ids[0]])[0].status == "confirmed"


def test_the_clutter_rule_still_ends_a_track_its_sensor_keeps_missing():
    """cam1 (10 Hz, sector holding both people) sees A in every scan for 2 s, then only in every 6th scan
    while it keeps seeing B: fewer than 4 updates in 1.5 s against 15 opportunities -> A's track is deleted
    (with a slow camera, above, the same update rate keeps the track)."""
    rng = np.random.default_rng(6)
    a, b = np.array([5.0, 1.0]), np.array([6.0, -1.5])
    cover = {"kind": "sector", "range_m": 8.0, "fov_rad": math.radians(90)}
    f = Fuser(TrackerConfig())
    lost = {}  # track id -> time of its track_lost
    for k in range(60):
        dets = [Detection("position", b + rng.normal(0, SIGMA_M, 2), np.eye(2) * SIGMA_M**2)]
        if k < 20 or k % 6 == 0:
            dets.append(Detection("position", a + rng.normal(0, SIGMA_M, 2), np.eye(2) * SIGMA_M**2))
        r = f.ingest(Measurement(agent="cam1", seq=k, t=1000.0 + 0.1 * k, sensor=Pose2D(0.0, 0.0, 0.0),
                                 detections=dets, attrs={"coverage": cover}))
        if k == 19:
            ids = {t.id: t for t in f.track_messages() if t.status == "confirmed"}
            (tid_a,) = [i for i, t in ids.items() if math.dist(t.x[:2], a) < 0.5]
        for e in r.events:
            if e.kind == "track_lost":
                lost.setdefault(e.track_id, e.t)
    assert list(lost) == [tid_a] and tid_a not in f.live_ids()
    # by the clutter rule (last full-rate update at 1001.9, then updates every 0.6 s), before the 3 s time-out
    assert 1000.0 + 1.9 + 0.6 < lost[tid_a] < 1000.0 + 1.9 + 3.0
