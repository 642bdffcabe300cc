"""The simulated world: where every person, box and the robot is at scenario time ``t_s``.

Fully deterministic from (scenario, seed): the seed only perturbs each intruder's walking speed by a few
per cent (a stable per-id stream), so two runs with the same seed give identical truth and every agent
rendering its own sensor stream in-process sees the same world. Times ``t_s`` are scenario seconds since
the start; UNIX time is ``t0_unix + t_s``.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from common.messages import GroundTruth, TruthObject
from agents.sim.scenario import IntruderConfig, RobotConfig, Scenario, load_scenario

#: relative standard deviation of the per-seed walking-speed factor (clipped at 3 sigma)
SPEED_JITTER_REL = 0.03


@dataclass(frozen=True)
class PersonState:
    """One intruder at one instant. ``mask_id`` is its value in rendered person masks (1-based)."""

    id: str
    mask_id: int
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    colours_rgb: tuple[tuple[int, int, int], ...]  # legs, torso, head
    height_m: float
    radius_m: float
    visible: bool
    lit: bool
    walking: bool


@dataclass(frozen=True)
class BoxState:
    id: str
    cx_m: float
    cy_m: float
    yaw_rad: float
    size_m: tuple[float, float, float]  # length (along yaw), width, height
    rgb: tuple[int, int, int]

    def key(self) -> tuple:
        return (self.id, round(self.cx_m, 6), round(self.cy_m, 6), round(self.yaw_rad, 6))


@dataclass(frozen=True)
class RobotPose:
    x_m: float
    y_m: float
    heading_rad: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0


def stable_rng(seed: int, *names: str) -> np.random.Generator:
    """A generator keyed by the seed and names (stable across processes: crc32, not ``hash``)."""
    keys = [int(seed) & 0xFFFFFFFF] + [zlib.crc32(n.encode()) for n in names]
    return np.random.default_rng(keys)


def intruder_timeline(p: IntruderConfig, speed_factor: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Knots of a piecewise-linear walk: times (K,) s and positions (K, 2) m.

    The intruder appears at ``path_m[0]`` at ``start_s``, walks each segment at ``speed_mps * factor`` and
    stands still at a stop waypoint for its duration (two knots at the same position).
    """
    speed = p.speed_mps * speed_factor
    stops = {s.waypoint: s.duration_s for s in p.stops}
    pts = np.asarray(p.path_m, dtype=np.float64)
    t = p.start_s
    times, pos = [t], [pts[0]]
    if 0 in stops:
        t += stops[0]
        times.append(t)
        pos.append(pts[0])
    for k in range(1, len(pts)):
        t += float(np.linalg.norm(pts[k] - pts[k - 1])) / speed
        times.append(t)
        pos.append(pts[k])
        if k in stops:
            t += stops[k]
            times.append(t)
            pos.append(pts[k])
    return np.asarray(times), np.asarray(pos)


def interpolate_knots(times: np.ndarray, pos: np.ndarray, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position (2,) and velocity (2,) at ``t_s`` on a piecewise-linear timeline (held at both ends)."""
    if t_s <= times[0] or len(times) == 1:
        return pos[0].copy(), np.zeros(2)
    if t_s >= times[-1]:
        return pos[-1].copy(), np.zeros(2)
    k = int(np.searchsorted(times, t_s, side="right")) - 1
    dt = times[k + 1] - times[k]
    if dt <= 0:
        return pos[k + 1].copy(), np.zeros(2)
    vel = (pos[k + 1] - pos[k]) / dt
    return pos[k] + vel * (t_s - times[k]), vel


class World:
    """Deterministic state of a scenario: ``World(scenario, seed)``; query with scenario seconds."""

    def __init__(self, scenario: Scenario | str, seed: int = 0):
        self.scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
        self.seed = int(seed)
        self._timelines: list[tuple[np.ndarray, np.ndarray]] = []
        self.speed_factors: dict[str, float] = {}
        for p in self.scenario.intruders:
            f = 1.0 + SPEED_JITTER_REL * float(np.clip(stable_rng(self.seed, "speed", p.id).standard_normal(), -3, 3))
            self.speed_factors[p.id] = f
            self._timelines.append(intruder_timeline(p, f))
        self._robot_script = None
        r = self.scenario.robot
        if r is not None and r.script:
            pts = sorted(r.script, key=lambda s: s.t_s)
            self._robot_script = (
                np.array([s.t_s for s in pts]),
                np.array([[s.x_m, s.y_m] for s in pts]),
                np.unwrap(np.array([s.heading_rad for s in pts])),
            )

    @property
    def duration_s(self) -> float:
        return self.scenario.duration_s

    # --- people ---------------------------------------------------------------------------------------
    def present(self, p: IntruderConfig, t_s: float) -> bool:
        return t_s >= p.start_s and (p.end_s is None or t_s < p.end_s)

    def people_at(self, t_s: float) -> list[PersonState]:
        """Intruders present at ``t_s`` (in scenario order), with positions, velocities and colours."""
        out = []
        for i, (p, (times, pos)) in enumerate(zip(self.scenario.intruders, self._timelines)):
            if not self.present(p, t_s):
                continue
            xy, v = interpolate_knots(times, pos, t_s)
            out.append(PersonState(
                id=p.id, mask_id=i + 1, x_m=float(xy[0]), y_m=float(xy[1]), vx_mps=float(v[0]),
                vy_mps=float(v[1]), colours_rgb=tuple(tuple(c) for c in p.colours_rgb), height_m=p.height_m,
                radius_m=p.radius_m, visible=p.visible, lit=p.lit, walking=bool(np.hypot(*v) > 1e-6),
            ))
        return out

    def timeline(self, person_id: str) -> tuple[np.ndarray, np.ndarray]:
        """The walk knots (times (K,), positions (K, 2)) of one intruder (acoustics renders footsteps on it)."""
        for p, tl in zip(self.scenario.intruders, self._timelines):
            if p.id == person_id:
                return tl
        raise KeyError(person_id)

    # --- boxes ----------------------------------------------------------------------------------------
    def boxes_at(self, t_s: float) -> list[BoxState]:
        """Boxes with their position at ``t_s`` (moves are instantaneous at their ``t_s``)."""
        out = []
        for b in self.scenario.boxes:
            c, yaw = b.center_m, b.yaw_rad
            for mv in b.moves:
                if t_s >= mv.t_s:
                    c, yaw = mv.center_m, mv.yaw_rad
            out.append(BoxState(b.id, float(c[0]), float(c[1]), float(yaw), tuple(b.size_m), tuple(b.rgb)))
        return out

    # --- robot ----------------------------------------------------------------------------------------
    @property
    def robot(self) -> RobotConfig | None:
        return self.scenario.robot

    def robot_pose_at(self, t_s: float) -> RobotPose | None:
        """The scripted robot pose (offline rendering) or its home pose; None without a robot.

        In live runs the robot agent drives the robot through :mod:`agents.sim.robot_kinematics`; callers
        pass that pose explicitly instead.
        """
        r = self.scenario.robot
        if r is None:
            return None
        if self._robot_script is None:
            return RobotPose(r.home.x_m, r.home.y_m, r.home.heading_rad)
        times, xy, hd = self._robot_script
        p, v = interpolate_knots(times, xy, t_s)
        h, _ = interpolate_knots(times, hd[:, None], t_s)
        return RobotPose(float(p[0]), float(p[1]), float(np.angle(np.exp(1j * h[0]))), float(v[0]), float(v[1]))

    # --- truth ----------------------------------------------------------------------------------------
    def truth_at(self, t_s: float, t0_unix: float = 0.0, robot_pose: RobotPose | None = None) -> GroundTruth:
        """Ground truth at scenario time ``t_s``; message time ``t = t0_unix + t_s`` (UNIX s)."""
        objs = []
        speaking = self.speaking_at(t_s)
        for p in self.people_at(t_s):
            objs.append(TruthObject(
                id=p.id, kind="person", x_m=p.x_m, y_m=p.y_m, vx_mps=p.vx_mps, vy_mps=p.vy_mps,
                attrs={"colours": [list(c) for c in p.colours_rgb], "height_m": p.height_m,
                       "visible": p.visible, "lit": p.lit, "walking": p.walking,
                       "speaking": p.id in speaking, "mask_id": p.mask_id},
            ))
        for b in self.boxes_at(t_s):
            objs.append(TruthObject(id=b.id, kind="box", x_m=b.cx_m, y_m=b.cy_m,
                                    attrs={"size_m": list(b.size_m), "yaw_rad": b.yaw_rad}))
        rp = robot_pose if robot_pose is not None else self.robot_pose_at(t_s)
        if rp is not None:
            objs.append(TruthObject(id=self.scenario.robot.id, kind="robot", x_m=rp.x_m, y_m=rp.y_m,
                                    vx_mps=rp.vx_mps, vy_mps=rp.vy_mps, attrs={"heading_rad": rp.heading_rad}))
        return GroundTruth(t=float(t0_unix + t_s), objects=objs, source="sim")

    def speaking_at(self, t_s: float, utterance_s: float = 3.0) -> set[str]:
        """Ids of intruders whose voice is nominally active at ``t_s`` (start + ``utterance_s`` per repeat).

        The acoustic renderer knows the exact utterance lengths; this is the truth flag's approximation.
        """
        out = set()
        for p in self.scenario.intruders:
            v = p.voice
            if v is None or not self.present(p, t_s) or t_s < v.start_s:
                continue
            dt = t_s - v.start_s
            if v.repeat_s is not None:
                dt = dt % v.repeat_s
            if dt < utterance_s:
                out.add(p.id)
        return out
