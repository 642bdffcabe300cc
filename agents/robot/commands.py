"""Robot commands with request ids: validation, idempotency, acknowledgement, progress and result.

The operator's "five buttons to remotely control the robot" (002 Fig. 17) become ``RobotCommand`` messages
(``request_id, sender, t, action, args``). For every request the robot answers ``RobotReply`` messages:

    accepted | refused(reason)  ->  running(progress in [0, 1]) ...  ->  done | failed(reason)

Rules:

- a request id seen before is never executed again: the robot replies with that request's latest state;
- a sender outside ``allowed_senders``, an unknown action, or arguments that do not validate are refused
  with a reason naming the field;
- a new motion command preempts the running one, which ends ``failed`` ("preempted by <id>").

The door (:meth:`CommandHandler.handle`) validates everything before any arithmetic: the args map's shape first
(at most ``max_args_keys`` keys, names of at most 64 characters, nesting at most ``max_args_depth``, at most
``max_args_values`` values per argument, a patrol of at most ``max_waypoints`` points), then each argument's type
(numbers are numbers - no strings, no booleans - and finite), then every point against the site map's bounds
plus ``site_margin_m``. A refusal names the field (``args.x_m``, ``args.waypoints.3``, ``sender``, ...) and the
reason, is counted by field (``refusals``), and nothing moves; the text of a reason quotes at most 60 characters
of anything the sender wrote.

The handler is transport-free: it returns :class:`ReplyState` records and the agent publishes them.
Actions are executed through an :class:`Executor` (the agent's :class:`BehaviourExecutor` drives
``behaviours.Behaviours``; ``verify_voice`` runs as a job reported through :meth:`CommandHandler.report`).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, replace
from typing import Annotated, Any, Callable, Protocol

from pydantic import (BaseModel, ConfigDict, Field, Strict, ValidationError, ValidationInfo, field_validator,
                      model_validator)

from common.messages import ROBOT_ACTIONS


class _Args(BaseModel):
    model_config = ConfigDict(extra="forbid")


# numbers are numbers: no "1e308" strings, no booleans, no integers beyond a float (strict mode)
Num = Annotated[float, Strict()]
Flag = Annotated[bool, Strict()]
TrackId = Annotated[int, Strict(), Field(ge=0, lt=2 ** 53)]
MAX_WAYPOINTS = 200  # the schema's bound; CommandConfig.max_waypoints may lower it


@dataclass(frozen=True)
class SiteBounds:
    """The site map's extent (m) and the margin a commanded point may lie outside it."""

    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float
    margin_m: float = 0.5

    def problem(self, x: float, y: float) -> str | None:
        """Why the point is not acceptable (None when it is): comparisons only, no arithmetic on ``x``, ``y``."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return "must be finite"
        m = self.margin_m
        if not (self.x_min_m - m <= x <= self.x_max_m + m and self.y_min_m - m <= y <= self.y_max_m + m):
            return (f"({_num(x)}, {_num(y)}) is outside the site map (x in [{self.x_min_m - m:g}, "
                    f"{self.x_max_m + m:g}], y in [{self.y_min_m - m:g}, {self.y_max_m + m:g}] m)")
        return None

    def axis_problem(self, axis: str, v: float) -> str | None:
        """Why the coordinate ``v`` along ``axis`` ("x" or "y") is not acceptable (None when it is)."""
        lo, hi = (self.x_min_m, self.x_max_m) if axis == "x" else (self.y_min_m, self.y_max_m)
        m = self.margin_m
        if not (math.isfinite(v) and lo - m <= v <= hi + m):
            return f"{_num(v)} is outside the site map ({axis} in [{lo - m:g}, {hi + m:g}] m)"
        return None


def _num(v: float) -> str:
    return f"{v:.6g}"


def _quote(v: Any, n: int = 60) -> str:
    """repr of something a sender wrote, at most ``n`` characters (a reason never echoes a megabyte)."""
    r = repr(v) if not isinstance(v, str) or len(v) <= 4 * n else repr(v[: 4 * n])
    return r if len(r) <= n else r[: n - 3] + "..."


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError("must be finite")
    return v


def _bounds(info: ValidationInfo) -> SiteBounds | None:
    ctx = info.context
    return ctx.get("bounds") if isinstance(ctx, dict) else None


class GotoTrackArgs(_Args):
    track_id: TrackId = Field(description="id of the fused track to go to")
    standoff_m: Num | None = Field(None, ge=0.3, le=20.0, description="stop distance (None = configured)")
    follow: Flag = Field(True, description="keep the standoff while the track moves")


class GotoPointArgs(_Args):
    x_m: Num = Field(description="site frame, inside the map (+ margin)")
    y_m: Num = Field(description="site frame, inside the map (+ margin)")

    @field_validator("x_m", "y_m")
    @classmethod
    def _inside(cls, v: float, info: ValidationInfo) -> float:
        _finite(v)
        b = _bounds(info)
        why = None if b is None else b.axis_problem(info.field_name[0], v)
        if why is not None:
            raise ValueError(why)
        return v


class PatrolArgs(_Args):
    waypoints: list[tuple[Num, Num]] = Field(min_length=1, max_length=MAX_WAYPOINTS,
                                             description="site (x_m, y_m), each inside the map (+ margin)")
    loop: Flag = True

    @field_validator("waypoints")
    @classmethod
    def _inside(cls, v: list[tuple[float, float]], info: ValidationInfo) -> list[tuple[float, float]]:
        b = _bounds(info)
        for k, (x, y) in enumerate(v):
            why = (None if math.isfinite(x) and math.isfinite(y) else "must be finite") if b is None else \
                b.problem(x, y)
            if why is not None:
                raise ValueError(f"point {k}: {why}")
        return v


class NudgeArgs(_Args):
    dx_m: Num = Field(0.0, ge=-2.0, le=2.0, description="site-frame displacement")
    dy_m: Num = Field(0.0, ge=-2.0, le=2.0, description="site-frame displacement")


class VerifyVoiceArgs(_Args):
    track_id: TrackId = Field(description="the track of the person asked to identify themselves")
    prompt: str | None = Field(None, max_length=300, description="text spoken to the person (None = configured)")

    @field_validator("prompt")
    @classmethod
    def _printable(cls, v: str | None) -> str | None:
        # spoken through espeak-ng's command line: no control characters, and no leading '-' (an option)
        if v is not None and (not v.isprintable() or v.lstrip().startswith("-")):
            raise ValueError("must be printable text not starting with '-'")
        return v


class LookAtArgs(_Args):
    """``look_at``: turn the head to a site-frame bearing (deg, counter-clockwise from +x) or to a track."""

    bearing_deg: Num | None = Field(None, ge=-360.0, le=360.0, description="site-frame bearing to look along")
    track_id: TrackId | None = Field(None, description="the fused track to look at (followed while it lasts)")

    @model_validator(mode="after")
    def _one(self) -> "LookAtArgs":
        if (self.bearing_deg is None) == (self.track_id is None):
            raise ValueError("give exactly one of bearing_deg and track_id")
        return self


class NoArgs(_Args):
    pass


ACTION_ARGS: dict[str, type[_Args]] = {
    "goto_track": GotoTrackArgs, "goto_point": GotoPointArgs, "patrol": PatrolArgs, "nudge": NudgeArgs,
    "verify_voice": VerifyVoiceArgs, "look_at": LookAtArgs, "stop": NoArgs, "estop": NoArgs, "home": NoArgs,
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
    site_margin_m: float = Field(0.5, ge=0, le=10.0, description="a commanded point may lie this far outside "
                                 "the site map's bounds (the planner then goes to the nearest free cell)")
    max_waypoints: int = Field(MAX_WAYPOINTS, ge=1, le=MAX_WAYPOINTS, description="points of a patrol at most")
    max_args_keys: int = Field(8, ge=1, le=64, description="keys of a command's args map at most")
    max_args_depth: int = Field(3, ge=1, le=16, description="nesting of a command's args at most (waypoints: 2)")
    max_args_values: int = Field(2 * MAX_WAYPOINTS + 8, ge=16, le=100_000,
                                 description="values under one argument at most")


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


def _loc(err: dict) -> str:
    return "args" + "".join(f".{_quote(x, 40) if not isinstance(x, (str, int)) else str(x)[:40]}"
                            for x in err["loc"])


def _bad_args(e: ValidationError, max_parts: int = 4) -> tuple[str, str]:
    """(the first field, the reason naming the fields: at most ``max_parts``, the rest counted)."""
    errs = e.errors(include_url=False, include_input=False)
    parts = [f"{_loc(err)}: {str(err['msg'])[:200]}" for err in errs[:max_parts]]
    if len(errs) > max_parts:
        parts.append(f"and {len(errs) - max_parts} more")
    return (_loc(errs[0]) if errs else "args"), "bad arguments: " + "; ".join(parts)


def args_shape_problem(args: dict, cfg: CommandConfig) -> tuple[str, str] | None:
    """(field, reason) when the args map is too big or too deep, before any validation of its values (an
    iterative walk that stops at the first excess: a hostile map costs at most ``max_args_values`` steps)."""
    if len(args) > cfg.max_args_keys:
        return "args", f"{len(args)} arguments, at most {cfg.max_args_keys}"
    for k, v in args.items():
        if not isinstance(k, str) or len(k) > 64:
            return "args", f"argument name {_quote(k)} is not a name of at most 64 characters"
        field = f"args.{k}"
        if k == "waypoints" and isinstance(v, (list, tuple)) and len(v) > cfg.max_waypoints:
            return field, f"{len(v)} points, at most {cfg.max_waypoints}"
        n, stack = 0, [(v, 1)]
        while stack:
            x, depth = stack.pop()
            n += 1
            if n > cfg.max_args_values:
                return field, f"more than {cfg.max_args_values} values"
            if isinstance(x, (list, tuple, dict)):
                if depth >= cfg.max_args_depth:
                    return field, f"nested deeper than {cfg.max_args_depth}"
                if len(x) > cfg.max_args_values:
                    return field, f"more than {cfg.max_args_values} values"
                stack.extend((y, depth + 1) for y in (x.values() if isinstance(x, dict) else x))
            elif isinstance(x, str) and len(x) > 1000:
                return field, f"a text of {len(x)} characters, at most 1000"
    return None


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
        self.refusals: collections.Counter[str] = collections.Counter()  # by field (bounded set of names)

    def _remember(self, r: ReplyState) -> ReplyState:
        self.requests[r.request_id] = r
        self.requests.move_to_end(r.request_id)
        while len(self.requests) > self.cfg.remember_requests:
            self.requests.popitem(last=False)
        return r

    def _refuse(self, rid: str, reason: str, field: str = "") -> list[ReplyState]:
        self.refused += 1
        self.refusals[field or "command"] += 1
        return [self._remember(ReplyState(rid, "refused", reason))] if rid else [ReplyState("", "refused", reason)]

    def handle(self, request_id: Any, sender: Any, action: Any, args: Any) -> list[ReplyState]:
        """Handle one command; returns the replies to send now (its ack, possibly a preempted request's end)."""
        if not isinstance(request_id, str) or not request_id or len(request_id) > 200:
            return self._refuse("", "bad request_id: must be a non-empty string of at most 200 characters",
                                "request_id")
        if request_id in self.requests:
            self.duplicates += 1
            return [self.requests[request_id]]
        if not isinstance(sender, str) or sender not in self.cfg.allowed_senders:
            return self._refuse(request_id, f"sender {_quote(sender)} is not allowed to command this robot", "sender")
        if not isinstance(action, str) or action not in ACTION_ARGS:
            return self._refuse(request_id, f"unknown action {_quote(action)}; known: {', '.join(ROBOT_ACTIONS)}",
                                "action")
        if not isinstance(args, dict):
            return self._refuse(request_id, "bad arguments: args must be a mapping", "args")
        shape = args_shape_problem(args, self.cfg)
        if shape is not None:
            return self._refuse(request_id, f"bad arguments: {shape[0]}: {shape[1]}", self._field(action, shape[0]))
        bounds = self._site_bounds()
        try:
            parsed = ACTION_ARGS[action].model_validate(args, context={"bounds": bounds})
        except ValidationError as e:
            field, reason = _bad_args(e)
            return self._refuse(request_id, reason, self._field(action, field))
        try:
            mission = self.executor.start(action, parsed, request_id)
        except (ValueError, KeyError, RuntimeError) as e:
            reason = e.args[0] if e.args else str(e)
            return self._refuse(request_id, f"{action}: {reason}", action)
        except Exception as e:  # a bug some input reaches: refuse this command, keep the robot
            return self._refuse(request_id, f"{action}: robot error {type(e).__name__}", f"error:{type(e).__name__}")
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

    @staticmethod
    def _field(action: str, loc: str) -> str:
        """The counted field of a refusal: ``args.<name>`` for a name of the action's schema, else ``args``
        (an attacker's key names never become counter names)."""
        parts = loc.split(".")
        if len(parts) >= 2 and parts[1] in ACTION_ARGS[action].model_fields:
            return f"args.{parts[1]}"
        return "args"

    def _site_bounds(self) -> SiteBounds | None:
        get = getattr(self.executor, "site_bounds", None)
        b = get() if get is not None else None
        return None if b is None else replace(b, margin_m=self.cfg.site_margin_m)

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
                 start_voice: Callable[[VerifyVoiceArgs, str], None] | None = None,
                 start_look: Callable[[LookAtArgs, str], None] | None = None):
        self.beh = behaviours
        self.pose_xy = pose_xy
        self.start_voice = start_voice
        self.start_look = start_look  # None: the robot has no head

    def start(self, action: str, args: _Args, request_id: str) -> int | None:
        b = self.beh
        if action in ("goto_track", "verify_voice") or (action == "look_at" and args.track_id is not None):
            tv = b.tracks.get(args.track_id)
            if tv is not None and tv.entity is not None:
                raise ValueError(f"track {args.track_id} is the known entity {tv.entity!r}, not an intruder")
        if action == "goto_track":
            b.goto_track(args.track_id, args.standoff_m, args.follow)
        elif action == "goto_point":
            b.goto_point((args.x_m, args.y_m))  # inside the site (+ margin): checked at the door
        elif action == "patrol":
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
        elif action == "look_at":
            if self.start_look is None:
                raise RuntimeError("this robot has no head to turn")
            if args.track_id is not None and args.track_id not in b.tracks:
                raise KeyError(f"unknown track {args.track_id}")
            self.start_look(args, request_id)
            return None
        return b.status.mission

    def site_bounds(self) -> SiteBounds:
        """The current site map's extent (the door checks every commanded point against it)."""
        s = self.beh.planner.site
        return SiteBounds(float(s.x_min_m), float(s.y_min_m), float(s.x_max_m), float(s.y_max_m))
