"""Robot commands with request ids: validation, idempotency, acknowledgement, progress and result.

The operator's "five buttons to remotely control the robot" (002 Fig. 17) become ``RobotCommand`` messages
(``request_id, sender, t, action, args``). For every request the robot answers ``RobotReply`` messages:

    accepted | refused(reason)  ->  running(progress in [0, 1]) ...  ->  done | failed(reason)

Rules:

- a request id seen before is never executed again: the robot replies with that request's latest state;
- a sender outside ``allowed_senders``, an unknown action, or arguments that do not validate are refused
  with a reason naming the field;
- a new motion command preempts the running one, which ends ``failed`` ("preempted by <id>").

The handler is transport-free: it returns :class:`ReplyState` records and the agent publishes them.
Actions are executed through an :class:`Executor` (the agent's :class:`BehaviourExecutor` drives
``behaviours.Behaviours``; ``verify_voice`` runs as a job reported through :meth:`CommandHandler.report`).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Protocol

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from common.messages import ROBOT_ACTIONS


class _Args(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError("must be finite")
    return v


class GotoTrackArgs(_Args):
    track_id: int = Field(ge=0, description="id of the fused track to go to")
    standoff_m: float | None = Field(None, ge=0.3, le=20.0, description="stop distance (None = configured)")
    follow: bool = Field(True, description="keep the standoff while the track moves")


class GotoPointArgs(_Args):
    x_m: float
    y_m: float

    @field_validator("x_m", "y_m")
    @classmethod
    def _fin(cls, v: float) -> float:
        return _finite(v)


class PatrolArgs(_Args):
    waypoints: list[tuple[float, float]] = Field(min_length=1, max_length=200, description="site (x_m, y_m)")
    loop: bool = True

    @field_validator("waypoints")
    @classmethod
    def _fin(cls, v: list[tuple[float, float]]) -> list[tuple[float, float]]:
        for x, y in v:
            _finite(x), _finite(y)
        return v


class NudgeArgs(_Args):
    dx_m: float = Field(0.0, ge=-2.0, le=2.0, description="site-frame displacement")
    dy_m: float = Field(0.0, ge=-2.0, le=2.0, description="site-frame displacement")


class VerifyVoiceArgs(_Args):
    track_id: int = Field(ge=0, description="the track of the person asked to identify themselves")
    prompt: str | None = Field(None, max_length=300, description="text spoken to the person (None = configured)")


class NoArgs(_Args):
    pass


ACTION_ARGS: dict[str, type[_Args]] = {
    "goto_track": GotoTrackArgs, "goto_point": GotoPointArgs, "patrol": PatrolArgs, "nudge": NudgeArgs,
    "verify_voice": VerifyVoiceArgs, "stop": NoArgs, "estop": NoArgs, "home": NoArgs,
}
assert set(ACTION_ARGS) == set(ROBOT_ACTIONS)
MOTION_ACTIONS = {"goto_track", "goto_point", "patrol", "nudge", "home", "stop", "estop"}


class CommandConfig(BaseModel):
    """Who may command the robot and how much the robot remembers."""

    model_config = ConfigDict(extra="forbid")
    allowed_senders: list[str] = Field(default_factory=lambda: ["monitor", "fusion"],
                                       description="sender ids allowed to command this robot")
    remember_requests: int = Field(1000, ge=10, le=100000, description="request ids kept for de-duplication")
    progress_period_s: float = Field(0.5, gt=0, description="minimum period of 'running' progress replies")


@dataclass(frozen=True)
class ReplyState:
    """The latest state of one request (becomes a RobotReply)."""

    request_id: str
    state: str  # accepted | refused | running | done | failed
    detail: str = ""
    progress: float = 0.0


class Executor(Protocol):
    """Starts actions. ``start`` returns a mission id (motion) or None (job); raises ValueError/KeyError/
    RuntimeError with the reason to refuse."""

    def start(self, action: str, args: _Args, request_id: str) -> int | None: ...


def _bad_args(e: ValidationError) -> str:
    parts = []
    for err in e.errors():
        loc = ".".join(str(x) for x in err["loc"]) or "args"
        parts.append(f"args.{loc}: {err['msg']}")
    return "bad arguments: " + "; ".join(parts)


class CommandHandler:
    """Request bookkeeping. State: the remembered requests, the running motion request, open jobs."""

    def __init__(self, executor: Executor, cfg: CommandConfig | None = None):
        self.cfg = cfg or CommandConfig()
        self.executor = executor
        self.requests: collections.OrderedDict[str, ReplyState] = collections.OrderedDict()
        self.motion: tuple[str, int] | None = None  # (request id, mission id)
        self.jobs: set[str] = set()
        self._last_progress_t: dict[str, float] = {}
        self.duplicates = 0
        self.refused = 0

    def _remember(self, r: ReplyState) -> ReplyState:
        self.requests[r.request_id] = r
        self.requests.move_to_end(r.request_id)
        while len(self.requests) > self.cfg.remember_requests:
            self.requests.popitem(last=False)
        return r

    def _refuse(self, rid: str, reason: str) -> list[ReplyState]:
        self.refused += 1
        return [self._remember(ReplyState(rid, "refused", reason))] if rid else [ReplyState("", "refused", reason)]

    def handle(self, request_id: Any, sender: Any, action: Any, args: Any) -> list[ReplyState]:
        """Handle one command; returns the replies to send now (its ack, possibly a preempted request's end)."""
        if not isinstance(request_id, str) or not request_id or len(request_id) > 200:
            return self._refuse("", "bad request_id: must be a non-empty string of at most 200 characters")
        if request_id in self.requests:
            self.duplicates += 1
            return [self.requests[request_id]]
        if sender not in self.cfg.allowed_senders:
            return self._refuse(request_id, f"sender {sender!r} is not allowed to command this robot")
        if action not in ACTION_ARGS:
            return self._refuse(request_id, f"unknown action {action!r}; known: {', '.join(ROBOT_ACTIONS)}")
        if not isinstance(args, dict):
            return self._refuse(request_id, "bad arguments: args must be a mapping")
        try:
            parsed = ACTION_ARGS[action].model_validate(args)
        except ValidationError as e:
            return self._refuse(request_id, _bad_args(e))
        try:
            mission = self.executor.start(action, parsed, request_id)
        except (ValueError, KeyError, RuntimeError) as e:
            reason = e.args[0] if e.args else str(e)
            return self._refuse(request_id, f"{action}: {reason}")
        out = []
        if action in MOTION_ACTIONS:
            if self.motion is not None:
                old = self.requests.get(self.motion[0])
                if old is not None and old.state in ("accepted", "running"):
                    out.append(self._remember(ReplyState(old.request_id, "failed", f"preempted by {request_id}",
                                                         old.progress)))
            self.motion = (request_id, int(mission))
        else:
            self.jobs.add(request_id)
        out.insert(0, self._remember(ReplyState(request_id, "accepted", f"{action} accepted")))
        return out

    def report(self, request_id: str, state: str, detail: str = "", progress: float = 0.0,
               t_s: float | None = None) -> ReplyState | None:
        """A job's or mission's new state; returns the reply to send (None if unchanged / rate-limited)."""
        old = self.requests.get(request_id)
        if old is None or old.state in ("refused", "done", "failed"):
            return None
        new = replace(old, state=state, detail=detail, progress=float(min(max(progress, 0.0), 1.0)))
        if state == "running" and old.state == "running":
            last = self._last_progress_t.get(request_id, -math.inf)
            if t_s is not None and t_s - last < self.cfg.progress_period_s:
                self.requests[request_id] = new  # keep the latest for duplicates, do not send
                return None
        if t_s is not None:
            self._last_progress_t[request_id] = t_s
        if state in ("done", "failed"):
            self.jobs.discard(request_id)
            self._last_progress_t.pop(request_id, None)
        return self._remember(new)

    def poll_mission(self, mission: int, state: str, progress: float, detail: str,
                     t_s: float) -> ReplyState | None:
        """Map the behaviour's current mission status onto the running motion request."""
        if self.motion is None or self.motion[1] != mission:
            return None
        rid = self.motion[0]
        if state in ("done", "failed"):
            r = self.report(rid, state, detail, progress if state == "failed" else 1.0, t_s)
            if r is not None:
                self.motion = None
            return r
        if state == "running":
            return self.report(rid, "running", detail, progress, t_s)
        return None


class BehaviourExecutor:
    """Maps actions onto ``behaviours.Behaviours`` (motion) and a voice-job callback."""

    def __init__(self, behaviours, pose_xy: Callable[[], tuple[float, float]],
                 start_voice: Callable[[VerifyVoiceArgs, str], None] | None = None):
        self.beh = behaviours
        self.pose_xy = pose_xy
        self.start_voice = start_voice

    def start(self, action: str, args: _Args, request_id: str) -> int | None:
        b = self.beh
        if action in ("goto_track", "verify_voice"):
            tv = b.tracks.get(args.track_id)
            if tv is not None and tv.entity is not None:
                raise ValueError(f"track {args.track_id} is the known entity {tv.entity!r}, not an intruder")
        if action == "goto_track":
            b.goto_track(args.track_id, args.standoff_m, args.follow)
        elif action == "goto_point":
            self._check_point(args.x_m, args.y_m)
            b.goto_point((args.x_m, args.y_m))
        elif action == "patrol":
            for x, y in args.waypoints:
                self._check_point(x, y)
            b.patrol(args.waypoints, args.loop)
        elif action == "nudge":
            x, y = self.pose_xy()
            b.goto_point((x + args.dx_m, y + args.dy_m), mode="goto_point")
        elif action == "home":
            b.home()
        elif action == "stop":
            b.stop()
        elif action == "estop":
            b.estop()
        elif action == "verify_voice":
            if self.start_voice is None:
                raise RuntimeError("voice verification is not available on this robot")
            if args.track_id not in b.tracks:
                raise KeyError(f"unknown track {args.track_id}")
            self.start_voice(args, request_id)
            return None
        return b.status.mission

    def _check_point(self, x: float, y: float) -> None:
        g = self.beh.planner.grid
        if not g.inside(*g.cell(x, y)):
            raise ValueError(f"point ({x:.2f}, {y:.2f}) is outside the site map")
