"""The ``source:`` section of a simulated agent's config, and the scenario clock it implies.

A simulated agent renders its own raw sensor stream in-process from the same deterministic world
(scenario + seed + start time), so only this small config crosses process boundaries::

    source:
      type: sim
      scenario: one_intruder
      seed: 0
      t0_unix: 1765530000.0   # scenario start, UNIX s (None = the agent's start time, or see await_start)
      await_start: false      # true: t0_unix comes from the simulator's ScenarioStart on dps/<site>/sim/start
      speed: 1.0              # scenario seconds per wall-clock second
      sensor: cam1            # id of the sensor placement in the scenario
"""

from __future__ import annotations

import math
import time
from pathlib import Path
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
    await_start: bool = Field(
        False, description="take t0_unix from the simulator's ScenarioStart message (sent once every agent is "
                           "ready) instead of t0_unix; the agent reports ready, then waits for it")


class ScenarioClock:
    """Maps wall-clock (UNIX) time to scenario time for a source: ``t_s = (now - t0_unix) * speed``.

    Message timestamps stay on the wall clock of the run (``unix_at(t_s)``), so agents that run with
    ``speed != 1`` still stamp consistent, monotonic capture times.
    """

    def __init__(self, cfg: SimSourceConfig, now_unix: float | None = None):
        self.speed = cfg.speed
        self.t0_unix = cfg.t0_unix if cfg.t0_unix is not None else (time.time() if now_unix is None else now_unix)
        if cfg.await_start and cfg.t0_unix is None:
            self.t0_unix = math.inf  # scenario time stays -inf until start(); sources wait for it

    @property
    def started(self) -> bool:
        return math.isfinite(self.t0_unix)

    def start(self, t0_unix: float) -> None:
        """Fix the scenario start (from :class:`StartSignal`) of a clock created with ``await_start``."""
        self.t0_unix = float(t0_unix)

    def scenario_time(self, now_unix: float) -> float:
        """Scenario seconds at wall-clock ``now_unix`` (negative before the start)."""
        return (now_unix - self.t0_unix) * self.speed

    def unix_at(self, t_s: float) -> float:
        """Wall-clock UNIX time at which scenario time ``t_s`` happens."""
        return self.t0_unix + t_s / self.speed


class StartSignal:
    """The scenario start of a simulated agent: ``t0_unix`` of its config, or, with ``await_start``, the
    ``t0_unix`` of the first :class:`~common.messages.ScenarioStart` for its scenario on the bus::

        start = StartSignal(cfg.source)
        node.subscribe(node.keys.sim_start, start.on_start, ScenarioStart)
        src = open_source(cfg.source, ...)          # heavy start-up work first
        node.set_state("ready", start.waiting_reason())
        t0 = start.wait(node.stop_event)            # None when stopped first
        src.clock.start(t0)

    Later ScenarioStart messages (the simulator repeats it every second) do not move a start already taken.
    """

    def __init__(self, cfg: SimSourceConfig):
        import threading

        self.scenario = cfg.scenario
        self._event = threading.Event()
        self.t0_unix: float | None = None
        if not cfg.await_start:
            self.t0_unix = cfg.t0_unix if cfg.t0_unix is not None else time.time()
            self._event.set()

    def on_start(self, msg) -> None:
        if self._event.is_set():
            return
        names = {self.scenario, Path(self.scenario).stem}
        if msg.scenario in names or Path(msg.scenario).stem in names:
            self.t0_unix = float(msg.t0_unix)
            self._event.set()

    @property
    def known(self) -> bool:
        return self._event.is_set()

    def waiting_reason(self) -> str:
        return "" if self.known else "waiting for the scenario to start"

    def wait(self, stop_event, timeout_s: float | None = None) -> float | None:
        """Block until the start is known (polling ``stop_event``); its t0_unix, or None if stopped first."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self._event.wait(0.1):
            if stop_event.is_set() or (deadline is not None and time.monotonic() > deadline):
                return None
        return self.t0_unix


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
