"""The robot agent as a real process on a real Zenoh bus (router on loopback, free ports, no multicast).

A test-side stand-in for the fusion server (tests/robot/_fuser.py) publishes tracks made from the shared
simulated world and from the robot's own published ground truth; commands go to robot/<id>/cmd.
"""

from __future__ import annotations

import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
import zenoh

from agents.robot.behaviours import BehaviourConfig
from agents.robot.drive import DriveConfig
from agents.robot.planner import PlannerConfig, obstacle_distance
from agents.robot.recognition import rgb_to_lab
from agents.sim.robot_io import site_from_world
from agents.sim.world import World
from common import codec
from common.messages import Measurement, RobotCommand
from tests.conftest import spawn, stop
from tests.robot._fuser import ROBOT_TRACK_ID, FakeFuser
from tests.robot.conftest import AUTHORIZED, CACHE_DIR
from tests.spine._bus import Collector, bus_session

DATA = Path(__file__).parent / "data"
STALE_S = 1.0


STATUS_PERIOD_S = 1.0


def _start_robot(tmp_path, router, scenario, t0, await_start=False, **extra):
    """The robot process, started; ``proc.startup_s`` is its measured spawn -> ready time on this machine."""
    cfg = {"agent_id": "robot", "site": "test", "bus": router.bus(), "status_period_s": STATUS_PERIOD_S,
           "source": {"scenario": str(scenario), "t0_unix": t0, "sensor": "robot_cam", "await_start": await_start},
           "behaviour": {"stale_stop_s": STALE_S}, "commands": {"allowed_senders": ["monitor"]}, **extra}
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(cfg))
    t_spawn = time.monotonic()
    proc = spawn(["-m", "agents.robot.main", "--config", str(path)], stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.strip() == "ready", f"robot did not start: {line!r}"
    proc.startup_s = time.monotonic() - t_spawn
    return proc


def wait_robot_sees(status: Collector, robot, track_ids, after_s: float = 0.0):
    """Until the robot's status lists every track of ``track_ids`` among the tracks it knows (a goto_track sent
    earlier is refused: "unknown track"). Deadline, from what this run measures: ``after_s`` (when the tracks
    begin to exist) + the fuser's period and one status period of the robot, each stretched by the machine's
    load as measured by the robot's own start-up time (``startup_s``: ~1.5 s idle), + two status periods."""
    from common.messages import AgentStatus
    deadline_s = after_s + (0.1 + STATUS_PERIOD_S) * max(1.0, robot.startup_s) + 2 * STATUS_PERIOD_S
    want = set(track_ids)
    try:
        return status.wait_for(lambda m: isinstance(m, AgentStatus) and want <= set(m.extra.get("tracks", [])),
                               deadline_s)
    except TimeoutError:
        last = [m.extra.get("tracks") for m in status.messages() if isinstance(m, AgentStatus)][-3:]
        raise TimeoutError(f"the robot did not see tracks {sorted(want)} within {deadline_s:.1f} s "
                           f"(start-up {robot.startup_s:.1f} s); its last statuses list {last}") from None


class Bus:
    def __init__(self, router):
        self.s = bus_session(router)
        self.replies = Collector(self.s, "dps/test/robot/robot/reply")
        self.events = Collector(self.s, "dps/test/events")
        self.truth = Collector(self.s, "dps/test/truth")
        self.meas = Collector(self.s, "dps/test/meas/robot")
        self.images = Collector(self.s, "dps/test/image/robot")
        # (like the monitor's: BLOCK, a command is never dropped when the queue is full under load)
        self.cmd = self.s.declare_publisher("dps/test/robot/robot/cmd", congestion_control=zenoh.CongestionControl.BLOCK,
                                            priority=zenoh.Priority.INTERACTIVE_HIGH)

    def send(self, rid, action, args, sender="monitor"):
        self.cmd.put(codec.encode(RobotCommand(request_id=rid, sender=sender, t=time.time(), action=action,
                                               args=args)))

    def reply(self, rid, state, timeout_s=30.0):
        try:
            return self.replies.wait_for(lambda m: m.request_id == rid and m.state == state, timeout_s)
        except TimeoutError:
            seen = [f"{m.state}: {m.detail}" for m in self.replies.messages() if m.request_id == rid]
            raise TimeoutError(f"no {state!r} reply to {rid} in {timeout_s} s; its replies: {seen}") from None

    def wait_moving(self, min_speed_mps=0.3, timeout_s=10.0):
        """Until the robot's ground truth (stamped from now on) shows it driving at ``min_speed_mps`` or faster."""
        t_from = time.time()

        def moving(m):
            return m.t >= t_from and any(o.kind == "robot" and math.hypot(o.vx_mps, o.vy_mps) >= min_speed_mps
                                         for o in m.objects)
        return self.truth.wait_for(moving, timeout_s)

    def close(self):
        self.s.close()


@pytest.fixture
def bus(router):
    b = Bus(router)
    yield b
    b.close()


def test_goto_walking_intruder_standoff_duplicates_malformed_and_stale_stop(tmp_path, router, bus):
    t0 = time.time()
    world = World(str(DATA / "walker.yaml"))
    status = Collector(bus.s, "dps/test/status/robot")
    robot = _start_robot(tmp_path, router, DATA / "walker.yaml", t0)
    fuser = FakeFuser(bus.s, "test", world, t0)
    try:
        bus.meas.wait_for(lambda m: True, 15)
        wait_robot_sees(status, robot, [1])  # the walker's track (there from t = 0) has reached the robot
        # garbage on the command key is counted and dropped by the node; the robot keeps serving
        import msgpack
        bus.cmd.put(b"\x00garbage")
        bus.cmd.put(msgpack.packb({"type": "RobotCommand", "v": 1, "request_id": 5}))
        # malformed / unauthorised: refused with reasons, nothing moves
        bus.send("bad-1", "goto_track", {"track_id": "one"})
        bus.send("bad-2", "goto_track", {"track_id": 1}, sender="stranger")
        bus.send("bad-3", "goto_track", {"track_id": ROBOT_TRACK_ID})
        _, r1 = bus.reply("bad-1", "refused")
        _, r2 = bus.reply("bad-2", "refused")
        _, r3 = bus.reply("bad-3", "refused")
        assert "args.track_id" in r1.detail and "not allowed" in r2.detail and "known entity" in r3.detail
        _, st = status.wait_for(lambda m: sum(m.rejected.values()) >= 2, 5)
        print(f"bus: robot rejected {st.rejected}")
        t_cmd = time.time()
        bus.send("go-1", "goto_track", {"track_id": 1})
        bus.reply("go-1", "accepted", 10)
        bus.reply("go-1", "running", 10)
        time.sleep(2.0)
        bus.send("go-1", "goto_track", {"track_id": 1})  # duplicate: answered, not restarted
        _, done = bus.reply("go-1", "done", 60)
        t_done = time.time()
        replies = [m for m in bus.replies.messages() if m.request_id == "go-1"]
        assert sum(r.state == "accepted" for r in replies) == 1
        cmd_events = [e for e in bus.events.messages() if e.kind == "robot_command" and
                      e.attrs.get("request_id") == "go-1"]
        assert len(cmd_events) == 1
        # derived bound: detour route over the pile's corner at cruise speed (less slip), closing on a 0.3 m/s
        # walker, plus acceleration and braking, plus 2 s for process start-up of the command path
        beh, drv = BehaviourConfig(stale_stop_s=STALE_S), DriveConfig()
        corner = np.array([4.5 + 0.5 + 0.4, 2.2 + 1.3 + 0.4])
        route = np.hypot(*(corner - (1.2, 1.2))) + np.hypot(*(np.array([7.5, 4.8]) - corner))
        v_eff = min(beh.max_speed_mps, beh.brake_accel_mps2 * (STALE_S - 0.1)) * (1 - drv.slip_mean - 3 * drv.slip_std)
        bound = (route - beh.standoff_m) / (v_eff - 0.3) + v_eff / drv.max_accel_mps2 + v_eff / beh.brake_accel_mps2 + 2
        print(f"bus: standoff reached after {t_done - t_cmd:.1f} s (derived bound {bound:.1f} s)")
        assert t_done - t_cmd < bound, (t_done - t_cmd, bound)
        # truth at arrival: the robot's published ground truth vs the walker's true position
        truth = [(t, m) for t, m in bus.truth.items]
        t_last, gt = [(t, m) for t, m in truth if t <= t_done][-1]
        rob = [o for o in gt.objects if o.kind == "robot"][0]
        p = world.people_at(gt.t - t0)[0]
        d = math.hypot(rob.x_m - p.x_m, rob.y_m - p.y_m)
        print(f"bus: true distance to the walker at 'done': {d:.2f} m (standoff {beh.standoff_m} m)")
        assert abs(d - beh.standoff_m) < beh.arrive_tol_m + 0.35, d
        # never inside an obstacle
        xy = np.array([[o.x_m, o.y_m] for _, m in truth for o in m.objects if o.kind == "robot"])
        assert np.hypot(*(xy[-1] - xy[0])) > 3.0
        clearance = obstacle_distance(site_from_world(world, 0.0), xy[:, 0], xy[:, 1])
        assert clearance.min() > PlannerConfig().robot_radius_m
        # pose measurements: entity robot, covariance PD
        m = bus.meas.messages()[-1]
        assert m.detections[0].entity == "robot" and m.detections[0].kind == "position"
        assert np.all(np.linalg.eigvalsh(m.detections[0].R) > 0)
        assert np.hypot(*(m.detections[0].z - xy[-1])) < 0.3
        # keep following, then cut the fused data while the robot is moving: at rest within STALE_S
        bus.send("go-2", "goto_point", {"x_m": 1.5, "y_m": 5.0})
        bus.reply("go-2", "running", 10)
        time.sleep(3.0)
        t_cut = fuser.pause()
        _, fail = bus.reply("go-2", "failed", 10)
        assert "stale" in fail.detail
        time.sleep(0.5)
        speeds = [(m.t, math.hypot(o.vx_mps, o.vy_mps)) for _, m in bus.truth.items for o in m.objects
                  if o.kind == "robot" and m.t > t_cut - 1.0]
        assert max(s for t, s in speeds if t < t_cut) > 0.2  # it was moving when the data stopped
        moving_after = [t for t, s in speeds if t >= t_cut and s > 1e-3]
        print(f"bus: at rest {max(moving_after, default=t_cut) - t_cut:.2f} s after the last fused data "
              f"(configured {STALE_S} s)")
        # at rest within the configured time (+ one control step and 0.2 s of bus latency for the last track)
        assert not moving_after or max(moving_after) - t_cut <= STALE_S + 0.05 + 0.2, max(moving_after) - t_cut
        # the operator's command line: dps robot send
        cli = spawn(["-m", "common.cli", "robot", "send", "stop", "--site", "test", "--connect", router.endpoint,
                     "--request-id", "cli-1", "--timeout-s", "20"], stdout=subprocess.PIPE, text=True)
        out, _ = cli.communicate(timeout=60)
        assert cli.returncode == 0 and "accepted" in out and "done" in out, out
    finally:
        fuser.close()
        assert stop(robot) == 0


def test_recognition_closeup_and_voice_verification(tmp_path, router, bus, speaker_db_dir):
    t0 = time.time()
    world = World(str(DATA / "two_people.yaml"))
    robot = _start_robot(tmp_path, router, DATA / "two_people.yaml", t0,
                         voice={"speaker_db": str(speaker_db_dir), "authorized": AUTHORIZED,
                                "cache_dir": str(CACHE_DIR / "robot_voices")})
    status = Collector(bus.s, "dps/test/status/robot")
    fuser = FakeFuser(bus.s, "test", world, t0)
    try:
        bus.meas.wait_for(lambda m: True, 15)
        people = {p.id: p for p in world.scenario.intruders}
        appear_s = max(p.start_s for p in world.scenario.intruders)  # the people appear at t = 2 s
        wait_robot_sees(status, robot, [fuser.ids[p] for p in people], after_s=max(0.0, t0 + appear_s - time.time()))
        for pid, rid in (("p1", "g1"), ("p2", "g2")):
            tid = fuser.ids[pid]
            bus.send(rid, "goto_track", {"track_id": tid})
            bus.reply(rid, "done", 40)
            _, img = bus.images.wait_for(lambda m: m.kind == "closeup" and m.attrs.get("track_id") == tid, 20)
            # the colours of the recognised blob are this person's, not the other one's (CIELAB nearest)
            lab = rgb_to_lab(np.array(img.attrs["colours"]))
            own = rgb_to_lab(np.array(people[pid].colours_rgb))
            other = rgb_to_lab(np.array(people["p2" if pid == "p1" else "p1"].colours_rgb))
            d_own = np.mean(np.min(np.linalg.norm(lab[:, None] - own[None], axis=2), axis=1))
            d_other = np.mean(np.min(np.linalg.norm(lab[:, None] - other[None], axis=2), axis=1))
            assert d_own < d_other, (pid, d_own, d_other)
            print(f"bus: {pid} recognised, score {img.attrs['score']}, dE own {d_own:.1f} other {d_other:.1f}")
            assert img.attrs["score"] > 0.2
            import cv2
            assert cv2.imdecode(np.frombuffer(img.jpeg, np.uint8), cv2.IMREAD_COLOR).shape[:2] == (img.height,
                                                                                               img.width)
        for pid, rid, expected in (("p1", "v1", "authorized alice"), ("p2", "v2", "unknown")):
            tid = fuser.ids[pid]
            bus.send(rid, "verify_voice", {"track_id": tid})
            bus.reply(rid, "accepted", 10)
            _, ev = bus.events.wait_for(lambda e: e.kind == "voice_verification" and e.track_id == tid, 60)
            assert ev.text == expected, ev
            _, done = bus.reply(rid, "done", 10)
            assert done.detail == expected
    finally:
        fuser.close()
        assert stop(robot) == 0


def _check_rest(bus, t_cut, what):
    """The robot's true speed (its ground truth) is zero from t_cut + STALE_S (+ a control step + bus latency)."""
    speeds = [(m.t, math.hypot(o.vx_mps, o.vy_mps)) for _, m in bus.truth.items for o in m.objects
              if o.kind == "robot" and m.t > t_cut - 1.0]
    assert max(s for t, s in speeds if t < t_cut) > 0.2, what  # it was moving when the data stopped
    moving_after = [t for t, s in speeds if t >= t_cut and s > 1e-3]
    dt = max(moving_after, default=t_cut) - t_cut
    print(f"fusion: {what}: at rest {dt:.2f} s after the last data (configured {STALE_S} s)")
    assert dt <= STALE_S + 0.05 + 0.2, (what, dt)


def _stopped_on_stale(bus, status, rid, t_cut):
    """After the fused data stopped at ``t_cut``: the robot's status says it stopped on stale data, and the
    request ``rid`` ended 'failed' (stale) -- or 'done' if it had reached its goal before the cut and was
    following (a request that is done sends no further reply; the status still tells)."""
    from common.messages import AgentStatus
    _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.t > t_cut
                            and "stale" in m.extra.get("detail", "") and m.extra.get("mode") == "idle", 10)
    ends = [m for m in bus.replies.messages() if m.request_id == rid and m.state in ("done", "failed")]
    assert ends and (ends[-1].state == "done" or "stale" in ends[-1].detail), (rid, ends, st.extra)


class TruthSensor:
    """Test-side static position sensor on the bus: people (truth + 5 cm noise, their colours) and the robot
    (from the robot's published ground truth, marked entity "robot" as a camera that recognises it would)."""

    def __init__(self, session, world, t0, fuser_like_truth: Collector):
        import threading
        from common.messages import Detection, Pose2D
        self.pub = session.declare_publisher("dps/test/meas/truthcam")
        self.world, self.t0, self.truth = world, t0, fuser_like_truth
        self.rng = np.random.default_rng(5)
        self.stop_flag, self.paused = threading.Event(), threading.Event()
        self.last_t = 0.0
        self._Detection, self._Pose2D = Detection, Pose2D
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        seq = 0
        R = np.eye(2) * 0.05 ** 2
        while not self.stop_flag.wait(0.1):
            if self.paused.is_set():
                continue
            now = time.time()
            dets = [self._Detection("position", np.array([p.x_m, p.y_m]) + self.rng.normal(0, 0.05, 2), R.copy(),
                                    {"colours": [list(c) for c in p.colours_rgb]})
                    for p in self.world.people_at(now - self.t0)]
            items = self.truth.items[-1:] if self.truth.items else []
            for _, gt in items:
                for o in gt.objects:
                    if o.kind == "robot" and now - gt.t < 0.5:
                        dets.append(self._Detection("position", np.array([o.x_m, o.y_m]) +
                                                    self.rng.normal(0, 0.05, 2), R.copy(), {}, entity="robot"))
            seq += 1
            self.pub.put(codec.encode(Measurement(agent="truthcam", seq=seq, t=now, sensor=self._Pose2D(4.5, 3.0, 0.0),
                                                  detections=dets)))
            self.last_t = now

    def pause(self) -> float:
        self.paused.set()
        time.sleep(0.15)
        return self.last_t

    def close(self):
        self.stop_flag.set()
        self.thread.join(2)
        self.pub.undeclare()


def test_with_real_fusion_server(tmp_path, router, bus):
    """Sensor -> real fusion server -> robot: go to the fused track, pose corrected by the robot's entity track,
    stop when the measurements stop (the fusion server keeps coasting the tracks)."""
    from common.messages import AgentStatus, Track
    t0 = time.time()
    world = World(str(DATA / "walker.yaml"))
    fcfg = tmp_path / "fusion.yaml"
    fcfg.write_text(yaml.safe_dump({"agent_id": "fusion", "site": "test", "bus": router.bus()}))
    fusion = spawn(["-m", "fusion_server.service", "--config", str(fcfg)], stdout=subprocess.DEVNULL)
    robot = _start_robot(tmp_path, router, DATA / "walker.yaml", t0)
    tracks = Collector(bus.s, "dps/test/tracks")
    status = Collector(bus.s, "dps/test/status/robot")
    sensor = TruthSensor(bus.s, world, t0, bus.truth)
    try:
        def person_track(m):
            if not isinstance(m, Track) or m.entity is not None or m.status != "confirmed":
                return False
            p = world.people_at(m.t - t0)
            return bool(p) and math.hypot(m.x[0] - p[0].x_m, m.x[1] - p[0].y_m) < 0.5
        _, tr = tracks.wait_for(person_track, 20)
        assert "colours" in tr.attrs
        _, rtr = tracks.wait_for(lambda m: isinstance(m, Track) and m.entity == "robot", 20)
        wait_robot_sees(status, robot, [int(tr.id)])
        bus.send("f-1", "goto_track", {"track_id": int(tr.id)})
        bus.reply("f-1", "accepted", 10)
        _, done = bus.reply("f-1", "done", 60)
        gt = bus.truth.messages()[-1]
        rob = [o for o in gt.objects if o.kind == "robot"][0]
        p = world.people_at(gt.t - t0)[0]
        d = math.hypot(rob.x_m - p.x_m, rob.y_m - p.y_m)
        print(f"fusion: robot at {d:.2f} m from the walker when 'done'")
        assert abs(d - 1.5) < 0.5
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.extra.get("pose_corrections", 0) > 20, 10)
        # against the ground truth of the status's own time (after 'done' it may follow the walker: the truth
        # at 'done' was 0.55 m away on a loaded CI run)
        gt_st = min(bus.truth.messages(), key=lambda m: abs(m.t - st.t))
        assert abs(gt_st.t - st.t) < 0.2, (gt_st.t, st.t)
        rob_st = [o for o in gt_st.objects if o.kind == "robot"][0]
        assert np.hypot(*(np.array(st.extra["pose"][:2]) - (rob_st.x_m, rob_st.y_m))) < 0.5
        # the robot's own track never became an intruder track; the pose measurements are fused into it
        assert all(m.entity == "robot" for m in tracks.messages()
                   if isinstance(m, Track) and math.hypot(m.x[0] - rob.x_m, m.x[1] - rob.y_m) < 0.3
                   and m.t > gt.t - 0.2)
        # (a) the measurements stop while the robot closes in on the person: the server keeps republishing
        # the coasting track, but its last update ages and the robot is at rest within STALE_S
        gt = bus.truth.messages()[-1]
        rob = [o for o in gt.objects if o.kind == "robot"][0]
        p = world.people_at(gt.t - t0)[0]
        away = np.array([rob.x_m - p.x_m, rob.y_m - p.y_m])
        away = 1.5 * away / np.hypot(*away)
        bus.send("f-2", "nudge", {"dx_m": float(away[0]), "dy_m": float(away[1])})  # step back 1.5 m
        bus.reply("f-2", "done", 20)
        bus.send("f-3", "goto_track", {"track_id": int(tr.id), "standoff_m": 0.5})
        bus.reply("f-3", "running", 10)
        time.sleep(0.5)
        bus.wait_moving()    # cut while it drives (a fixed wait let a loaded CI run arrive first: "done", no "failed")
        t_cut = sensor.pause()
        _stopped_on_stale(bus, status, "f-3", t_cut)
        time.sleep(0.5)
        assert sum(1 for t, m in tracks.items if t > t_cut + 0.5) > 0  # the fusion server still publishes
        _check_rest(bus, t_cut, "sensor stopped (coasting track)")
        # (b) the fusion server itself stops while the robot drives to a point
        sensor.paused.clear()
        time.sleep(1.0)
        bus.send("f-4", "goto_point", {"x_m": 1.5, "y_m": 5.0})
        bus.reply("f-4", "running", 10)
        time.sleep(1.0)
        bus.wait_moving()
        t_kill = time.time()
        stop(fusion)
        _stopped_on_stale(bus, status, "f-4", t_kill)
        time.sleep(0.5)
        last_track_rx = max(t for t, m in tracks.items)
        assert last_track_rx <= time.time() - 0.4
        _check_rest(bus, min(t_kill, last_track_rx), "fusion server stopped")
    finally:
        sensor.close()
        assert stop(robot) == 0
        stop(fusion)


def test_robot_awaits_the_scenario_start_and_reports_state_coverage_and_latency(tmp_path, router, bus):
    """await_start: starting -> ready "waiting for the scenario to start" (no pose published yet) ->
    ScenarioStart on the bus -> ready; pose measurements carry the coverage of the robot's body; the status
    carries the camera's coverage and the capture latency."""
    from agents.robot.recognition import RecognitionConfig
    from agents.vision.coverage import floor_range_m
    from common.messages import AgentStatus, ScenarioStart
    status = Collector(bus.s, "dps/test/status/robot")
    world = World(str(DATA / "walker.yaml"))
    robot = _start_robot(tmp_path, router, DATA / "walker.yaml", None, await_start=True)
    try:
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.state == "ready", 30)
        assert st.reason == "waiting for the scenario to start"
        states = [m.state for m in status.messages() if isinstance(m, AgentStatus)]
        # before ready only "starting" (its first status goes out as the session opens and may beat the
        # subscription's propagation on a loaded machine: the robot now starts in ~0.25 s, so it may be missed)
        assert set(states[: states.index("ready")]) <= {"starting"}, states
        assert not bus.meas.messages()
        assert st.extra["coverage"] == {"kind": "sector", "range_m": world.robot.radius_m, "fov_rad": 2 * math.pi}
        cam = world.scenario.camera("robot_cam").model
        assert st.extra["camera"]["coverage"]["range_m"] == round(
            floor_range_m(cam, RecognitionConfig().blobs.min_area_px), 2)
        t0 = time.time()
        pub = bus.s.declare_publisher("dps/test/sim/start")
        pub.put(codec.encode(ScenarioStart(t=t0, scenario="walker", seed=0, t0_unix=t0)))
        _, m = bus.meas.wait_for(lambda x: isinstance(x, Measurement), 20)
        assert m.t >= t0 and m.attrs["coverage"] == st.extra["coverage"]
        _, st2 = status.wait_for(lambda x: isinstance(x, AgentStatus) and "capture_latency_ms" in x.extra, 20)
        assert st2.state in ("ready", "degraded") and st2.extra["capture_latency_ms"]["n"] >= 1
        assert st2.state == "degraded" or st2.reason == ""
    finally:
        assert stop(robot) == 0
