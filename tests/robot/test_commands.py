"""Command handling: idempotent request ids, refusals with reasons, progress and results from the behaviour."""

import numpy as np
import pytest

from agents.robot.behaviours import TrackView
from agents.robot.commands import BehaviourExecutor, CommandConfig, CommandHandler
from agents.robot.planner import SiteMap
from agents.robot.simloop import ClosedLoop

SITE = SiteMap(0, 0, 10, 8)


def _setup():
    loop = ClosedLoop(SITE, (1.0, 1.0, 0.0), [], seed=1)
    loop.run(0.2)
    ex = BehaviourExecutor(loop.beh, lambda: tuple(loop.pose.pose()[:2]))
    h = CommandHandler(ex, CommandConfig(allowed_senders=["monitor"], progress_period_s=0.5))
    return loop, h


def _run(loop, h, seconds):
    replies = []
    for _ in range(int(seconds / loop.dt_s)):
        loop.step()
        st = loop.beh.status
        r = h.poll_mission(st.mission, st.state, st.progress, st.detail, loop.t_s)
        if r is not None:
            replies.append(r)
    return replies


def test_duplicate_request_id_is_not_executed_twice():
    loop, h = _setup()
    [ack] = h.handle("r1", "monitor", "goto_point", {"x_m": 8.0, "y_m": 6.0})
    assert ack.state == "accepted"
    mission = loop.beh.status.mission
    replies = _run(loop, h, 3.0)
    assert replies and all(r.state == "running" for r in replies)
    assert all(b.progress >= a.progress for a, b in zip(replies, replies[1:]))
    pos_before = loop.drive.true_pose()[:2].copy()
    # the same request again: same state back, the mission is not restarted (same mission id, progress kept)
    [dup] = h.handle("r1", "monitor", "goto_point", {"x_m": 8.0, "y_m": 6.0})
    assert dup.state == "running" and dup.progress == pytest.approx(replies[-1].progress, abs=0.2)
    assert loop.beh.status.mission == mission and h.duplicates == 1
    rest = _run(loop, h, 30.0)
    assert rest[-1].state == "done" and rest[-1].progress == 1.0
    assert np.hypot(*(loop.drive.true_pose()[:2] - (8.0, 6.0))) < 0.3
    assert np.hypot(*(pos_before - (8.0, 6.0))) > 1.0
    [dup2] = h.handle("r1", "monitor", "goto_point", {"x_m": 8.0, "y_m": 6.0})
    assert dup2.state == "done" and loop.beh.status.mission == mission


@pytest.mark.parametrize("sender,action,args,reason", [
    ("intruder", "goto_point", {"x_m": 1, "y_m": 1}, "sender 'intruder' is not allowed"),
    ("monitor", "fly", {}, "unknown action 'fly'"),
    ("monitor", "goto_point", {"x_m": 1}, "args.y_m: Field required"),
    ("monitor", "goto_point", {"x_m": "left", "y_m": 1}, "args.x_m"),
    ("monitor", "goto_point", {"x_m": float("nan"), "y_m": 1}, "args.x_m: Value error, must be finite"),
    ("monitor", "goto_point", {"x_m": 50.0, "y_m": 1}, "outside the site map"),
    ("monitor", "goto_track", {"track_id": 7}, "unknown track 7"),
    ("monitor", "goto_track", {"track_id": 1, "speed": 3}, "args.speed: Extra inputs are not permitted"),
    ("monitor", "patrol", {"waypoints": []}, "args.waypoints"),
    ("monitor", "nudge", {"dx_m": 5.0}, "args.dx_m"),
    ("monitor", "goto_point", [1, 2], "args must be a mapping"),
    ("monitor", "verify_voice", {"track_id": 1}, "voice verification is not available"),
    ("monitor", "goto_track", {"track_id": 2}, "track 2 is the known entity 'robot'"),
])
def test_malformed_or_unauthorised_command_refused_with_reason(sender, action, args, reason):
    loop, h = _setup()
    loop.beh.on_track(TrackView(1, loop.t_s, np.array([5.0, 5.0, 0, 0]), "confirmed", loop.t_s))
    loop.beh.on_track(TrackView(2, loop.t_s, np.array([1.0, 1.0, 0, 0]), "confirmed", loop.t_s, entity="robot"))
    [r] = h.handle("bad-1", sender, action, args)
    assert r.state == "refused" and reason in r.detail, r.detail
    assert loop.beh.status.state == "idle"
    # the refusal is remembered too
    [again] = h.handle("bad-1", "monitor", "goto_point", {"x_m": 2.0, "y_m": 2.0})
    assert again.state == "refused" and loop.beh.status.state == "idle"


def test_bad_request_id_refused_and_preemption():
    loop, h = _setup()
    assert h.handle("", "monitor", "stop", {})[0].state == "refused"
    assert h.handle(None, "monitor", "stop", {})[0].state == "refused"
    h.handle("a", "monitor", "goto_point", {"x_m": 8.0, "y_m": 6.0})
    _run(loop, h, 1.0)
    replies = h.handle("b", "monitor", "estop", {})
    assert [(r.request_id, r.state) for r in replies] == [("b", "accepted"), ("a", "failed")]
    assert "preempted by b" in replies[1].detail
    rest = _run(loop, h, 2.0)
    assert rest[-1].request_id == "b" and rest[-1].state == "done"
    # estop latched: motion refused until stop
    assert h.handle("c", "monitor", "home", {})[0].state == "refused"
    h.handle("d", "monitor", "stop", {})
    assert _run(loop, h, 1.0)[-1].state == "done"
    assert h.handle("e", "monitor", "home", {})[0].state == "accepted"


def _deep(n: int):
    x: object = 1.0
    for _ in range(n):
        x = [x]
    return x


# the site is 10 x 8 m (SITE); a point may lie CommandConfig.site_margin_m (0.5 m) outside it
@pytest.mark.parametrize("action,args,field,reason", [
    ("goto_point", {"x_m": 1e308, "y_m": 1.0}, "args.x_m", "1e+308 is outside the site map (x in [-0.5, 10.5] m)"),
    ("goto_point", {"x_m": 1.0, "y_m": -1e308}, "args.y_m", "outside the site map (y in [-0.5, 8.5] m)"),
    ("goto_point", {"x_m": 10.6, "y_m": 1.0}, "args.x_m", "outside the site map"),
    ("goto_point", {"x_m": "1e308", "y_m": 1.0}, "args.x_m", "Input should be a valid number"),
    ("goto_point", {"x_m": True, "y_m": 1.0}, "args.x_m", "Input should be a valid number"),
    ("goto_point", {"x_m": 10 ** 400, "y_m": 1.0}, "args.x_m", "Input should be a valid number"),
    ("goto_point", {"x_m": float("inf"), "y_m": 1.0}, "args.x_m", "must be finite"),
    ("goto_point", {"x_m": 1.0, "y_m": 1.0, "z_m": 0.0}, "args", "args.z_m: Extra inputs are not permitted"),
    ("patrol", {"waypoints": [[1.0, 1.0], [float("nan"), 2.0]]}, "args.waypoints", "point 1: must be finite"),
    ("patrol", {"waypoints": [[1.0, 1.0]] * 10_000}, "args.waypoints", "10000 points, at most 200"),
    ("patrol", {"waypoints": [[1.0, 1.0], [2.0, 2.0], [500.0, 2.0]]}, "args.waypoints",
     "point 2: (500, 2) is outside the site map"),
    ("patrol", {"waypoints": [[1.0, 1.0], [1e308, -1e308]]}, "args.waypoints", "point 1: (1e+308, -1e+308) is outside"),
    ("patrol", {"waypoints": [[1.0, 1.0, 1.0]]}, "args.waypoints", "args.waypoints.0"),
    ("patrol", {"waypoints": [[1.0, 1.0]], "loop": "yes"}, "args.loop", "Input should be a valid boolean"),
    ("goto_point", {"x_m": 1.0, "y_m": 1.0, "extra": _deep(10)}, "args", "args.extra: nested deeper than 3"),
    ("goto_point", {f"k{i}": 0.0 for i in range(10_000)}, "args", "args: 10000 arguments, at most 8"),
    ("goto_track", {"track_id": [0] * 100_000}, "args.track_id", "args.track_id: more than 408 values"),
    ("goto_track", {"x" * 1000: 1}, "args", "is not a name of at most 64 characters"),
    ("goto_track", {"track_id": 2 ** 70}, "args.track_id", "args.track_id"),
    ("goto_track", {"track_id": 1, "standoff_m": 1e308}, "args.standoff_m", "args.standoff_m"),
    ("verify_voice", {"track_id": 1, "prompt": "-w /tmp/owned.wav"}, "args.prompt", "not starting with '-'"),
    ("verify_voice", {"track_id": 1, "prompt": "hello\x1b[2J"}, "args.prompt", "must be printable"),
    ("goto_point", {"x_m": 1.0, "y_m": "x" * 100_000}, "args.y_m", "a text of 100000 characters"),
])
def test_hostile_arguments_refused_at_the_door_naming_the_field(action, args, field, reason):
    loop, h = _setup()
    loop.beh.on_track(TrackView(1, loop.t_s, np.array([5.0, 5.0, 0, 0]), "confirmed", loop.t_s))
    [r] = h.handle("evil-1", "monitor", action, args)
    assert r.state == "refused" and reason in r.detail, r.detail
    assert r.detail.startswith(f"bad arguments: {field}"), r.detail
    assert len(r.detail) < 600, len(r.detail)  # a reason never echoes what the sender wrote at length
    assert h.refusals == {field: 1} and h.refused == 1
    assert loop.beh.status.state == "idle" and loop.beh.status.mission == 0
    # and the robot still obeys a valid command
    [ok] = h.handle("good-1", "monitor", "goto_point", {"x_m": 8.0, "y_m": 6.0})
    assert ok.state == "accepted", ok.detail


def test_points_within_the_margin_accepted_and_the_margin_configurable():
    loop, h = _setup()
    assert h.handle("a", "monitor", "goto_point", {"x_m": 10.4, "y_m": -0.4})[0].state == "accepted"
    assert h.handle("b", "monitor", "patrol", {"waypoints": [[1, 1], [10.5, 8.5]]})[0].state == "accepted"
    ex = BehaviourExecutor(loop.beh, lambda: tuple(loop.pose.pose()[:2]))
    strict = CommandHandler(ex, CommandConfig(allowed_senders=["monitor"], site_margin_m=0.0, max_waypoints=3))
    r = strict.handle("c", "monitor", "goto_point", {"x_m": 10.01, "y_m": 1.0})[0]
    assert r.state == "refused" and "x in [0, 10] m" in r.detail, r.detail
    r = strict.handle("d", "monitor", "patrol", {"waypoints": [[1, 1]] * 4})[0]
    assert r.state == "refused" and "4 points, at most 3" in r.detail, r.detail


@pytest.mark.parametrize("sender,action", [("x" * 1_000_000, "stop"), ("monitor", "y" * 1_000_000),
                                           (["monitor"], "stop"), ("monitor", {"a": 1})])
def test_hostile_sender_or_action_refused_with_a_short_reason(sender, action):
    loop, h = _setup()
    [r] = h.handle("evil-2", sender, action, {})
    assert r.state == "refused" and len(r.detail) < 300, r.detail[:300]
    assert set(h.refusals) <= {"sender", "action"} and h.refused == 1


def test_an_exception_from_the_executor_refuses_the_command_and_is_counted():
    class Broken:
        def start(self, action, args, request_id):
            raise OverflowError("cannot convert float infinity to integer")

    h = CommandHandler(Broken(), CommandConfig(allowed_senders=["monitor"]))
    [r] = h.handle("r", "monitor", "stop", {})
    assert r.state == "refused" and "robot error OverflowError" in r.detail
    assert h.refusals == {"error:OverflowError": 1}
