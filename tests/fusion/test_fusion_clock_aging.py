"""Tracks age on the server clock (Fuser.age / track_messages(now=)), offline and deterministic: coasting and
deletion without any measurement, no resurrection by an out-of-order re-run, back only with newer data."""

import numpy as np

from common.messages import Detection, Measurement, Pose2D
from fusion_server.fuser import Fuser
from fusion_server.tracker_config import TrackerConfig

COAST, DELETE, GRACE = 1.0, 3.0, 0.5


def _meas(agent, seq, t, xy=(2.0, 3.0)):
    return Measurement(agent=agent, seq=seq, t=t, sensor=Pose2D(0.0, 0.0, 0.0),
                       detections=[Detection("position", np.array(xy, float), np.eye(2) * 0.01)])


def _confirmed_fuser(t0=1000.0, n=10):
    # window 6 s: the late measurements below are ~4 s behind the server clock (the too-late horizon), still inside
    f = Fuser(TrackerConfig(coast_after_s=COAST, delete_after_s=DELETE, window_s=6.0), clock_grace_s=GRACE)
    rng = np.random.default_rng(0)
    for k in range(n):
        f.ingest(_meas("cam1", k, t0 + 0.1 * k, (2.0, 3.0) + rng.normal(0, 0.05, 2)), now=t0 + 0.1 * k)
    (tr,) = f.track_messages()
    assert tr.status == "confirmed"
    return f, tr.id, t0 + 0.1 * (n - 1)


def test_silent_track_coasts_then_is_deleted_on_the_server_clock():
    f, tid, t_last = _confirmed_fuser()
    tr = f.track_messages(now=t_last + 0.25)[0]
    assert tr.status == "confirmed" and abs(tr.attrs["age_s"] - 0.25) < 1e-9
    assert f.track_messages(now=t_last + COAST + GRACE - 1e-6)[0].status == "confirmed"
    tr = f.track_messages(now=t_last + COAST + GRACE + 1e-6)[0]
    assert tr.status == "coasting" and tr.t == t_last  # the state is still the last one
    assert f.track_messages()[0].status == "confirmed"  # the measurement clock alone knows nothing new
    assert f.age(t_last + DELETE + GRACE - 1e-6).deleted == []
    r = f.age(t_last + DELETE + GRACE + 0.05)
    assert [t.id for t in r.deleted] == [tid] and r.deleted[0].status == "deleted"
    assert r.deleted[0].t == t_last + DELETE + GRACE + 0.05
    assert [(e.kind, e.track_id) for e in r.events] == [("track_lost", tid)]
    assert f.live_ids() == [] and f.track_messages() == [] and f.counters()["live_tracks"] == 0
    assert f.age(t_last + 10.0).deleted == []  # deleted once


def test_out_of_order_rerun_does_not_resurrect_a_clock_deleted_track():
    f, tid, t_last = _confirmed_fuser()
    now = t_last + DELETE + GRACE + 0.1
    assert [t.id for t in f.age(now).deleted] == [tid]
    # a late measurement (older than the track's last update) re-runs the window and updates the track there
    r = f.ingest(_meas("cam2", 0, t_last - 0.35), now=now)
    assert r.status == "late"
    assert r.changed == [] and r.deleted == [] and not any(e.kind == "track_lost" for e in r.events)
    assert f.live_ids() == [] and f.track_messages(now=now) == []
    # newer data, but already too old by the server clock: still not back
    r = f.ingest(_meas("cam1", 100, t_last + 0.05), now=now)  # age 3.55 s > 3.5 s
    assert r.changed == [] and f.live_ids() == []
    assert tid not in f.live_ids()  # (and the tracker's clutter rule, < 4 updates in 1.5 s, ends it anyway)


def test_a_clock_deleted_entity_track_comes_back_with_newer_data():
    """The robot's entity track (no clutter rule): silent beyond entity_delete_after_s + grace -> deleted; a
    re-run with older data leaves it deleted; its next fresh measurement brings the same track back."""
    cfg = TrackerConfig(entity_delete_after_s=2.0, window_s=3.0)
    f = Fuser(cfg, clock_grace_s=GRACE)
    robot = lambda k, t: Measurement(agent="robot", seq=k, t=t, sensor=Pose2D(0.0, 0.0, 0.0),  # noqa: E731
                                     detections=[Detection("position", np.array([1.0, 1.0]), np.eye(2) * 0.01,
                                                           entity="robot")])
    for k in range(5):
        f.ingest(robot(k, 10.0 + 0.1 * k), now=10.0 + 0.1 * k)
    (tr,) = f.track_messages()
    tid, t_last = tr.id, 10.4
    now = t_last + 2.0 + GRACE + 0.1
    r = f.age(now)
    assert [t.id for t in r.deleted] == [tid] and [e.kind for e in r.events] == ["track_lost"]
    r = f.ingest(robot(50, t_last - 0.05), now=now)  # late, older than its last update: re-run, stays deleted
    assert r.status == "late" and r.changed == [] and f.live_ids() == []
    r = f.ingest(robot(51, now), now=now)  # fresh
    assert r.changed == [tid] and f.live_ids() == [tid]
    assert f.track_messages(now=now)[0].attrs["age_s"] == 0.0
    r = f.age(now + 2.0 + GRACE + 0.01)
    assert [t.id for t in r.deleted] == [tid] and [e.kind for e in r.events] == ["track_lost"]  # reported again


def test_tracker_deletion_after_a_clock_deletion_is_not_published_twice():
    f, tid, t_last = _confirmed_fuser()
    f.age(t_last + DELETE + GRACE + 0.1)
    # measurements elsewhere resume: the tracker itself now deletes the track on the measurement clock
    r = f.ingest(_meas("cam2", 0, t_last + DELETE + 0.2, (15.0, 15.0)), now=t_last + DELETE + 0.2)
    assert r.deleted == [] and not any(e.kind == "track_lost" and e.track_id == tid for e in r.events)
    assert tid not in f.live_ids()


def test_replay_without_clock_ages_on_the_measurement_clock_as_before():
    f, tid, t_last = _confirmed_fuser()
    r = f.ingest(_meas("cam2", 0, t_last + COAST + 0.1, (15.0, 15.0)))
    assert f.track_messages([tid])[0].status == "coasting"  # tracker's own coast time, no grace
    assert abs(f.track_messages([tid])[0].attrs["age_s"] - (COAST + 0.1)) < 1e-9
    r = f.ingest(_meas("cam2", 1, t_last + DELETE + 0.1, (15.0, 15.0)))
    assert [t.id for t in r.deleted] == [tid]


def test_positions_outside_the_site_are_refused_and_counted_the_rest_kept():
    from fusion_server.site_area import signed_distance_m

    room = [(0.0, 0.0), (8.0, 0.0), (8.0, 6.0), (0.0, 6.0)]
    d = signed_distance_m(np.array([[4.0, 3.0], [-0.4, 5.2], [9.0, 7.0], [8.0, 1.0]]), np.array(room))
    assert np.allclose(d, [-3.0, 0.4, np.hypot(1.0, 1.0), 0.0])
    f = Fuser(TrackerConfig(site_polygon_m=room, site_margin_m=0.5))
    for k in range(6):  # a person inside and a phantom 1.5 m behind the wall, in every scan
        m = Measurement(agent="cam1", seq=k, t=100.0 + 0.1 * k, sensor=Pose2D(5.5, 2.5, 0.0), detections=[
            Detection("position", np.array([1.2, 4.6]), np.eye(2) * 0.03**2),
            Detection("position", np.array([-1.5, 5.24]), np.eye(2) * 0.09**2)])
        f.ingest(m)
    assert f.rejected["outside_site"] == 6
    assert [tuple(np.round(t.x[:2], 1)) for t in f.track_messages()] == [(1.2, 4.6)]
    # just outside the wall but within its uncertainty (3 sigma + margin): kept
    g = Fuser(TrackerConfig(site_polygon_m=room, site_margin_m=0.5))
    g.ingest(Measurement(agent="cam1", seq=0, t=1.0, sensor=Pose2D(5.5, 2.5, 0.0),
                         detections=[Detection("position", np.array([-0.6, 3.0]), np.eye(2) * 0.05**2)]))
    assert g.rejected["outside_site"] == 0 and len(g.track_messages()) == 1
