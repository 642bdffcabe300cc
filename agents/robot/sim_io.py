"""The robot's view of the simulated world: site map, its camera frames, the people's voices.

On a real robot these come from a stored site plan, the camera driver and the microphone; in the simulator
they come from the shared deterministic world (``agents.sim.world``), rendered at the robot's TRUE pose.
"""

from __future__ import annotations

import math

import numpy as np

from agents.robot.planner import Box, SiteMap, Wall
from agents.sim.world import RobotPose, World


def site_from_world(world: World, t_s: float, wall_thickness_m: float = 0.1) -> SiteMap:
    """Site map at scenario time ``t_s``: room polygon edges as walls, boxes where they are now."""
    P = np.asarray(world.scenario.room.polygon_m, dtype=float)
    walls = [Wall(float(a[0]), float(a[1]), float(b[0]), float(b[1]), wall_thickness_m)
             for a, b in zip(P, np.roll(P, -1, axis=0))]
    boxes = [Box(b.cx_m, b.cy_m, float(b.size_m[0]), float(b.size_m[1]), b.yaw_rad) for b in world.boxes_at(t_s)]
    return SiteMap(float(P[:, 0].min()), float(P[:, 1].min()), float(P[:, 0].max()), float(P[:, 1].max()),
                   walls, boxes)


def boxes_key(world: World, t_s: float) -> tuple:
    """Hashable configuration of the boxes at ``t_s`` (changes when a box moves)."""
    return tuple(b.key() for b in world.boxes_at(t_s))


class SimSenses:
    """Camera and microphone of the simulated robot. State: the world and its robot-camera renderer."""

    def __init__(self, world: World):
        self.world = world
        r = world.robot
        if r is None:
            raise ValueError(f"scenario {world.scenario.name!r} has no robot (field 'robot')")
        self.camera_id = r.camera_id
        self.cam = world.scenario.camera(self.camera_id).model
        self._renderer = None
        self.frames = 0

    def frame(self, t_s: float, pose: np.ndarray) -> np.ndarray:
        """Robot camera image (H, W, 3) uint8 BGR at scenario time ``t_s`` and true pose (3,)."""
        from agents.sim.camera_render import get_renderer
        if self._renderer is None:
            self._renderer = get_renderer(self.world, self.camera_id)
        img, _ = self._renderer.render(t_s, RobotPose(float(pose[0]), float(pose[1]), float(pose[2])),
                                       frame_index=self.frames)
        self.frames += 1
        return img

    def people_near(self, xy: np.ndarray, t_s: float, max_m: float = 1.5):
        """The scenario intruder present at ``t_s`` nearest to ``xy`` (within ``max_m``) and its distance."""
        best, best_d = None, math.inf
        for p in self.world.people_at(t_s):
            d = math.hypot(p.x_m - xy[0], p.y_m - xy[1])
            if d < best_d:
                best, best_d = p, d
        if best is None or best_d > max_m:
            return None, math.inf
        return best, best_d

    def voice_of(self, person_id: str):
        """The scripted voice (``VoiceConfig`` of the scenario) of an intruder, or None if it never speaks."""
        for p in self.world.scenario.intruders:
            if p.id == person_id:
                return p.voice
        return None
