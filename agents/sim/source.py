"""The ``source:`` section of a simulated agent's config, and the scenario clock it implies.

A simulated agent renders its own raw sensor stream in-process from the same deterministic world
(scenario + seed + start time), so only this small config crosses process boundaries::

    source:
      type: sim
      scenario: one_intruder
      seed: 0
      t0_unix: 1765530000.0   # scenario start, UNIX s (None = the agent's start time)
      speed: 1.0              # scenario seconds per wall-clock second
      sensor: cam1            # id of the sensor placement in the scenario
"""

from __future__ import annotations

import time
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class SimSourceConfig(BaseModel):
    """Simulated sensor source: which scenario, seed, start time, speed and sensor placement."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["sim"] = "sim"
    scenario: str = Field(min_length=1, description="shipped scenario name or path to a scenario YAML")
    seed: int = Field(0, ge=0, description="world and sensor-noise seed")
    t0_unix: float | None = Field(None, description="scenario start, UNIX s; None = now when the source starts")
    speed: float = Field(1.0, gt=0.0, le=100.0, description="scenario seconds per wall-clock second")
    sensor: str = Field(min_length=1, description="id of the sensor placement in the scenario")


class ScenarioClock:
    """Maps wall-clock (UNIX) time to scenario time for a source: ``t_s = (now - t0_unix) * speed``.

    Message timestamps stay on the wall clock of the run (``unix_at(t_s)``), so agents that run with
    ``speed != 1`` still stamp consistent, monotonic capture times.
    """

    def __init__(self, cfg: SimSourceConfig, now_unix: float | None = None):
        self.speed = cfg.speed
        self.t0_unix = cfg.t0_unix if cfg.t0_unix is not None else (time.time() if now_unix is None else now_unix)

    def scenario_time(self, now_unix: float) -> float:
        """Scenario seconds at wall-clock ``now_unix`` (negative before the start)."""
        return (now_unix - self.t0_unix) * self.speed

    def unix_at(self, t_s: float) -> float:
        """Wall-clock UNIX time at which scenario time ``t_s`` happens."""
        return self.t0_unix + t_s / self.speed


class LiveRobotPose:
    """The robot's latest true pose in a live simulated run, for renderers of other sensors.

    In a live run the robot agent drives the simulated robot (its own kinematic drive) and publishes the
    robot's true pose as a GroundTruth holding one ``kind == "robot"`` object; a simulated camera that
    should see the robot subscribes this to the truth key and passes ``pose()`` to ``render_frame``::

        follower = LiveRobotPose("robot")
        node.subscribe(node.keys.truth, follower.on_truth, GroundTruth)
        bgr, mask = render_frame(world, cam_id, t_s, robot_pose=follower.pose())
    """

    def __init__(self, robot_id: str = "robot"):
        import threading

        self.robot_id = robot_id
        self._lock = threading.Lock()
        self._pose = None
        self.t = None  # UNIX time of the last pose

    def on_truth(self, msg) -> None:
        from agents.sim.world import RobotPose

        for o in getattr(msg, "objects", []):
            if o.kind == "robot" and o.id == self.robot_id:
                pose = RobotPose(o.x_m, o.y_m, float(o.attrs.get("heading_rad", 0.0)), o.vx_mps, o.vy_mps)
                with self._lock:
                    if self.t is None or msg.t >= self.t:
                        self._pose, self.t = pose, msg.t

    def pose(self):
        """The latest RobotPose, or None before the first one (renderers then use the scripted/home pose)."""
        with self._lock:
            return self._pose
