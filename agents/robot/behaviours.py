"""Robot behaviours: a state machine over patrol / go to a track / go to a point / home / stop / emergency stop.

"The mobile robot receives from the static vision agent its own position and the position of the intruder. From
these data, it calculates the relative position of the intruder with respect to itself and moves toward this
position" (002 Sec. 6). Here the fused track of the intruder is the goal; the robot plans around the boxes
(``planner.py``), follows the path with a look-ahead ("carrot") controller and a braking profile, and stops at a
standoff distance from the person (1.5 m by default).

Safety rule for stale fused data: the planar speed is capped by

    v_cap(age) = a_brake * (stale_stop_s - age)

with ``age`` the time since the newest fused data: for ``goto_track`` the followed track's last measurement
update (``attrs["t_last_update"]``, so a track the fusion server only coasts ages even while it is republished),
otherwise the newest of all tracks (the robot's own included); data that stops arriving ages the same way.

The cap shrinks at ``a_brake`` per second, which the drive can follow (``a_brake <= drive acceleration``), so the
robot is at rest at the latest ``stale_stop_s`` after the data stopped (plus one control step); the behaviour then
fails with "fused data stale". A side effect, on purpose: the robot never drives faster than it could stop before
the data would be declared stale.

Outputs are body-frame velocity commands (3,) [vx_mps, vy_mps, omega_radps]; inputs the estimated pose (3,)
[x_m, y_m, heading_rad] and time (s). Nothing here touches the bus or the drive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.robot.drive import site_to_body, wrap_angle
from agents.robot.planner import PathPlanner, path_length

MODES = ("idle", "goto_point", "goto_track", "patrol", "home", "stopping", "estop")


class BehaviourConfig(BaseModel):
    """Controller and behaviour settings."""

    model_config = ConfigDict(extra="forbid")
    max_speed_mps: float = Field(0.6, gt=0, description="cruise speed (<= drive max_speed_mps)")
    brake_accel_mps2: float = Field(0.6, gt=0, description="deceleration planned for (<= drive max_accel_mps2)")
    standoff_m: float = Field(1.5, ge=0, description="default stop distance from a followed track")
    arrive_tol_m: float = Field(0.15, gt=0, description="a goal is reached within this distance")
    resume_hysteresis_m: float = Field(0.3, ge=0, description="holding a track resumes beyond standoff + this")
    lookahead_m: float = Field(0.5, gt=0, description="carrot distance along the path")
    position_gain_per_s: float = Field(1.5, gt=0, description="P gain on the remaining distance near the goal")
    heading_gain_per_s: float = Field(1.5, ge=0, description="P gain holding the heading")
    stale_stop_s: float = Field(1.0, gt=0, description="robot at rest at most this long after fused data stops")
    track_predict_max_s: float = Field(1.0, ge=0, description="extrapolate a track's position at most this long")
    stopped_speed_mps: float = Field(0.02, gt=0, description="below this planar speed the robot counts as at rest")
    forget_track_s: float = Field(30.0, gt=0, description="a track not refreshed for this long is forgotten")
    max_tracks: int = Field(256, ge=17, le=100_000, description="tracks remembered at most (beyond: the least "
                            "recently refreshed is forgotten, never the followed one): a flood of ids cannot fill "
                            "the robot's memory")


@dataclass
class TrackView:
    """What a behaviour needs of a fused track: state at ``t_s`` and the local time it was received."""

    id: int
    t_s: float
    x: np.ndarray  # (4,) [x_m, y_m, vx_mps, vy_mps]
    status: str
    received_s: float
    entity: str | None = None
    attrs: dict = field(default_factory=dict)
    data_s: float | None = None  # time of the newest measurement in the track (None = received_s)

    @property
    def fresh_s(self) -> float:
        """Time that ages as "fused data": the newest measurement time, never later than the arrival."""
        return self.received_s if self.data_s is None else min(self.data_s, self.received_s)


@dataclass
class BehaviourStatus:
    """Current mission: mode, state ("idle" | "running" | "done" | "failed"), progress in [0, 1], detail."""

    mode: str = "idle"
    state: str = "idle"
    progress: float = 0.0
    detail: str = ""
    mission: int = 0  # incremented every time a new mission starts


def predict_track_xy(tr: TrackView, t_s: float, max_s: float) -> np.ndarray:
    """Constant-velocity extrapolation of a track's position (2,) to ``t_s`` (at most ``max_s`` ahead)."""
    dt = float(np.clip(t_s - tr.t_s, 0.0, max_s))
    return tr.x[:2] + tr.x[2:4] * dt


def project_on_path(path: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Arc length (m) of the closest point of polyline ``path`` (N, 2) to ``p`` (2,), and the total length."""
    if len(path) < 2:
        return 0.0, 0.0
    a, b = path[:-1], path[1:]
    d = b - a
    L = np.hypot(d[:, 0], d[:, 1])
    L2 = np.maximum(L * L, 1e-12)
    t = np.clip(np.sum((p - a) * d, axis=1) / L2, 0.0, 1.0)
    q = a + d * t[:, None]
    k = int(np.argmin(np.hypot(*(q - p).T)))
    cum = np.concatenate([[0.0], np.cumsum(L)])
    return float(cum[k] + t[k] * L[k]), float(cum[-1])


def point_at(path: np.ndarray, s_m: float) -> np.ndarray:
    """Point (2,) at arc length ``s_m`` along polyline ``path`` (clamped to its ends)."""
    if len(path) == 1:
        return path[0].copy()
    d = np.diff(path, axis=0)
    L = np.hypot(d[:, 0], d[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(L)])
    s = float(np.clip(s_m, 0.0, cum[-1]))
    k = int(min(np.searchsorted(cum, s, side="right") - 1, len(L) - 1))
    f = 0.0 if L[k] == 0 else (s - cum[k]) / L[k]
    return path[k] + f * d[k]


def carrot_velocity(path: np.ndarray, xy: np.ndarray, stop_before_end_m: float, cfg: BehaviourConfig,
                    v_cap_mps: float, visible=None) -> tuple[np.ndarray, float]:
    """Site-frame velocity (2,) following ``path`` toward a stop ``stop_before_end_m`` before its end.

    Direction: toward the point ``lookahead_m`` ahead of the projection of ``xy`` on the path, pulled back along
    the path until ``visible(xy, carrot)`` holds (the straight chord to the carrot must be free of inflated
    obstacles, so the robot does not cut corners around a box). Speed:
    ``min(v_max, v_cap, sqrt(2 a_brake d), k_p d)`` with ``d`` the remaining arc length to the stop point, so the
    robot decelerates at ``a_brake`` and arrives without overshoot. Returns (velocity, d).
    """
    s, total = project_on_path(path, xy)
    s_stop = max(0.0, total - stop_before_end_m)
    remaining = max(0.0, s_stop - s)
    s_carrot = min(s + cfg.lookahead_m, s_stop)
    carrot = point_at(path, s_carrot)
    if visible is not None and not visible(xy, carrot):
        for s_try in np.linspace(s_carrot, s, 8)[1:]:
            carrot = point_at(path, float(s_try))
            if visible(xy, carrot):
                break
    direction = carrot - xy
    n = float(np.hypot(*direction))
    if n < 1e-9:
        return np.zeros(2), remaining
    # near the stop point the carrot is the stop point itself: brake on the straight distance to it
    dist_stop = n if s_carrot >= s_stop else remaining
    speed = min(cfg.max_speed_mps, v_cap_mps, math.sqrt(2.0 * cfg.brake_accel_mps2 * dist_stop),
                cfg.position_gain_per_s * dist_stop)
    return direction / n * speed, remaining


class Behaviours:
    """The robot's state machine. State across calls: the mission, its goal(s), known tracks, the planner."""

    def __init__(self, planner: PathPlanner, cfg: BehaviourConfig | None = None,
                 home_xy: tuple[float, float] = (0.0, 0.0)):
        self.cfg = cfg or BehaviourConfig()
        self.planner = planner
        self.home_xy = np.asarray(home_xy, dtype=float)
        self.status = BehaviourStatus()
        self.tracks: dict[int, TrackView] = {}
        self.last_fused_s: float | None = None  # local time the last fused data arrived
        self._goal: np.ndarray | None = None
        self._track_id: int | None = None
        self._standoff_m = self.cfg.standoff_m
        self._follow = True
        self._holding = False
        self._waypoints: np.ndarray | None = None
        self._wp_index = 0
        self._loop = True
        self._initial_m: float | None = None
        self._heading_ref: float | None = None
        self._estop = False

    # ----------------------------------------------------------------- inputs
    def on_track(self, tr: TrackView) -> None:
        """A fused track arrived (any id, including the robot's own); refreshes the fused-data clock."""
        self.last_fused_s = tr.fresh_s if self.last_fused_s is None else max(self.last_fused_s, tr.fresh_s)
        if tr.status == "deleted":
            self.tracks.pop(tr.id, None)
        else:
            self.tracks[tr.id] = tr
        if len(self.tracks) > 16:  # forget tracks the fusion server dropped without a "deleted" message
            horizon = self.last_fused_s - self.cfg.forget_track_s
            for k in [k for k, v in self.tracks.items() if v.fresh_s < horizon and k != self._track_id]:
                del self.tracks[k]
        if len(self.tracks) > self.cfg.max_tracks:  # a flood of fresh ids: forget the stalest (not the target)
            others = sorted((v.fresh_s, k) for k, v in self.tracks.items() if k != self._track_id)
            for _, k in others[: len(self.tracks) - self.cfg.max_tracks]:
                del self.tracks[k]

    def fused_age_s(self, t_s: float, track_id: int | None = None) -> float:
        """Age (s) of the last fused data (of ``track_id`` when given); inf when none ever arrived."""
        if track_id is not None:
            tr = self.tracks.get(track_id)
            return math.inf if tr is None else t_s - tr.fresh_s
        return math.inf if self.last_fused_s is None else t_s - self.last_fused_s

    # --------------------------------------------------------------- missions
    def _start(self, mode: str) -> None:
        self.status = BehaviourStatus(mode=mode, state="running", progress=0.0, detail="",
                                      mission=self.status.mission + 1)
        self.planner.reset()
        self._initial_m = None
        self._holding = False
        self._heading_ref = None

    def goto_point(self, xy: tuple[float, float], mode: str = "goto_point") -> None:
        """Drive to a site point (x_m, y_m) and stop there."""
        if self._estop:
            raise RuntimeError("emergency stop latched; send stop to release")
        self._start(mode)
        self._goal = np.asarray(xy, dtype=float)

    def home(self) -> None:
        """Return to the home position."""
        self.goto_point(tuple(self.home_xy), mode="home")

    def goto_track(self, track_id: int, standoff_m: float | None = None, follow: bool = True) -> None:
        """Go to a fused track and stop ``standoff_m`` from it; keep the standoff while it moves if ``follow``."""
        if self._estop:
            raise RuntimeError("emergency stop latched; send stop to release")
        if track_id not in self.tracks:
            raise KeyError(f"unknown track {track_id}")
        self._start("goto_track")
        self._track_id = int(track_id)
        self._standoff_m = self.cfg.standoff_m if standoff_m is None else float(standoff_m)
        self._follow = follow

    def patrol(self, waypoints: list[tuple[float, float]], loop: bool = True) -> None:
        """Visit waypoints (K, 2) in order; forever if ``loop`` (progress = fraction of the current lap)."""
        if self._estop:
            raise RuntimeError("emergency stop latched; send stop to release")
        wp = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        if len(wp) == 0:
            raise ValueError("patrol needs at least one waypoint")
        self._start("patrol")
        self._waypoints, self._wp_index, self._loop = wp, 0, loop

    def stop(self) -> None:
        """Decelerate to rest and go idle; also releases a latched emergency stop once at rest."""
        self._start("stopping")

    def estop(self) -> None:
        """Emergency stop: the drive brakes at its emergency deceleration and stays latched until ``stop``."""
        self._estop = True
        self._start("estop")

    @property
    def estopped(self) -> bool:
        return self._estop

    @property
    def target_track_id(self) -> int | None:
        """The followed track of a ``goto_track`` mission (None otherwise)."""
        return self._track_id if self.status.mode == "goto_track" else None

    # ------------------------------------------------------------------ step
    def _finish(self, state: str, detail: str = "", mode: str | None = None) -> None:
        self.status.state, self.status.detail = state, detail
        if state == "done":
            self.status.progress = 1.0
        if mode is not None:
            self.status.mode = mode

    def _heading_cmd(self, heading_rad: float) -> float:
        if self._heading_ref is None:
            self._heading_ref = heading_rad
        return self.cfg.heading_gain_per_s * wrap_angle(self._heading_ref - heading_rad)

    def step(self, t_s: float, pose: np.ndarray, speed_mps: float = 0.0) -> tuple[np.ndarray, bool]:
        """One control step: (body velocity command (3,), estop flag). ``speed_mps`` = current planar speed."""
        st, cfg = self.status, self.cfg
        zero = np.zeros(3)
        if st.mode == "estop":
            if st.state == "running" and speed_mps < cfg.stopped_speed_mps:
                self._finish("done", "emergency stop: at rest, latched")
            return zero, True
        if st.mode == "stopping":
            if speed_mps < cfg.stopped_speed_mps:
                self._estop = False
                self._finish("done", "stopped", mode="idle")
            return zero, False
        if st.mode == "idle" or st.state not in ("running", "done"):
            return zero, self._estop
        if st.mode == "goto_track" and st.state == "done" and not self._follow:
            return zero, False

        xy = np.asarray(pose[:2], dtype=float)
        track_id = self._track_id if st.mode == "goto_track" else None
        age = self.fused_age_s(t_s, track_id)
        v_cap = cfg.brake_accel_mps2 * max(0.0, cfg.stale_stop_s - age)
        if v_cap <= 0.0:
            if speed_mps < cfg.stopped_speed_mps:
                detail = "fused data stale" if math.isfinite(age) else "no fused data"
                if st.mode == "goto_track" and track_id not in self.tracks:
                    detail = f"track {track_id} lost"
                self._finish("failed" if st.state == "running" else st.state,
                             f"{detail} (age {age:.2f} s > {cfg.stale_stop_s:.2f} s)", mode="idle")
            return zero, False

        if st.mode == "goto_track":
            return self._step_track(t_s, pose, xy, v_cap)
        if st.mode == "patrol":
            goal = self._waypoints[self._wp_index]
        else:
            goal = self._goal
        v_site, remaining, ok = self._drive_to(t_s, xy, goal, 0.0, v_cap)
        if not ok:
            why = self.planner.failure()
            self._finish("failed", f"no path to ({goal[0]:.2f}, {goal[1]:.2f})" + (f": {why}" if why else ""),
                         mode="idle")
            return zero, False
        reached = remaining <= cfg.arrive_tol_m and float(np.hypot(*(goal - xy))) <= cfg.arrive_tol_m + 0.05
        if st.mode == "patrol":
            n = len(self._waypoints)
            if reached:
                self._wp_index += 1
                self.planner.reset()
                self._initial_m = None
                if self._wp_index >= n:
                    if not self._loop:
                        self._finish("done", f"patrol of {n} waypoints complete", mode="idle")
                        return zero, False
                    self._wp_index = 0
            st.progress = self._wp_index / n
            st.detail = f"waypoint {self._wp_index + 1}/{n}"
        elif reached and speed_mps < 0.1:
            self._finish("done", f"reached ({goal[0]:.2f}, {goal[1]:.2f})", mode="idle")
            return zero, False
        else:
            st.progress = self._progress(remaining)
        return self._body(v_site, pose), False

    def _step_track(self, t_s: float, pose: np.ndarray, xy: np.ndarray, v_cap: float) -> tuple[np.ndarray, bool]:
        st, cfg = self.status, self.cfg
        tr = self.tracks[self._track_id]
        target = predict_track_xy(tr, t_s, cfg.track_predict_max_s)
        dist = float(np.hypot(*(target - xy)))
        st.detail = f"track {tr.id} at {dist:.2f} m"
        limit = self._standoff_m + cfg.arrive_tol_m + (cfg.resume_hysteresis_m if self._holding else 0.0)
        if dist <= limit:
            if not self._holding and st.state == "running":
                self._finish("done", f"at standoff {dist:.2f} m from track {tr.id}")
            self._holding = True
            return np.array([0.0, 0.0, self._heading_cmd(pose[2])]), False
        self._holding = False
        v_site, remaining, ok = self._drive_to(t_s, xy, target, self._standoff_m, v_cap)
        if not ok:
            why = self.planner.failure()
            self._finish("failed", f"no path to track {tr.id}" + (f": {why}" if why else ""), mode="idle")
            return np.zeros(3), False
        if st.state == "running":
            st.progress = self._progress(remaining)
        return self._body(v_site, pose), False

    def _drive_to(self, t_s: float, xy: np.ndarray, goal: np.ndarray, stop_before_m: float,
                  v_cap: float) -> tuple[np.ndarray, float, bool]:
        path = self.planner.update(t_s, tuple(xy), tuple(goal))
        if path is None:
            return np.zeros(2), math.inf, False
        if len(path) < 2:
            path = np.vstack([xy, path])
        # the planner may end at the nearest free cell: stop distance counts from the true goal
        extra = float(np.hypot(*(goal - path[-1])))
        grid = self.planner.grid
        v_site, remaining = carrot_velocity(path, xy, max(0.0, stop_before_m - extra), self.cfg, v_cap,
                                            visible=lambda a, b: grid.segment_free(tuple(a), tuple(b)))
        if self._initial_m is None:
            self._initial_m = max(path_length(path) - stop_before_m, 1e-6)
        return v_site, remaining, True

    def _progress(self, remaining_m: float) -> float:
        if not self._initial_m:
            return 0.0
        return float(np.clip(1.0 - remaining_m / self._initial_m, 0.0, 1.0))

    def _body(self, v_site: np.ndarray, pose: np.ndarray) -> np.ndarray:
        vb = site_to_body(v_site, float(pose[2]))
        return np.array([vb[0], vb[1], self._heading_cmd(float(pose[2]))])
