"""Physical sanity of a scenario: bodies inside the room, clear of boxes and of each other, sensors inside.

``check_world(world)`` samples the scenario every ``dt_s`` and returns human-readable problems (empty when
the scenario is sound); ``dps sim check`` prints them. The shipped scenarios are all clean (tests/sim).
"""

from __future__ import annotations

import numpy as np

from agents.sim import raycast
from agents.sim.world import BoxState, World


def box_distance(xy: np.ndarray, b: BoxState) -> np.ndarray:
    """Signed distance (N,) m from points (N, 2) to a box's floor rectangle (negative inside)."""
    c, s = np.cos(b.yaw_rad), np.sin(b.yaw_rad)
    d = np.atleast_2d(xy) - [b.cx_m, b.cy_m]
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
    q = np.abs(local) - np.array(b.size_m[:2]) / 2
    outside = np.hypot(np.maximum(q[:, 0], 0), np.maximum(q[:, 1], 0))
    return outside + np.minimum(np.maximum(q[:, 0], q[:, 1]), 0)


def wall_distance(xy: np.ndarray, polygon_m: np.ndarray) -> np.ndarray:
    """Distance (N,) m from points (N, 2) to the nearest wall (polygon edge)."""
    P = np.asarray(polygon_m, dtype=np.float64)
    xy = np.atleast_2d(xy)
    best = np.full(len(xy), np.inf)
    for k in range(len(P)):
        a, b = P[k], P[(k + 1) % len(P)]
        e = b - a
        u = np.clip(((xy - a) @ e) / max(e @ e, 1e-12), 0, 1)
        best = np.minimum(best, np.linalg.norm(xy - (a + u[:, None] * e), axis=1))
    return best


def check_world(world: World, dt_s: float = 0.05, margin_m: float = 0.05) -> list[str]:
    """Problems of a scenario (first occurrence of each kind per object pair), [] when none."""
    sc = world.scenario
    poly = np.asarray(sc.room.polygon_m, dtype=np.float64)
    problems: dict[tuple, str] = {}

    def note(key: tuple, msg: str) -> None:
        problems.setdefault(key, msg)

    for s in sc.sensors.arrays:
        if not raycast.point_in_polygon(np.array([[s.x_m, s.y_m]]), poly)[0]:
            note(("sensor", s.id), f"array {s.id} at ({s.x_m}, {s.y_m}) is outside the room")
    for c in sc.sensors.cameras:
        m = c.model
        if not raycast.point_in_polygon(np.array([[m.x_m, m.y_m]]), poly)[0]:
            note(("sensor", c.id), f"camera {c.id} at ({m.x_m}, {m.y_m}) is outside the room")
        if m.height_m >= sc.room.wall_height_m:
            note(("sensor", c.id, "h"), f"camera {c.id} is above the ceiling ({m.height_m} m)")
    rr = sc.robot.radius_m if sc.robot is not None else 0.0
    for t in np.arange(0.0, sc.duration_s + 1e-9, dt_s):
        people = world.people_at(t)
        boxes = world.boxes_at(t)
        rp = world.robot_pose_at(t)
        bodies = [(p.id, np.array([p.x_m, p.y_m]), p.radius_m) for p in people]
        if rp is not None:
            bodies.append((sc.robot.id, np.array([rp.x_m, rp.y_m]), rr))
        for i, (bid, xy, r) in enumerate(bodies):
            if not raycast.point_in_polygon(xy[None], poly)[0] or wall_distance(xy, poly)[0] < r + margin_m:
                note((bid, "wall"), f"{bid} touches or leaves the room at t={t:.2f} s ({xy[0]:.2f}, {xy[1]:.2f})")
            for b in boxes:
                if box_distance(xy, b)[0] < r + margin_m:
                    note((bid, b.id), f"{bid} walks into box {b.id} at t={t:.2f} s ({xy[0]:.2f}, {xy[1]:.2f})")
            for oid, oxy, orad in bodies[i + 1:]:
                if np.linalg.norm(xy - oxy) < r + orad + margin_m:
                    note((bid, oid), f"{bid} and {oid} collide at t={t:.2f} s")
    return list(problems.values())
