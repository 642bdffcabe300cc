"""Hostile commands and tracks against the robot agent as a real process on a real Zenoh bus (issue 20).

Before: ``goto_point`` with x = 1e308 overflowed the planner (``OccupancyGrid.cell``) and killed the robot 0.6 s
later. Now every command is validated at the door and refused with the field named, absurd tracks are refused
before the planner or the pose filter see them, every plan has a node budget - and the robot keeps obeying.
"""

from __future__ import annotations

import math
import time

import msgpack
import numpy as np
import pytest

from agents.robot.planner import PlannerConfig, PlanStats, build_grid, plan_path
from agents.sim.robot_io import site_from_world
from agents.sim.world import World
from common import codec
from common.messages import AgentStatus, RobotCommand, Track
from tests.conftest import stop
from tests.robot._fuser import ROBOT_TRACK_ID, FakeFuser
from tests.robot.test_robot_bus import DATA, Bus, _start_robot, wait_robot_sees
from tests.spine._bus import Collector

BUDGET = 100  # A* nodes per plan in this test's robot (the planner's smallest allowed budget)
HOME = (1.2, 1.2)  # walker.yaml's robot home
NEAR, FAR = (2.2, 1.2), (8.0, 5.0)  # a hop along the wall; behind the pile, across the room


@pytest.fixture
def bus(router):
    b = Bus(router)
    yield b
    b.close()


def _deep(n: int):
    x: object = 1.0
    for _ in range(n):
        x = [x]
    return x


def _raw_command(rid: str, action: str, args) -> bytes:
    """A RobotCommand as the wire carries it, with args the encoder would refuse (NaN, too deep)."""
    d = msgpack.unpackb(codec.encode(RobotCommand(request_id=rid, sender="monitor", t=time.time(), action=action,
                                                  args={})))
    d["args"] = args
    return msgpack.packb(d, use_bin_type=True)


def test_hostile_commands_and_tracks_are_refused_and_the_robot_keeps_obeying(tmp_path, router, bus):
    t0 = time.time()
    world = World(str(DATA / "walker.yaml"))
    # the budget is absurdly small for FAR and plenty for NEAR on this site (measured on the same grid)
    cfg = PlannerConfig()
    grid = build_grid(site_from_world(world, 0.0), cfg.resolution_m, cfg.robot_radius_m + cfg.margin_m)
    need = {}
    for name, goal in (("near", NEAR), ("far", FAR)):
        st = PlanStats()
        assert plan_path(grid, HOME, goal, cfg, st) is not None
        need[name] = st.expanded
    assert need["near"] < BUDGET / 3 and need["far"] > 3 * BUDGET, need
    status = Collector(bus.s, "dps/test/status/robot")
    robot = _start_robot(tmp_path, router, DATA / "walker.yaml", t0, planner={"max_expansions": BUDGET})
    fuser = FakeFuser(bus.s, "test", world, t0)
    tracks = bus.s.declare_publisher("dps/test/tracks")
    try:
        bus.meas.wait_for(lambda m: True, 15)
        wait_robot_sees(status, robot, [1])
        # 1. commands that validate as messages but not as arguments: refused, naming the field
        hostile = [
            ("h-1", "goto_point", {"x_m": 1e308, "y_m": 1.0}, "args.x_m", "outside the site map"),
            ("h-2", "goto_point", {"x_m": 1.0, "y_m": -1e308}, "args.y_m", "outside the site map"),
            ("h-3", "patrol", {"waypoints": [[1.0, 1.0], [1e308, -1e308]]}, "args.waypoints", "point 1"),
            ("h-4", "patrol", {"waypoints": [[1.0, 1.0]] * 10_000}, "args.waypoints", "10000 points"),
            ("h-5", "patrol", {"waypoints": [[1.0, 1.0], [500.0, -300.0]]}, "args.waypoints", "outside the site"),
            ("h-6", "goto_point", {f"k{i}": 0.0 for i in range(10_000)}, "args", "10000 arguments"),
            ("h-7", "goto_point", {"x_m": 1.0, "y_m": 1.0, "more": _deep(20)}, "args", "args.more: nested deeper"),
            ("h-8", "goto_point", {"x_m": "1e308", "y_m": 1.0}, "args.x_m", "valid number"),
            ("h-9", "goto_track", {"track_id": 1, "standoff_m": 1e308}, "args.standoff_m", "less than or equal"),
        ]
        for rid, action, args, _, _ in hostile:
            bus.send(rid, action, args)
        # 2. commands the decoder refuses (NaN; nested deeper than the codec's 32): counted, no reply possible
        bus.cmd.put(_raw_command("h-nan", "patrol", {"waypoints": [[1.0, 1.0], [float("nan"), 2.0]]}))
        bus.cmd.put(_raw_command("h-deep", "goto_point", {"x_m": 1.0, "y_m": 1.0, "more": _deep(100)}))
        # 3. fused tracks with absurd values, the robot's own (entity robot: its pose filter) among them
        evil = {7: dict(x=np.array([1e300, 3.0, 0.0, 0.0])), 8: dict(x=np.array([4.0, 3.0, 1e300, -1e300])),
                9: dict(P=np.diag([1e300, 1e300, 1.0, 1.0])),
                ROBOT_TRACK_ID: dict(x=np.array([1e308, -1e308, 0.0, 0.0]), entity="robot")}
        for _ in range(12):  # more than the pose filter's reset_after_rejects
            for tid, kw in evil.items():
                d = dict(id=tid, t=time.time(), x=np.array([4.0, 3.0, 0.0, 0.0]), P=np.eye(4) * 0.05,
                         status="confirmed", sources=["evil"])
                d.update(kw)
                tracks.put(codec.encode(Track(**d)))
            time.sleep(0.05)
        for rid, _, _, field, reason in hostile:
            _, r = bus.reply(rid, "refused", 15)
            assert r.detail.startswith(f"bad arguments: {field}") and reason in r.detail, (rid, r.detail)
            assert len(r.detail) < 600, (rid, len(r.detail))
        bus.send("h-10", "goto_track", {"track_id": 7})  # the absurd track never became a target
        _, r = bus.reply("h-10", "refused", 15)
        assert "unknown track 7" in r.detail, r.detail
        assert robot.poll() is None, "the robot died"

        def counted(m):
            refused = m.extra.get("commands", {}).get("refused", {})
            return (isinstance(m, AgentStatus) and m.t > time.time() - 1.5
                    and m.rejected.get("non_finite", 0) >= 1 and m.rejected.get("bad_shape", 0) >= 1
                    and m.counters.get("track_refused:x", 0) >= 3 * 12 and m.counters.get("track_refused:P", 0) >= 12
                    and refused.get("args.x_m", 0) >= 2 and refused.get("args.waypoints", 0) >= 3
                    and refused.get("args", 0) >= 2 and refused.get("args.y_m", 0) >= 1)
        try:
            _, st = status.wait_for(counted, 10)
        except TimeoutError:
            last = [m for m in status.messages() if isinstance(m, AgentStatus)][-1]
            raise AssertionError(f"not counted: rejected {last.rejected}, counters {last.counters}, "
                                 f"commands {last.extra.get('commands')}") from None
        print(f"hostile: robot rejected {st.rejected}, refused {st.extra['commands']['refused']}, "
              f"tracks refused {({k: v for k, v in st.counters.items() if k.startswith('track_refused')})}")
        assert not any(k.startswith(("inbox_error", "handler_error")) for k in st.counters), st.counters
        # its pose was not moved by the absurd robot track (it is still near home)
        assert np.hypot(*(np.array(st.extra["pose"][:2]) - HOME)) < 0.5, st.extra["pose"]
        # 4. an absurd but valid plan: no path within the budget, answered at once, nothing else searched
        bus.send("b-1", "goto_point", {"x_m": FAR[0], "y_m": FAR[1]})
        bus.reply("b-1", "accepted", 10)
        _, fail = bus.reply("b-1", "failed", 10)
        assert f"no path within budget ({BUDGET} nodes)" in fail.detail, fail.detail
        _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.extra.get("planner", {}).get(
            "over_budget", 0) >= 1, 10)
        assert st.extra["planner"]["budget"] == BUDGET and st.extra["planner"]["last_expanded"] <= BUDGET
        # 5. and it still obeys a valid command: drives to NEAR and arrives
        t_cmd = time.time()
        bus.send("ok-1", "goto_point", {"x_m": NEAR[0], "y_m": NEAR[1]})
        bus.reply("ok-1", "accepted", 10)
        _, done = bus.reply("ok-1", "done", 30)
        rob = [o for _, m in bus.truth.items if m.t >= t_cmd for o in m.objects if o.kind == "robot"]
        assert math.hypot(rob[-1].x_m - NEAR[0], rob[-1].y_m - NEAR[1]) < 0.35, (rob[-1], done.detail)
        assert max(math.hypot(o.vx_mps, o.vy_mps) for o in rob) > 0.1  # it moved to get there
        assert robot.poll() is None
    finally:
        fuser.close()
        tracks.undeclare()
        assert stop(robot) == 0
