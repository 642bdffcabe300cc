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
