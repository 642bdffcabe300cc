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


def _status(agent, t, role="vision", state="ready", reason="", extra=None, counters=None):
    return AgentStatus(agent=agent, role=role, t=t, clock=ClockState(synced=True, offset_s=0.0021, delay_s=0.001),
                       state=state, reason=reason, extra=extra or {}, counters=counters or {})


def test_agents_rate_clock_and_rejects():
    st = MonitorState(rate_window_s=5.0, agent_update_period_s=0.5)
    st.on_alive("cam1", True, 0.0)
    for i in range(50):  # 10 Hz for 5 s
        st.on_measurement(Measurement(agent="cam1", seq=i, t=0.1 * i, sensor=Pose2D(0, 0, 0), detections=[]),
                          0.1 * i + 0.05)
    row = st.snapshot()["agents"]["cam1"]
    assert row["online"] is None  # a token and measurements, no status yet: undecided, not green, not red
    assert row["rate_hz"] == pytest.approx(10.0, abs=0.21)
    st.on_status(AgentStatus(agent="cam1", role="vision", t=5.0,
                             clock=ClockState(synced=True, offset_s=0.0021, delay_s=0.001),
                             rejected={"schema": 3}, counters={"dropped_frames": 7},
                             extra={"capture_latency_ms": {"p50": 41.0, "p95": 90.5, "max": 120.0, "n": 30}}), 5.0)
    row = st.snapshot()["agents"]["cam1"]
    assert row["online"] is True and row["clock_offset_s"] == pytest.approx(0.0021)
    assert row["clock_synced"] is True and row["rejected"] == {"schema": 3} and row["role"] == "vision"
    assert row["dropped_frames"] == 7 and row["dropped_blocks"] == 0
    assert row["capture_latency_ms"] == {"p50": 41.0, "p95": 90.5, "max": 120.0, "n": 30}
    st.on_alive("cam1", False, 6.0)
    row = st.snapshot()["agents"]["cam1"]
    assert row["online"] is False
    ups = [u for u in st.drain() if u["type"] == "agent"]
    assert ups[-1]["data"]["online"] is False
    assert len(ups) < 20  # throttled: 50 measurements did not make 50 agent rows


def test_online_follows_status_age_not_only_liveliness():
    st = MonitorState(status_timeout_s=1.75)
    st.on_alive("cam1", True, 0.0)
    for k in range(6):  # statuses every 0.5 s up to t = 2.5
        st.on_status(_status("cam1", 0.5 * k), 0.5 * k)
    st.check(2.6)
    assert st.agents["cam1"]["online"] is True
    # SIGSTOP: the token stays (Zenoh lease 10 s) but the statuses stop
    st.check(2.5 + 1.7)
    assert st.agents["cam1"]["online"] is True
    st.check(2.5 + 1.8)
    row = st.agents["cam1"]
    assert row["online"] is False and row["online_change_t"] == pytest.approx(4.3)
    assert [h["text"] for h in st.health if h["agent"] == "cam1"] == ["cam1 is offline: no status for 2 s"]
    st.check(6.6)
    assert [h["text"] for h in st.health if h["agent"] == "cam1"] == ["cam1 is offline: no status for 4 s"]
    st.on_status(_status("cam1", 7.0), 7.0)  # SIGCONT
    assert st.agents["cam1"]["online"] is True
    assert not [h for h in st.health if h["agent"] == "cam1"]


def test_vanished_token_then_statuses_is_online():
    """The red rows of issue 18: a token DELETE (an earlier instance's lease, a dropped peer link) while the
    agent keeps publishing statuses must not leave the row offline."""
    st = MonitorState()
    st.on_alive("cam1", True, 0.0)
    st.on_status(_status("cam1", 0.2), 0.2)
    st.on_alive("cam1", False, 0.3)  # kill -9: the token vanishes, offline at once
    assert st.agents["cam1"]["online"] is False
    st.on_status(_status("cam1", 0.7), 0.7)  # ... but statuses keep coming: the agent is publishing
    assert st.agents["cam1"]["online"] is True
    st.check(1.0)
    assert st.agents["cam1"]["online"] is True
    st.on_alive("cam1", True, 1.1)
    st.check(1.2)
    assert st.agents["cam1"]["online"] is True


def test_health_in_words():
    st = MonitorState()
    st.set_bus_connected(True)
    st.on_status(_status("array1", 1.0, role="acoustic", state="starting", reason="computing room responses"), 1.0)
    assert [h["text"] for h in st.health if h["agent"] == "array1"] == [
        "array1 is starting: computing room responses"]
    st.on_status(_status("array1", 1.5, role="acoustic", state="failed", reason="espeak-ng missing"), 1.5)
    st.on_status(_status("robot", 1.5, role="robot", state="degraded", reason="odometry drift 0.4 m"), 1.5)
    st.on_status(_status("cam1", 1.5), 1.5)
    texts = [h["text"] for h in st.health]
    assert "array1 failed at start: espeak-ng missing" in texts
    assert "robot is degraded: odometry drift 0.4 m" in texts
    assert "fusion is offline: no status received" in texts
    assert st.health[0]["level"] == "bad"  # worst first
    # a failed agent that exits stays failed (not merely offline), named with its reason
    st.check(10.0)
    assert [h["text"] for h in st.health if h["agent"] == "array1"] == ["array1 failed at start: espeak-ng missing"]
    st.on_status(_status("cam2", 11.0, state="ready"), 11.0)
    st.on_status(_status("cam2", 11.5, state="failed", reason="camera unplugged"), 11.5)
    assert "cam2 failed: camera unplugged" in [h["text"] for h in st.health]


def test_agent_failed_event_of_the_simulator_marks_its_agent_failed():
    """A killed agent cannot say it failed: the simulator that started it says so with an agent_failed Event,
    believed only from a source whose own status says it is the simulator."""
    st = MonitorState()
    st.set_bus_connected(True)
    st.on_status(_status("sim", 1.0, role="sim", state="starting"), 1.0)
    st.on_status(_status("mallory", 1.0, role="vision"), 1.0)
    st.on_status(_status("array1", 1.0, role="acoustic", state="starting", reason="computing room responses 3/160"), 1.0)
    st.on_status(_status("cam1", 1.0, role="vision"), 1.0)
    st.on_event(Event(t=1.2, kind="agent_failed", text="cam1 failed", attrs={"agent": "cam1", "exit_code": 1},
                      source="mallory"), 1.2)  # not the simulator: ignored
    assert st.agents["cam1"]["state"] == "ready"
    st.on_event(Event(t=1.3, kind="agent_failed", text="array1 failed at start (killed by signal 9)",
                      attrs={"agent": "array1", "exit_code": -9, "at_start": True}, source="sim"), 1.3)
    texts = [h["text"] for h in st.health if h["agent"] == "array1"]
    assert texts == ["array1 failed at start: killed by signal 9 (computing room responses 3/160)"], texts
    assert st.agents["array1"]["online"] is False
    st.check(5.0)
    assert [h["kind"] for h in st.health if h["agent"] == "array1"] == ["failed"]
    # the next round's instance of the agent publishes again: it is its own state that counts
    st.on_status(_status("array1", 6.0, role="acoustic", state="ready"), 6.0)
    assert st.agents["array1"]["state"] == "ready" and st.agents["array1"]["online"] is True
    # a monitor that joins after the event learns it from the simulator's status
    late = MonitorState()
    late.set_bus_connected(True)
    late.on_status(_status("sim", 7.0, role="sim", extra={"failed_agents": {
        "array1": {"text": "array1 failed at start (killed by signal 9): starting", "exit_code": -9,
                   "at_start": True}}}), 7.0)
    assert [h["text"] for h in late.health if h["agent"] == "array1"] == [
        "array1 failed at start: killed by signal 9"]


def test_health_from_the_fusion_status():
    st = MonitorState()
    st.set_bus_connected(True)
    st.on_status(_status("fusion", 0.0, role="fusion", extra={"live_tracks": 0}), 0.0)  # no "agents": nothing
    st.on_status(_status("cam1", 0.0), 0.0)
    assert st.health == []
    for k in range(1, 12):  # cam1 12 s behind, every measurement refused; array1 fine
        t = 0.5 * k
        per = {"cam1": {"measurements": 10 * k, "too_late": 10 * k, "rejected": 0, "lag_ms_p50": 12000.0,
                        "lag_ms_p95": 14000.0, "last_arrival_age_s": 0.1},
               "array1": {"measurements": 10 * k, "too_late": 0, "rejected": 0, "lag_ms_p50": 80.0,
                          "lag_ms_p95": 120.0, "last_arrival_age_s": 0.1}}
        st.on_status(_status("fusion", t, role="fusion", extra={"agents": per, "last_measurement_age_s": 0.1}), t)
        st.on_status(_status("cam1", t), t)
    texts = [h["text"] for h in st.health]
    assert texts == ["cam1 is 12 s behind: its detections are being discarded"], texts
    # the refusals stop (cam1 caught up): the item goes once the window has passed
    for k in range(12, 30):
        t = 0.5 * k
        per = {"cam1": {"measurements": 110 + 10 * k, "too_late": 110, "lag_ms_p50": 150.0, "lag_ms_p95": 300.0}}
        st.on_status(_status("fusion", t, role="fusion", extra={"agents": per, "last_measurement_age_s": 6.2}), t)
        st.on_status(_status("cam1", t), t)
    assert [h["text"] for h in st.health] == ["fusion: no measurements for 6 s"]
    # the fusion server saying so itself (degraded with a reason) is not repeated
    st.on_status(_status("fusion", 15.0, role="fusion", state="degraded", reason="no measurements for 5 s",
                         extra={"last_measurement_age_s": 6.5}), 15.0)
    assert [h["text"] for h in st.health if h["agent"] == "fusion"] == ["fusion is degraded: no measurements for 5 s"]
    # junk in the fusion status never raises
    for junk in ({"agents": "x"}, {"agents": {"cam1": None}}, {"agents": {"cam1": {"lag_ms_p50": "nan"}}},
                 {"last_measurement_age_s": float("nan")}, {"agents": {"cam1": {"too_late": True}}}):
        st.on_status(_status("fusion", 20.0, role="fusion", extra=junk), 20.0)
    # the fusion server stopped
    st.check(20.0 + 1.8)
    assert [h["text"] for h in st.health if h["agent"] == "fusion"] == ["fusion is offline: no status for 2 s"]


def test_an_agent_whose_clock_is_ahead_is_named():
    st = MonitorState()
    st.set_bus_connected(True)
    per = {"cam2": {"measurements": 40, "too_late": 0, "future": 12, "rejected": 0, "lag_ms_p50": -2000.0,
                    "lag_ms_p95": -1900.0, "last_arrival_age_s": 0.1},
           "cam1": {"measurements": 40, "too_late": 0, "future": 0, "lag_ms_p50": 60.0}}
    st.on_status(_status("fusion", 1.0, role="fusion", extra={"agents": per, "last_measurement_age_s": 0.1}), 1.0)
    st.on_status(_status("cam1", 1.0), 1.0)
    st.on_status(_status("cam2", 1.0), 1.0)
    assert [h["text"] for h in st.health] == [
        "cam2's clock is 2.0 s ahead of the fusion server: its measurements are refused"]


def test_track_age_stale_and_dropped():
    st = MonitorState(track_stale_s=1.0, track_timeout_s=5.0)
    st.on_track(_track(1, 10.0, 0, 0, status="coasting", attrs={"age_s": 1.25}), 10.0)
    st.on_track(_track(2, 10.0, 1, 1, attrs={"t_last_update": 9.5}), 10.2)
    assert st.tracks[1]["age_s"] == pytest.approx(1.25) and st.tracks[2]["age_s"] == pytest.approx(0.7)
    st.check(10.9)
    assert not st.tracks[1]["stale"]
    st.on_track(_track(2, 11.0, 1, 1), 11.0)  # track 2 republished, track 1 not
    st.check(11.05)
    assert st.tracks[1]["stale"] and not st.tracks[2]["stale"]
    ups = [u for u in st.drain() if u["type"] == "track" and u["data"]["stale"]]
    assert [u["data"]["id"] for u in ups] == [1]
    st.expire(15.1)
    assert 1 not in st.tracks and 2 in st.tracks
    st.expire(16.1)
    assert st.tracks == {}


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
        if k < 40:
            st.on_status(AgentStatus(agent="cam", role="vision", t=t, clock=ClockState(synced=True, offset_s=0.0,
                                                                                       delay_s=0.001)), t)
        st.check(t)
    view = copy.deepcopy(view0)
    for u in st.drain():
        apply_update(view, json.loads(json.dumps(u)))
    final = json.loads(json.dumps(st.snapshot()))
    for key in ("tracks", "lost", "robot_path", "robot_pose", "truth", "meas", "events", "images", "commands",
                "health"):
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


def test_audit_refusal_lines_are_budgeted(tmp_path):
    """A flood of refused requests cannot fill the disk: a burst, then a rate; the next line says how many
    were left out; sent commands are always written."""
    import json

    from fusion_server.monitor.audit import AuditLog

    a = AuditLog(tmp_path / "audit.jsonl", refusal_burst=5, refusal_rate_hz=0.001)
    written = [a.refused({"result": "refused", "refused": "not logged in"}) for _ in range(50)]
    assert sum(r is not None for r in written) == 5 and a.suppressed_total == 45
    a.append({"result": "sent", "action": "stop"})
    a._tokens = 1.0  # the budget refills
    a.refused({"result": "refused", "refused": "viewer"})
    lines = [json.loads(x) for x in (tmp_path / "audit.jsonl").read_text().splitlines()]
    assert [x["result"] for x in lines] == ["refused"] * 5 + ["sent", "refused"]
    assert lines[-1]["suppressed_before"] == 45 and lines[-1]["time"].endswith("Z")
    assert [x["result"] for x in AuditLog(tmp_path / "audit.jsonl").last(3)] == ["refused", "sent", "refused"]
