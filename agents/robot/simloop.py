"""Offline closed loop: simulated drive + pose estimator + behaviours against scripted people, no bus.

A stand-in for the fusion server feeds the loop at ``fused_rate_hz`` with tracks made from ground truth plus
Gaussian noise (people, and the robot itself as ``entity="robot"``), ``fused_latency_s`` late. It exists to test
the robot's own control code against simulator ground truth and to size its parameters; the real system runs the
same ``Behaviours``/``PoseEstimator``/``SimHolonomicDrive`` in ``agents/robot/main.py`` with the real fusion server.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agents.robot.behaviours import BehaviourConfig, Behaviours, TrackView
from agents.robot.drive import DriveConfig, SimHolonomicDrive
from agents.robot.planner import PathPlanner, PlannerConfig, SiteMap
from agents.robot.pose import PoseConfig, PoseEstimator

ROBOT_TRACK_ID = 1000


def walk_xy(waypoints: np.ndarray, speed_mps: float, t_s: float, loop: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Position (2,) and velocity (2,) of a person walking a polyline (K, 2) at constant speed from t = 0.

    With ``loop`` the walk goes back and forth along the polyline; otherwise the person stops at the end.
    """
    wp = np.asarray(waypoints, dtype=float)
    if len(wp) == 1 or speed_mps == 0:
        return wp[0].copy(), np.zeros(2)
    seg = np.diff(wp, axis=0)
    L = np.hypot(seg[:, 0], seg[:, 1])
    total = float(L.sum())
    s = speed_mps * max(t_s, 0.0)
    forward = True
    if loop:
        s = s % (2 * total)
        if s > total:
            s, forward = 2 * total - s, False
    elif s >= total:
        return wp[-1].copy(), np.zeros(2)
    cum = np.concatenate([[0.0], np.cumsum(L)])
    k = int(min(np.searchsorted(cum, s, side="right") - 1, len(L) - 1))
    u = seg[k] / L[k]
    return wp[k] + u * (s - cum[k]), u * speed_mps * (1 if forward else -1)


@dataclass
class Walker:
    """A scripted person: id, polyline, speed, and the attrs their track carries (e.g. colours)."""

    track_id: int
    waypoints: list[tuple[float, float]]
    speed_mps: float = 0.0
    loop: bool = True
    attrs: dict = field(default_factory=dict)


@dataclass
class LoopLog:
    """Per control step: time (N,), true pose (N, 3), estimated pose (N, 3), raw odometry (N, 3), true planar
    speed (N,), target positions (N, P, 2), behaviour state strings."""

    t: list = field(default_factory=list)
    true: list = field(default_factory=list)
    est: list = field(default_factory=list)
    odo: list = field(default_factory=list)
    speed: list = field(default_factory=list)
    people: list = field(default_factory=list)
    state: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


class ClosedLoop:
    """Drive + estimator + behaviours + a fake fusion server on a fixed time step."""

    def __init__(self, site: SiteMap, robot_start: tuple[float, float, float], walkers: list[Walker],
                 drive_cfg: DriveConfig | None = None, planner_cfg: PlannerConfig | None = None,
                 behaviour_cfg: BehaviourConfig | None = None, pose_cfg: PoseConfig | None = None,
                 dt_s: float = 0.05, fused_rate_hz: float = 10.0, fused_noise_m: float = 0.05,
                 fused_latency_s: float = 0.05, seed: int = 0, fused_until_s: float = math.inf,
                 use_estimator: bool = True):
        self.site, self.walkers, self.dt_s = site, walkers, dt_s
        self.drive = SimHolonomicDrive(drive_cfg or DriveConfig(seed=seed), start_pose=robot_start)
        self.pose = PoseEstimator(np.asarray(robot_start, dtype=float), 0.0, pose_cfg)
        self.beh = Behaviours(PathPlanner(site, planner_cfg), behaviour_cfg, home_xy=robot_start[:2])
        self.rng = np.random.default_rng(seed + 1)
        self.fused_period_s, self.fused_noise_m, self.fused_latency_s = 1.0 / fused_rate_hz, fused_noise_m, fused_latency_s
        self.fused_until_s = fused_until_s
        self.use_estimator = use_estimator
        self.t_s = 0.0
        self._next_fused_s = 0.0
        self._pending: list[tuple[float, TrackView]] = []
        self._robot_hist: list[tuple[float, np.ndarray]] = []
        self.log = LoopLog()
        self._publish_fused()

    def _fused_tracks(self, t_cap: float) -> list[TrackView]:
        out, sig = [], self.fused_noise_m
        for w in self.walkers:
            xy, v = walk_xy(np.asarray(w.waypoints), w.speed_mps, t_cap, w.loop)
            x = np.concatenate([xy + self.rng.normal(0, sig, 2), v])
            out.append(TrackView(w.track_id, t_cap, x, "confirmed", math.nan, None, dict(w.attrs)))
        true_xy = self._true_at(t_cap)
        out.append(TrackView(ROBOT_TRACK_ID, t_cap, np.concatenate([true_xy + self.rng.normal(0, sig, 2), [0, 0]]),
                             "confirmed", math.nan, "robot"))
        return out

    def _true_at(self, t_s: float) -> np.ndarray:
        for t, xy in reversed(self._robot_hist):
            if t <= t_s + 1e-9:
                return xy
        return self.drive.true_pose()[:2]

    def _publish_fused(self) -> None:
        while self._next_fused_s <= self.t_s + 1e-9:
            if self._next_fused_s <= self.fused_until_s:
                t_cap = self._next_fused_s
                for tr in self._fused_tracks(t_cap):
                    self._pending.append((t_cap + self.fused_latency_s, tr))
            self._next_fused_s += self.fused_period_s
        due = [p for p in self._pending if p[0] <= self.t_s + 1e-9]
        self._pending = [p for p in self._pending if p[0] > self.t_s + 1e-9]
        R = np.eye(2) * self.fused_noise_m ** 2
        for t_rx, tr in due:
            tr.received_s = t_rx
            self.beh.on_track(tr)
            if tr.entity == "robot" and self.use_estimator:
                self.pose.on_fused_position(tr.t_s, tr.x[:2], R)

    def step(self) -> None:
        """Advance the whole loop by one control step."""
        self._robot_hist.append((self.t_s, self.drive.true_pose()[:2].copy()))
        self._publish_fused()
        self.pose.on_odometry(self.t_s, self.drive.odometry())
        est = self.pose.pose() if self.use_estimator else self.drive.true_pose()
        speed = float(np.hypot(*self.drive.velocity()[:2]))
        cmd, estop = self.beh.step(self.t_s, est, speed)
        if estop:
            self.drive.emergency_stop()
        elif self.drive.estopped:
            self.drive.release()
        self.drive.command_velocity(*cmd)
        self.drive.step(self.dt_s)
        self.t_s += self.dt_s
        lg = self.log
        lg.t.append(self.t_s)
        lg.true.append(self.drive.true_pose())
        lg.est.append(self.pose.pose())
        lg.odo.append(self.drive.odometry())
        lg.speed.append(float(np.hypot(*self.drive.true_velocity_site())))
        lg.people.append([walk_xy(np.asarray(w.waypoints), w.speed_mps, self.t_s, w.loop)[0] for w in self.walkers])
        lg.state.append(self.beh.status.state)

    def run(self, duration_s: float, until=None) -> LoopLog:
        """Step for ``duration_s`` (or until ``until(self)`` is true); returns the log."""
        n = int(round(duration_s / self.dt_s))
        for _ in range(n):
            self.step()
            if until is not None and until(self):
                break
        return self.log
