"""The robot's head on a real bus (issue 23, items 1, 6, 7): a real Zenoh router, the robot agent process with the
simulated head (``agents/sim/head_io.py``), two people near the robot, one speaking out of the camera's view.

The head turns to the speaker (pan within 10 deg of her bearing), the speaker's bearing measurements say
``speaking`` and the silent person's never do; ``look_at`` turns the head back and is answered like every command.
"""

from __future__ import annotations

import math
import subprocess
import time

import numpy as np
import yaml

from agents.robot.head.pipeline import skin_fraction
from agents.sim.scenario import SCENARIO_DIR
from agents.sim.world import World
from common import codec
from common.messages import AgentStatus, Image, Measurement, RobotCommand
from tests.conftest import spawn, stop
from tests.robot._fuser import FakeFuser
from tests.spine._bus import Collector, bus_session

HOME = (4.0, 1.5, math.pi / 2)
ANA, BOB = (2.6, 2.6), (4.1, 3.3)  # ana talks from 1 s, bob is silent (in view, straight ahead)


def _bearing_deg(p) -> float:
    return math.degrees(math.atan2(p[1] - HOME[1], p[0] - HOME[0]))


def _scenario(tmp_path):
    sc = yaml.safe_load((SCENARIO_DIR / "head_talkers.yaml").read_text())
    sc["name"] = "head_two"
    sc["intruders"] = [p for p in sc["intruders"] if p["id"] in ("ana", "bob")]
    for p in sc["intruders"]:  # standing there from the start; ana talks from 1 s on
        p["path_m"], p["start_s"] = [list(ANA if p["id"] == "ana" else BOB)], 0.0
        p["talking"] = [{"start_s": 1.0, "end_s": 45.0}] if p["id"] == "ana" else []
    path = tmp_path / "head_two.yaml"
    path.write_text(yaml.safe_dump(sc))
    return path


def _diff_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def test_head_turns_to_the_speaker_and_only_she_is_speaking(tmp_path, router):
    scenario = _scenario(tmp_path)
    t0 = time.time() + 1.0
    cfg = {"agent_id": "robot", "site": "test", "bus": router.bus(), "status_period_s": 0.5,
           "source": {"scenario": str(scenario), "t0_unix": t0, "sensor": "robot_cam"},
           "commands": {"allowed_senders": ["monitor"]}, "head": {}}
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(cfg))
    s = bus_session(router)
    status = Collector(s, "dps/test/status/robot")
    meas = Collector(s, "dps/test/meas/robot")
    replies = Collector(s, "dps/test/robot/robot/reply")
    cmd = s.declare_publisher("dps/test/robot/robot/cmd")
    proc = spawn(["-m", "agents.robot.main", "--config", str(tmp_path / "robot.yaml")], stdout=subprocess.PIPE,
                 text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        ana_deg, bob_deg = _bearing_deg(ANA), _bearing_deg(BOB)
        ana_pan = ana_deg - math.degrees(HOME[2])  # 51.8 deg left: outside the 50 deg camera's view at pan 0

        def turned(m):
            h = m.extra.get("head") if isinstance(m, AgentStatus) else None
            return h is not None and abs(h["pan_deg"] - ana_pan) <= 10.0

        try:
            _, st = status.wait_for(turned, 25.0)
        except TimeoutError:
            heads = [m.extra.get("head") for m in status.messages()][-3:]
            raise AssertionError(f"the head did not turn to the speaker at pan {ana_pan:.1f}: {heads}") from None
        h = st.extra["head"]
        assert h["hfov_deg"] == 50.0 and h["range_deg"] == [-90.0, 90.0]
        assert h["sense_s_per_block"] > 0.0  # the simulator renders the ears and frames of each block
        if h["latency_s"] is not None:  # the same blocks, from two starting points: the block's end, data in hand
            assert 0.0 <= h["latency_after_sense_s"] <= h["latency_s"] + 1e-3, h
            assert h["latency_p95_s"] is not None and h["latency_p95_s"] >= 0.0, h  # over the last 100 hops
        assert h["block_s"] == 0.1  # the hop
        assert abs(h["heading_site_deg"] - ana_deg) <= 10.0
        t_turned = time.time()
        time.sleep(4.0)
        # every head measurement's sensor pose is the robot's pose + the pan; the speaker is speaking, bob never
        head = [m for m in meas.messages() if isinstance(m, Measurement) and m.attrs.get("role") == "robot_head"]
        assert head, "no head measurements"
        late = [m for m in head if m.t >= t_turned]
        assert late
        for m in late:
            assert abs(m.attrs["pan_deg"] - ana_pan) <= 12.0
            assert _diff_deg(math.degrees(m.sensor.heading_rad), math.degrees(HOME[2]) + m.attrs["pan_deg"]) < 3.0
        speaking = [(math.degrees(m.sensor.heading_rad + d.z[0]), d.attrs) for m in late for d in m.detections
                    if d.kind == "bearing" and d.attrs.get("speaking")]
        assert speaking, "no speaking bearing after the head turned"
        near_ana = [a for a in speaking if _diff_deg(a[0], ana_deg) <= 10.0]
        assert len(near_ana) >= 0.8 * len(speaking), f"speaking bearings {[round(b) for b, _ in speaking]}"
        assert any(a["kind"] == "av" for _, a in near_ana), "the speaker's face was not associated with her voice"
        assert not [b for b, _ in speaking if _diff_deg(b, bob_deg) <= 5.0], "the silent person is 'speaking'"
        everyone = [math.degrees(m.sensor.heading_rad + d.z[0]) for m in head for d in m.detections]
        assert all(np.isfinite(everyone))
        # look_at: straight ahead (site bearing 90 deg = the robot's heading): done when the pan is there
        cmd.put(codec.encode(RobotCommand(request_id="look-1", sender="monitor", t=time.time(), action="look_at",
                                          args={"bearing_deg": 90.0})))
        cmd.put(codec.encode(RobotCommand(request_id="look-bad", sender="monitor", t=time.time(), action="look_at",
                                          args={"bearing_deg": 90.0, "track_id": 3})))
        _, bad = replies.wait_for(lambda m: m.request_id == "look-bad", 5.0)
        assert bad.state == "refused" and "exactly one" in bad.detail
        _, done = replies.wait_for(lambda m: m.request_id == "look-1" and m.state == "done", 10.0)
        _, st2 = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.t > done.t and "head" in m.extra, 5.0)
        assert abs(st2.extra["head"]["pan_deg"]) <= 2.5 and st2.extra["head"]["goal"]["why"] == "look_at"
    finally:
        stop(proc)
        s.close()


def test_after_goto_track_the_head_turns_to_the_speaker_and_sends_her_closeup(tmp_path, router):
    """The robot goes to the pair (goto_track ana); when it is there, the head (which does not turn to new voices
    in this run) turns to whoever speaks - ana - and the close-up it sends shows her face."""
    import cv2

    scenario = _scenario(tmp_path)
    t0 = time.time() + 1.0
    cfg = {"agent_id": "robot", "site": "test", "bus": router.bus(), "status_period_s": 0.5,
           "source": {"scenario": str(scenario), "t0_unix": t0, "sensor": "robot_cam"},
           "commands": {"allowed_senders": ["monitor"]}, "behaviour": {"stale_stop_s": 2.0},
           "head": {"attention": {"turn_to_new_voice": False}}}
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(cfg))
    s = bus_session(router)
    status = Collector(s, "dps/test/status/robot")
    replies = Collector(s, "dps/test/robot/robot/reply")
    images = Collector(s, "dps/test/image/robot")
    cmd = s.declare_publisher("dps/test/robot/robot/cmd")
    proc = spawn(["-m", "agents.robot.main", "--config", str(tmp_path / "robot.yaml")], stdout=subprocess.PIPE,
                 text=True)
    fuser = FakeFuser(s, "test", World(str(scenario)), t0)
    try:
        assert proc.stdout.readline().strip() == "ready"
        ana_id = fuser.ids["ana"]
        status.wait_for(lambda m: isinstance(m, AgentStatus) and ana_id in m.extra.get("tracks", []), 15.0)
        _, st0 = status.wait_for(lambda m: isinstance(m, AgentStatus) and "head" in m.extra, 5.0)
        assert abs(st0.extra["head"]["pan_deg"]) < 1.0  # no new-voice turning in this run: still ahead
        cmd.put(codec.encode(RobotCommand(request_id="go-1", sender="monitor", t=time.time(), action="goto_track",
                                          args={"track_id": ana_id, "standoff_m": 1.0, "follow": False})))
        _, done = replies.wait_for(lambda m: m.request_id == "go-1" and m.state == "done", 20.0)
        try:
            _, img = images.wait_for(lambda m: isinstance(m, Image) and m.attrs.get("source") == "head", 15.0)
        except TimeoutError:
            heads = [m.extra.get("head") for m in status.messages()][-2:]
            raise AssertionError(f"no head close-up after the goto_track was done: {heads}") from None
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.t >= img.t, 5.0)
        x, y, _ = st.extra["pose"]
        assert math.hypot(x - HOME[0], y - HOME[1]) >= 0.4  # the robot did go to the pair

        def ana_deg(m):
            x, y, _ = m.extra["pose"]
            return math.degrees(math.atan2(ANA[1] - y, ANA[0] - x))

        assert img.kind == "closeup" and img.attrs["track_id"] == ana_id and img.attrs["speaking"] is True
        assert _diff_deg(img.attrs["azimuth_site_deg"], ana_deg(st)) <= 5.0, (img.attrs, ana_deg(st))
        # the head settles on her (the close-up may be sent while it still turns: her face is in view)
        status.wait_for(lambda m: isinstance(m, AgentStatus) and m.t >= img.t and "head" in m.extra
                        and _diff_deg(m.extra["head"]["heading_site_deg"], ana_deg(m)) <= 10.0, 5.0)
        print("head status after the close-up:", st.extra["head"])  # load evidence: blocks dropped, latency
        (tmp_path / "closeup.jpg").write_bytes(img.jpeg)
        face = cv2.imdecode(np.frombuffer(img.jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert face is not None and face.shape[:2] == (img.height, img.width)
        h, w = face.shape[:2]
        # the face fills the middle of the close-up (its box with a margin around it): skin there
        assert skin_fraction(face, (w // 4, h // 4, w // 2, h // 2)) >= 0.5
    finally:
        fuser.close()
        stop(proc)
        s.close()
