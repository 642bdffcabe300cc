"""Out-of-sequence delivery within the window gives exactly the in-order result; too late changes nothing."""

import math

import numpy as np
import pytest

from common.messages import Detection, Measurement, Pose2D
from fusion_server.fuser import Fuser
from fusion_server.scenario import SensorSpec, generate
from fusion_server.tracker_config import TrackerConfig


def _run(measurements, cfg=None):
    f = Fuser(cfg or TrackerConfig())
    for m in measurements:
        f.ingest(m)
    return f


def _assert_same_tracks(fa: Fuser, fb: Fuser, tol=1e-9):
    """Same tracks: same births (ids are labels of births and may differ), states to ``tol``."""
    ta = sorted(fa.track_messages(), key=lambda t: t.attrs["born"])
    tb = sorted(fb.track_messages(), key=lambda t: t.attrs["born"])
    assert [t.attrs["born"] for t in ta] == [t.attrs["born"] for t in tb]
    assert [t.status for t in ta] == [t.status for t in tb]
    assert len(ta) > 0
    for a, b in zip(ta, tb):
        assert a.t == b.t
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=tol)
        np.testing.assert_allclose(a.P, b.P, rtol=0, atol=tol)
        assert a.sources == b.sources


SENSORS = {
    "position": [
        SensorSpec("cam1", "position", 10.0, 0.25, (0.0, 0.0, 0.0), 0.95, 0.5),
        SensorSpec("cam2", "position", 5.0, 0.4, (20.0, 0.0, math.pi / 2), 0.9, 0.5),
        SensorSpec("mic1", "position", 2.0, 0.7, (10.0, 20.0, -math.pi / 2), 0.85, 0.5),
    ],
    "bearing": [
        SensorSpec("cam1", "position", 5.0, 0.3, (0.0, 0.0, 0.0), 0.95, 0.0),
        SensorSpec("arr1", "bearing", 8.0, 0.02, (0.0, 10.0, 0.0), 0.95, 0.3),
        SensorSpec("arr2", "bearing", 4.0, 0.03, (20.0, 10.0, math.pi), 0.9, 0.3),
    ],
}


@pytest.mark.parametrize("kind", ["position", "bearing"])
@pytest.mark.parametrize("n_targets", [1, 4])
def test_shuffled_within_window_equals_sorted(kind, n_targets):
    sc = generate(n_targets, 12.0, sensors=SENSORS[kind], seed=11 + n_targets, late_fraction=0.5,
                  max_extra_delay_s=1.5)
    arrival = sc.measurements
    in_time = sorted(arrival, key=lambda m: (m.t, m.agent, m.seq))
    assert [m.seq for m in arrival] != [m.seq for m in in_time]  # really out of order
    fa, fb = _run(arrival), _run(in_time)
    assert fa.counters()["late"] > 10 and fa.too_late == 0
    _assert_same_tracks(fa, fb)
    if kind == "bearing":
        assert any("bearing" in t.attrs["kinds"] for t in fa.track_messages())


def test_random_shuffle_inside_window_equals_sorted():
    """Arbitrary permutation (not just delays) as long as every lateness is inside the window."""
    sc = generate(3, 8.0, sensors=SENSORS["position"], seed=5, late_fraction=0.0)
    ms = sorted(sc.measurements, key=lambda m: (m.t, m.agent, m.seq))
    rng = np.random.default_rng(0)
    # shuffle within blocks of 2 s (window 3 s), so nothing is ever too late
    blocks = {}
    for m in ms:
        blocks.setdefault(int((m.t - ms[0].t) // 2.0), []).append(m)
    shuffled = []
    for k in sorted(blocks):
        b = blocks[k]
        shuffled += [b[i] for i in rng.permutation(len(b))]
    fa, fb = _run(shuffled), _run(ms)
    assert fa.too_late == 0
    _assert_same_tracks(fa, fb)


def _pos_meas(agent, seq, t, z, sigma=0.2):
    return Measurement(agent=agent, seq=seq, t=t, sensor=Pose2D(0.0, 0.0, 0.0),
                       detections=[Detection("position", np.array(z, float), np.eye(2) * sigma**2)])


def test_too_late_is_counted_and_changes_nothing():
    cfg = TrackerConfig(window_s=1.0)
    f = Fuser(cfg)
    t0 = 1000.0
    for k in range(40):
        f.ingest(_pos_meas("cam", k, t0 + 0.1 * k, [1.0 + 0.13 * k, 2.0]))
    before = f.track_messages()
    assert before and before[0].status == "confirmed"
    res = f.ingest(_pos_meas("cam2", 0, t0 + 2.0, [5.0, 5.0]))  # 1.9 s behind the newest (t0 + 3.9)
    assert res.status == "too_late"
    assert f.too_late == 1 and f.rejected["too_late"] == 1
    after = f.track_messages()
    assert len(after) == len(before)
    for a, b in zip(before, after):
        assert a.id == b.id and a.t == b.t and a.status == b.status
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.P, b.P)
    # a late one inside the window is applied (and changes the state)
    res = f.ingest(_pos_meas("cam2", 1, t0 + 3.5, [1.0 + 0.13 * 35 + 0.3, 2.0]))
    assert res.status == "late"
    assert not np.array_equal(f.track_messages()[0].x, before[0].x)


def test_duplicate_is_rejected():
    f = Fuser()
    m = _pos_meas("cam", 0, 10.0, [1.0, 1.0])
    f.ingest(m)
    assert f.ingest(m).status == "duplicate"
    assert f.rejected["duplicate"] == 1


def test_batched_ingestion_equals_one_by_one():
    sc = generate(4, 10.0, sensors=SENSORS["position"], seed=8, late_fraction=0.4)
    fa = _run(sc.measurements)
    fb = Fuser()
    ms = sc.measurements
    for i in range(0, len(ms), 7):
        fb.ingest_many(ms[i : i + 7])
    _assert_same_tracks(fa, fb)
    assert fb.counters()["rollbacks"] < fa.counters()["rollbacks"]


def test_track_ids_are_never_reused_across_rollbacks():
    sc = generate(6, 15.0, seed=2, late_fraction=0.5)  # default sensors, with clutter
    f = Fuser()
    born: dict[int, list] = {}
    reacquired: set[int] = set()
    moved = 0
    for m in sc.measurements:
        r = f.ingest(m)
        reacquired.update(e.track_id for e in r.events if e.kind == "track_reacquired")
        for t in f.track_messages(r.changed) + r.deleted:
            first = born.setdefault(t.id, t.attrs["born"])
            if first != t.attrs["born"]:
                # an id passes to another birth only as the same target's: a re-run moved its birth to an
                # earlier (late-arriving) detection (TrackerCore.prior_id), or track continuation
                assert t.attrs["born"][0] <= first[0] or t.id in reacquired, (t.id, first, t.attrs["born"])
                moved += 1
    assert f.counters()["rollbacks"] > 50 and len(born) > 20
