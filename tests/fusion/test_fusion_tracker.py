"""Multi-target behaviour against simulator ground truth and geometry."""

import math

import numpy as np
from scipy.stats import chi2

from common.messages import Detection, Measurement, Pose2D
from fusion_server.fuser import Fuser
from fusion_server.scenario import SensorSpec, crossing_paths, generate
from fusion_server.score import score
from fusion_server.triangulation import triangulate
from fusion_server.tracker_config import TrackerConfig


def _replay(measurements, cfg=None):
    f = Fuser(cfg or TrackerConfig())
    out, events = [], []
    for m in measurements:
        r = f.ingest(m)
        out += f.track_messages(r.changed) + r.deleted
        events += r.events
    return f, out, events


def test_two_crossing_targets_keep_their_ids():
    sensors = [
        SensorSpec("cam1", "position", 10.0, 0.2, (0.0, 0.0, 0.0), 0.95, 0.3),
        SensorSpec("mic1", "position", 4.0, 0.5, (10.0, 20.0, 0.0), 0.9, 0.3),
    ]
    sc = generate(2, 12.0, sensors=sensors, seed=4, paths=crossing_paths(12.0), late_fraction=0.4)
    f, out, _ = _replay(sc.measurements)
    res = score(sc.truth, out)
    assert res["track_switches"] == 0
    assert res["gospa_mean_m"] < 0.8
    assert max(res["rmse_m"].values()) < 0.25
    confirmed = {t.id for t in out if t.status == "confirmed"}
    assert len(confirmed) == 2


def test_two_bearing_sensors_triangulate_a_static_target_within_its_covariance():
    truth = np.array([6.0, 4.0])
    s1, s2 = (0.0, 0.0, 0.3), (12.0, 0.0, 2.5)
    sig = 0.01
    rng = np.random.default_rng(2)
    f = Fuser()
    t0 = 500.0
    for k in range(60):
        for agent, s, dt in (("arr1", s1, 0.0), ("arr2", s2, 0.05)):
            a = math.atan2(truth[1] - s[1], truth[0] - s[0]) - s[2] + rng.normal(0, sig)
            a = math.atan2(math.sin(a), math.cos(a))
            f.ingest(Measurement(agent=agent, seq=k, t=t0 + 0.1 * k + dt, sensor=Pose2D(*s),
                                 detections=[Detection("bearing", np.array([a]), np.array([[sig**2]]))]))
    tracks = f.track_messages()
    assert len(tracks) == 1
    tr = tracks[0]
    assert tr.status == "confirmed" and tr.sources == ["arr1", "arr2"]
    e = tr.x[:2] - truth
    d2 = float(e @ np.linalg.solve(tr.P[:2, :2], e))
    assert d2 < chi2.ppf(0.999, 2)
    assert np.sqrt(np.trace(tr.P[:2, :2])) < 0.1  # and it converged to something useful


def test_triangulate_geometry():
    p, r1, r2 = triangulate((0.0, 0.0), math.atan2(4, 6), (12.0, 0.0), math.atan2(4, -6))
    np.testing.assert_allclose(p, [6.0, 4.0], atol=1e-12)
    assert r1 > 0 and r2 > 0


def test_garbage_among_good_measurements_is_counted_and_tracking_continues():
    sensors = [SensorSpec("cam1", "position", 10.0, 0.2, (0.0, 0.0, 0.0), 1.0, 0.0)]
    sc = generate(1, 10.0, sensors=sensors, seed=9, late_fraction=0.0)
    good = sc.measurements
    t = good[5].t
    P = Pose2D(0.0, 0.0, 0.0)

    def meas(i, dets, **kw):
        return Measurement(agent="bad", seq=i, t=kw.pop("t", t + 0.001 * i), sensor=kw.pop("sensor", P),
                           detections=dets, **kw)

    eye = np.eye(2)
    garbage = [
        meas(0, [Detection("position", np.array([np.nan, 1.0]), eye)]),
        meas(1, [Detection("position", np.array([1.0, 1.0]), np.array([[1.0, 0.0], [0.0, -1.0]]))]),
        meas(2, [Detection("lidar", np.array([1.0, 1.0]), eye)]),
        meas(3, [Detection("position", np.array([1.0, 1.0, 1.0]), eye)]),
        meas(4, [Detection("position", np.array([1.0, 1.0]), np.ones((3, 3)))]),
        meas(5, [Detection("position", np.array([1.0, 1.0]), np.array([[1.0, 2.0], [0.0, 1.0]]))]),
        meas(6, [Detection("position", np.array([1e12, 1.0]), eye)]),
        meas(7, [Detection("bearing", np.array([0.3]), np.array([[np.inf]]))]),
        meas(8, [Detection("position", "abc", eye)]),
        meas(9, [], t=float("nan")),
        meas(10, [], sensor=Pose2D(float("nan"), 0.0, 0.0)),
        meas(11, [Detection("relpos", np.array([1.0, 1.0]), eye)], sensor_cov=np.ones((2, 2))),
        "not a measurement",
        None,
    ]
    stream = good[:5] + garbage + good[5:]
    f, out, _ = _replay(stream)
    rej = f.rejected
    assert rej["non_finite"] == 4  # nan z, inf R, nan t, nan sensor pose
    assert rej["not_spd"] == 2
    assert rej["unknown_kind"] == 1
    assert rej["bad_shape"] == 3  # z (3,), R (3, 3), sensor_cov (2, 2)
    assert rej["bad_value"] == 1
    assert rej["wrong_type"] == 1
    assert rej["unexpected_type"] == 2
    f_clean, out_clean, _ = _replay(good)
    res, res_clean = score(sc.truth, out), score(sc.truth, out_clean)
    assert res["track_switches"] == 0
    assert abs(res["gospa_mean_m"] - res_clean["gospa_mean_m"]) < 0.05
    assert len([t for t in f.track_messages() if t.status == "confirmed"]) == 1


def test_known_entity_gets_its_own_track_never_an_intruder_track():
    f = Fuser()
    for k in range(30):
        t = 100.0 + 0.1 * k
        dets = [
            Detection("position", np.array([2.0 + 0.1 * k, 2.0]), np.eye(2) * 0.01, entity="robot"),
            Detection("position", np.array([2.0 + 0.1 * k, 2.05]), np.eye(2) * 0.01),  # intruder next to it
        ]
        f.ingest(Measurement(agent="cam1", seq=k, t=t, sensor=Pose2D(0, 0, 0), detections=dets))
    tracks = f.track_messages()
    robot = [t for t in tracks if t.entity == "robot"]
    intruders = [t for t in tracks if t.entity is None]
    assert len(robot) == 1 and len(intruders) == 1
    assert robot[0].x[1] < intruders[0].x[1]  # each followed its own detections
    assert abs(robot[0].x[1] - 2.0) < 0.02 and abs(intruders[0].x[1] - 2.05) < 0.02


def test_relpos_from_moving_robot_is_converted_with_pose_and_uncertainty():
    f = Fuser()
    target = np.array([5.0, 3.0])
    pose = (2.0, 1.0, math.pi / 2)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    zs = np.array([[c, s], [-s, c]]) @ (target - pose[:2])  # target in the robot frame
    cov = np.diag([0.01, 0.01, 0.001])
    for k in range(10):
        f.ingest(Measurement(agent="robot1", seq=k, t=10.0 + 0.1 * k, sensor=Pose2D(*pose),
                             detections=[Detection("relpos", zs, np.eye(2) * 0.0025)], sensor_cov=cov))
    tr = f.track_messages()[0]
    np.testing.assert_allclose(tr.x[:2], target, atol=1e-9)
    assert tr.attrs["kinds"] == ["position"]


def test_attributes_accumulate_and_identify_event():
    f = Fuser(TrackerConfig(identify_score=0.8))
    events = []
    for k in range(10):
        attrs = {"colours": [[200, 10, 10], [10, 200, 10], [10, 10, 200 + (k % 2) * 10]],
                 "speaker": "alice" if k < 8 else "bob", "speaker_score": 0.5 + 0.05 * k}
        r = f.ingest(Measurement(agent="cam1" if k % 2 else "mic1", seq=k, t=1.0 + 0.1 * k, sensor=Pose2D(0, 0, 0),
                                 detections=[Detection("position", np.array([1.0, 1.0]), np.eye(2) * 0.01, attrs)]))
        events += r.events
    tr = f.track_messages()[0]
    assert tr.attrs["colours"] == [[200, 10, 10], [10, 200, 10], [10, 10, 205]]
    assert tr.attrs["speaker"] == "alice" and abs(tr.attrs["speaker_score"] - 0.85) < 1e-12
    assert tr.sources == ["cam1", "mic1"]
    kinds = [e.kind for e in events]
    assert kinds.count("track_started") == 1 and kinds.count("track_confirmed") == 1
    assert kinds.count("identified") == 1


def test_track_is_coasted_then_deleted_with_event():
    cfg = TrackerConfig(coast_after_s=0.5, delete_after_s=1.5)
    f = Fuser(cfg)
    for k in range(10):
        f.ingest(Measurement(agent="cam1", seq=k, t=1.0 + 0.1 * k, sensor=Pose2D(0, 0, 0),
                             detections=[Detection("position", np.array([1.0, 1.0]), np.eye(2) * 0.01)]))
    far = lambda k, t: Measurement(agent="cam2", seq=k, t=t, sensor=Pose2D(0, 0, 0),  # noqa: E731
                                   detections=[Detection("position", np.array([15.0, 15.0]), np.eye(2) * 0.01)])
    f.ingest(far(0, 2.6))
    assert f.track_messages([1])[0].status == "coasting"
    r = f.ingest(far(1, 3.5))
    assert [t.id for t in r.deleted] == [1] and r.deleted[0].status == "deleted"
    assert any(e.kind == "track_lost" and e.track_id == 1 for e in r.events)


def test_many_walkers_fused_beats_best_single_sensor():
    sc = generate(6, 20.0, seed=21)
    _, out, _ = _replay(sc.measurements)
    fused = score(sc.truth, out)
    best_single = min(
        np.mean(list(score(sc.truth, _replay([m for m in sc.measurements if m.agent == s.agent])[1])["rmse_m"].values()))
        for s in sc.sensors
    )
    assert np.mean(list(fused["rmse_m"].values())) <= 0.9 * best_single
    assert fused["gospa_mean_m"] < 1.0


def test_gated_pairs_forming_a_matching_are_what_linear_sum_assignment_picks():
    """The tracker skips linear_sum_assignment when the gated pairs already form a matching; scipy must
    pick exactly those pairs (and in the same row order) on the tracker's cost."""
    from scipy.optimize import linear_sum_assignment

    from fusion_server.tracker import _BIG, _TENTATIVE

    rng = np.random.default_rng(5)
    for _ in range(200):
        N, M = rng.integers(1, 15, size=2)
        k = int(rng.integers(0, min(N, M) + 1))
        rows, cols = rng.choice(N, k, replace=False), rng.choice(M, k, replace=False)
        gate = np.zeros((N, M), bool)
        gate[rows, cols] = True
        d2 = rng.uniform(0, 9.2, (N, M))
        logdet = rng.uniform(-10, 3, (N, M))
        tent = np.where(rng.random(N) < 0.3, _TENTATIVE, 0.0)
        ti, di = linear_sum_assignment(np.where(gate, d2 + logdet + tent[:, None], _BIG))
        ok = gate[ti, di]
        want_t, want_d = np.nonzero(gate)
        np.testing.assert_array_equal(ti[ok], want_t)
        np.testing.assert_array_equal(di[ok], want_d)


def test_duplicate_merge_prefilter_keeps_every_pair_the_full_test_accepts():
    """The plain-float prefilter of _merge_duplicates (D_i^2 <= d^2 S_ii) never drops a pair that the full
    4-dof chi-square test accepts: merges equal those of the test over all pairs closer than 3 m (L1)."""
    from fusion_server.tracker import TrackerCore, TrackerState, TrackMeta

    core = TrackerCore(TrackerConfig())
    rng = np.random.default_rng(9)
    n_merged = 0
    for trial in range(60):
        n = 8
        X = np.column_stack([rng.uniform(0, 3, (n, 2)), rng.normal(0, 0.3, (n, 2))])
        A = rng.normal(size=(n, 4, 4)) * rng.uniform(0.05, 0.6)
        P = A @ np.swapaxes(A, 1, 2) + 0.01 * np.eye(4)
        meta = [TrackMeta(i + 1, "confirmed", None, float(i), float(i)) for i in range(n)]
        st = TrackerState(t=10.0, X=X.copy(), P=P.copy(), meta=meta)
        core._merge_duplicates(st)
        dropped = {m.id for m, *_ in st.deleted}
        # reference: the test on every pair within 3 m (L1), older keeps, in pair order
        want = set()
        for a in range(n):
            for b in range(a + 1, n):
                D = X[b] - X[a]
                if np.abs(D[:2]).sum() >= 3.0:
                    continue
                if D @ np.linalg.solve(P[a] + P[b], D) < core.gamma_merge and a + 1 not in want and b + 1 not in want:
                    want.add(b + 1)  # b is younger (later t_start)
        assert dropped == want
        n_merged += len(want)
    assert n_merged > 10  # the scenario does exercise merging


def test_another_agents_robot_label_far_from_the_robot_is_refused_the_robots_own_pose_is_believed():
    f = Fuser()
    own = lambda k, xy: Measurement(agent="robot", seq=k, t=100.0 + 0.1 * k, sensor=Pose2D(0, 0, 0),  # noqa: E731
                                    detections=[Detection("position", np.array(xy), np.eye(2) * 0.01, entity="robot")])
    for k in range(10):
        f.ingest(own(k, (2.0, 2.0)))
    (rb,) = [t for t in f.track_messages() if t.entity == "robot"]
    for k in range(5):  # cam9 says the robot is 4.9 m away
        r = f.ingest(Measurement(agent="cam9", seq=k, t=101.0 + 0.05 * k, sensor=Pose2D(0, 0, 0),
                                 detections=[Detection("position", np.array([6.9, 2.0]), np.eye(2) * 0.01,
                                                       entity="robot")]))
        if k == 0:
            assert [e.kind for e in r.events] == ["entity_refused"] and "cam9" in r.events[0].text
    (rb2,) = [t for t in f.track_messages() if t.entity == "robot"]
    assert rb2.id == rb.id and abs(rb2.x[0] - 2.0) < 0.05 and f.rejected["entity_refused"] == 5
    # a camera's label where the robot is: used; the robot's own pose after a real move: believed at once
    f.ingest(Measurement(agent="cam1", seq=0, t=101.3, sensor=Pose2D(0, 0, 0),
                         detections=[Detection("position", np.array([2.02, 2.0]), np.eye(2) * 0.01, entity="robot")]))
    f.ingest(own(20, (4.0, 2.0)))
    (rb3,) = [t for t in f.track_messages() if t.entity == "robot"]
    assert f.rejected["entity_refused"] == 5 and rb3.x[0] > 3.0
