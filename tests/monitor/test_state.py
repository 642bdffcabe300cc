"""MonitorState: decoded messages in, JSON view and diffs out (checked against geometry and a replay)."""

import copy
import json
import math

import numpy as np
import pytest

from common.messages import (AgentStatus, ClockState, Detection, Event, GroundTruth, Image, Measurement, Pose2D,
                             RobotReply, Track, TruthObject)
from fusion_server.monitor.state import CHI2_2DOF_95, MonitorState, apply_update, ellipse_from_cov

JPEG = b"\xff\xd8\xff\xe0" + b"\x00" * 20 + b"\xff\xd9"


def _track(tid, t, x, y, vx=0.0, vy=0.0, status="confirmed", P=None, **kw):
    P = np.diag([0.04, 0.09, 0.1, 0.1]) if P is None else P
    return Track(id=tid, t=t, x=np.array([x, y, vx, vy]), P=P, status=status, **kw)


def test_ellipse_axes_match_eigen_and_95pct_coverage():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(2, 2))
    P = A @ A.T + 0.1 * np.eye(2)
    a, b, ang = ellipse_from_cov(P)
    lam = np.linalg.eigvalsh(P)
    assert a == pytest.approx(math.sqrt(CHI2_2DOF_95 * lam[1]), rel=1e-12)
    assert b == pytest.approx(math.sqrt(CHI2_2DOF_95 * lam[0]), rel=1e-12)
    # Independent check: the fraction of Gaussian samples inside the drawn ellipse is 95 %.
    s = rng.multivariate_normal([0, 0], P, size=200_000)
    c, sn = math.cos(ang), math.sin(ang)
    u = c * s[:, 0] + sn * s[:, 1]
    v = -sn * s[:, 0] + c * s[:, 1]
    inside = np.mean((u / a) ** 2 + (v / b) ** 2 <= 1.0)
    assert inside == pytest.approx(0.95, abs=0.003)


def test_ellipse_axis_aligned():
    a, b, ang = ellipse_from_cov(np.diag([1.0, 4.0]))
    assert a == pytest.approx(2 * math.sqrt(CHI2_2DOF_95))
    assert b == pytest.approx(math.sqrt(CHI2_2DOF_95))
    assert abs(math.cos(ang)) < 1e-12  # major axis along y


def test_track_update_trail_and_robot_path():
    st = MonitorState(trail_min_step_m=0.1)
    st.on_track(_track(1, 100.0, 1.0, 2.0, attrs={"colours": [[255, 0, 0], [0, 255, 0], [1, 2, 3]],
                                                   "speaker": "alice"}), 100.01)
    st.on_track(_track(1, 100.1, 1.05, 2.0), 100.11)  # moved < 0.1 m: no trail point
    st.on_track(_track(1, 100.2, 1.5, 2.0), 100.21)
    st.on_track(_track(7, 100.2, 5.0, 5.0, vx=1.0, entity="robot", status="confirmed"), 100.21)
    snap = st.snapshot()
    t1 = snap["tracks"]["1"]
    assert t1["trail"] == [[1.0, 2.0], [1.5, 2.0]]
    assert t1["x_m"] == 1.5
    assert snap["tracks"]["7"]["entity"] == "robot"
    assert snap["tracks"]["7"]["heading_rad"] == pytest.approx(0.0)
    assert snap["robot_path"] == [[5.0, 5.0]]
    json.dumps(snap)  # JSON-ready
    ups = st.drain()
    assert [u["type"] for u in ups] == ["track"] * 4
    assert ups[0]["data"]["colours"][0] == [255, 0, 0]


def test_deleted_and_expired_tracks_removed():
    st = MonitorState(track_timeout_s=2.0)
    st.on_track(_track(1, 10.0, 0, 0), 10.0)
    st.on_track(_track(2, 10.0, 1, 1), 10.0)
    st.on_track(_track(1, 10.5, 0, 0, status="deleted"), 10.5)
    assert set(st.snapshot()["tracks"]) == {"2"}
    st.expire(12.5)
    snap = st.snapshot()
    assert snap["tracks"] == {}
    assert snap["lost"]["1"]["status"] == "lost" and snap["lost"]["2"]["trail"] == [[1.0, 1.0]]
    types = [u["type"] for u in st.drain()]
    assert types.count("track_del") == 2


def test_bad_messages_counted_not_raised():
    st = MonitorState()
    st.on_track(object(), 1.0)
    st.on_track(_track(1, float("nan"), 0, 0), 1.0)
    st.on_measurement(Measurement(agent="a", seq=1, t=1.0, sensor=Pose2D(0, 0, 0),
                                  detections=[Detection("position", np.array([1.0]), np.eye(1)),
                                              Detection("sonar", np.array([1.0]), np.eye(1))]), 1.0)
    st.on_image(Image(agent="cam", t=1.0, kind="thumbnail", jpeg=b"PNG...", width=1, height=1), 1.0)
    assert st.rejected == {"track_malformed": 2, "detection_malformed": 1, "detection_kind_unknown": 1,
                           "image_not_jpeg": 1}
    assert st.snapshot()["tracks"] == {}


def test_measurement_bearing_site_angle_and_relpos_transform():
    st = MonitorState()
    h = math.radians(30)
    m = Measurement(agent="mic1", seq=3, t=5.0, sensor=Pose2D(2.0, 1.0, h),
                    detections=[Detection("bearing", np.array([0.5]), np.array([[0.01]]))])
    st.on_measurement(m, 5.01)
    d = st.snapshot()["meas"]["mic1"]["detections"][0]
    assert d["angle_site_rad"] == pytest.approx(h + 0.5)
    assert d["sigma_rad"] == pytest.approx(0.1)
    # relpos 1 m ahead of a sensor at (2,1) facing +y -> (2,2) in the site frame; R rotates with it.
    m2 = Measurement(agent="robot1", seq=1, t=5.0, sensor=Pose2D(2.0, 1.0, math.pi / 2),
                     detections=[Detection("relpos", np.array([1.0, 0.0]), np.diag([0.04, 0.01]))])
    st.on_measurement(m2, 5.01)
    d2 = st.snapshot()["meas"]["robot1"]["detections"][0]
    assert (d2["x_m"], d2["y_m"]) == pytest.approx((2.0, 2.0))
    a, b, ang = d2["ellipse"]
    assert a == pytest.approx(0.2 * math.sqrt(CHI2_2DOF_95)) and abs(math.sin(ang)) == pytest.approx(1.0)


def test_agents_liveliness_status_and_rate():
    st = MonitorState(rate_window_s=5.0, agent_update_period_s=0.5)
    st.on_alive("cam1", True, 0.0)
    for i in range(50):  # 10 Hz for 5 s
        st.on_measurement(Measurement(agent="cam1", seq=i, t=0.1 * i, sensor=Pose2D(0, 0, 0), detections=[]),
                          0.1 * i + 0.05)
    row = st.snapshot()["agents"]["cam1"]
    assert row["online"] is True
    assert row["rate_hz"] == pytest.approx(10.0, abs=0.21)
    st.on_status(AgentStatus(agent="cam1", role="vision", t=5.0,
                             clock=ClockState(synced=True, offset_s=0.0021, delay_s=0.001),
                             rejected={"schema": 3}), 5.0)
    st.on_alive("cam1", False, 6.0)
    row = st.snapshot()["agents"]["cam1"]
    assert row["online"] is False and row["clock_offset_s"] == pytest.approx(0.0021)
    assert row["clock_synced"] is True and row["rejected"] == {"schema": 3} and row["role"] == "vision"
    ups = [u for u in st.drain() if u["type"] == "agent"]
    assert ups[-1]["data"]["online"] is False
    assert len(ups) < 20  # throttled: 50 measurements did not make 50 agent rows


def test_command_reply_lifecycle_and_events():
    st = MonitorState()
    st.on_command_sent("r1", "goto_track", {"track_id": 4}, "alice", "robot1", 10.0)
    st.on_reply(RobotReply(request_id="r1", t=10.1, state="accepted"), 10.1)
    st.on_reply(RobotReply(request_id="r1", t=10.5, state="running", progress=0.5), 10.5)
    st.on_reply(RobotReply(request_id="r1", t=11.0, state="done", detail="arrived"), 11.0)
    snap = st.snapshot()
    c = snap["commands"]["r1"]
    assert c["state"] == "done" and c["operator"] == "alice" and c["detail"] == "arrived"
    # only the outcome is a local timeline entry (sent: the monitor's bus Event; accepted: the robot's)
    assert [(e["kind"], e["track_id"], e["text"]) for e in snap["events"]] == [
        ("robot_command", 4, "goto_track done: arrived")]
    st.on_event(Event(t=12.0, kind="identified", track_id=4, text="alice"), 12.0)
    assert st.snapshot()["events"][-1]["kind"] == "identified"


def test_image_kept_for_http_and_score():
    st = MonitorState()
    st.on_image(Image(agent="robot1", t=1.0, kind="closeup", jpeg=JPEG, width=64, height=48,
                      attrs={"match_score": 0.83, "track_id": 2}), 1.0)
    st.on_image(Image(agent="robot1", t=2.0, kind="closeup", jpeg=JPEG + b"x", width=64, height=48), 2.0)
    img = st.snapshot()["images"]["robot1/closeup"]
    assert img["seq"] == 2 and img["url"] == "/api/image/robot1/closeup?seq=2"
    assert st.image_bytes["robot1/closeup"] == JPEG + b"x"


def test_replaying_updates_reproduces_snapshot():
    rng = np.random.default_rng(7)
    st = MonitorState(trail_len=1000)
    st.on_track(_track(1, 0.0, 0, 0), 0.0)
    view0 = copy.deepcopy(st.snapshot())
    st.drain()
    for k in range(60):
        t = 0.1 * (k + 1)
        for tid in (1, 2, 3):
            st.on_track(_track(tid, t, *rng.normal(size=2), entity="robot" if tid == 3 else None), t)
        if k == 30:
            st.on_track(_track(2, t, 0, 0, status="deleted"), t)
        st.on_measurement(Measurement(agent="cam", seq=k, t=t, sensor=Pose2D(0, 0, 0),
                                      detections=[Detection("position", rng.normal(size=2), np.eye(2))]), t)
        st.on_event(Event(t=t, kind="x", track_id=1), t)
        st.on_truth(GroundTruth(t=t, objects=[TruthObject("p1", "person", *rng.normal(size=2))], source="sim"), t)
    view = copy.deepcopy(view0)
    for u in st.drain():
        apply_update(view, json.loads(json.dumps(u)))
    final = json.loads(json.dumps(st.snapshot()))
    for key in ("tracks", "lost", "robot_path", "robot_pose", "truth", "meas", "events", "images", "commands"):
        assert view[key] == final[key], key


def test_robot_self_pose_extends_path_only_without_fused_robot_track():
    st = MonitorState(trail_min_step_m=0.1, robot_agents=("robot",))
    for k in range(5):
        st.on_measurement(Measurement(agent="robot", seq=k, t=float(k), sensor=Pose2D(1.0 + 0.2 * k, 2.0, 0.3),
                                      detections=[]), float(k))
    snap = st.snapshot()
    assert snap["robot_pose"]["x_m"] == pytest.approx(1.8) and snap["robot_pose"]["heading_rad"] == 0.3
    assert len(snap["robot_path"]) == 5
    st.on_track(_track(50, 5.0, 3.0, 2.0, entity="robot"), 5.0)  # fused robot track takes over the path
    st.on_measurement(Measurement(agent="robot", seq=9, t=5.5, sensor=Pose2D(9.0, 9.0, 0.0), detections=[]), 5.5)
    assert st.snapshot()["robot_path"][-1] == [3.0, 2.0]
    st.on_measurement(Measurement(agent="robot", seq=10, t=8.0, sensor=Pose2D(9.0, 9.0, 0.0), detections=[]), 8.0)
    assert st.snapshot()["robot_path"][-1] == [9.0, 9.0]  # fused track silent for > 2 s
