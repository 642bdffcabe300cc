"""The simulator's camera for the static vision agent: ``source: {type: sim, ...}`` (``agents/plugins.py``).

:data:`PLUGIN` is the vision source plugin of ``agents/vision/interface.py``:

- ``config_model``: :class:`~agents.sim.source.SimSourceConfig`;
- ``camera_model(cfg)``: the scenario's camera placement ``cfg.sensor`` (the agent uses it when its config names
  no calibration file);
- ``open(cfg, node, robot_id=...)``: a :class:`SimFrameSource` rendering the scenario's world in-process
  (``agents.sim.camera_render``), drawing the robot at the true pose the robot agent publishes on the truth key
  (:class:`~agents.sim.source.LiveRobotPose`), and, with ``await_start``, starting its clock at the
  simulator's ``ScenarioStart`` (:class:`~agents.sim.source.StartSignal`).

``SimFrameSource`` (realtime): frame ``k`` is due at scenario time ``k / fps``; ``read`` renders the frame of the
current wall time, ``floor(scenario_time(now) * fps)``, skipping (not rendering) the ones in between, and waits for
the next one when the consumer is ahead. With ``await_start`` the clock has no start yet: ``read`` then blocks
(polling ``stop_event``) until ``clock.start(t0)`` is called - ``wait_start`` calls it when the StartSignal comes.
Without ``realtime`` it returns every frame in order as fast as asked. ``t_capture`` is the scenario clock's UNIX
time of the frame.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from typing import Callable

import numpy as np

from agents.sim.source import LiveRobotPose, ScenarioClock, SimSourceConfig, StartSignal
from agents.vision.interface import SourceError, sleep_until_stopped
from agents.vision.omnicam import OmniCameraModel
from common.messages import GroundTruth, ScenarioStart

log = logging.getLogger("dps.vision")


class SimFrameSource:
    """Simulated camera: renders frame k at scenario time k / fps until the scenario ends.

    ``realtime``: newest frame first (module docstring), else every frame in order as fast as asked.
    ``dropped`` / ``delivered``: frames skipped / returned. ``rate_hz``: frames per wall second.
    A :class:`~agents.vision.interface.PreStartFrameSource`: the scenario's first frames are known before it starts.
    """

    def __init__(
        self,
        config: SimSourceConfig,
        realtime: bool = True,
        now: Callable[[], float] = time.time,
        noise: bool = True,
        robot_pose: Callable[[], object] | None = None,
        stop_event: threading.Event | None = None,
        start: StartSignal | None = None,
    ) -> None:
        """``robot_pose``: the live robot's true pose (``LiveRobotPose.pose``) in a run where the robot agent
        drives the simulated robot; None renders the robot at its scripted/home pose. ``stop_event``: ends a
        wait for the scenario start or the next frame (read then returns None). ``start``: the simulator's start
        signal that ``wait_start`` waits for (``await_start``); None: the stream has its start already."""
        from agents.sim.camera_render import render_frame
        from agents.sim.world import World

        try:
            self.world = World(config.scenario, seed=config.seed)
            self.placement = self.world.scenario.camera(config.sensor)
        except (KeyError, ValueError, OSError) as exc:
            raise SourceError(f"source: simulator {config.scenario!r}/{config.sensor!r}: {exc}") from exc
        self._render = render_frame
        self.config = config
        self.camera = self.placement.model
        self.fps = float(getattr(self.placement, "fps", 15.0))
        self.rate_hz = self.fps * config.speed
        self.clock = ScenarioClock(config, now_unix=now())
        self.realtime = realtime
        self.noise = noise
        self._now = now
        self._robot_pose = robot_pose
        self._stop = stop_event
        self._start = start
        self.index = 0
        self.dropped = 0
        self.delivered = 0
        self.last_mask: np.ndarray | None = None  # ground-truth person mask of the last frame

    def render_pose(self):
        """The live robot pose the next frame would draw, or None (scripted/home pose)."""
        return self._robot_pose() if self._robot_pose is not None else None

    def render(self, t_s: float, frame_index: int) -> np.ndarray:
        """The frame (H, W, 3) uint8 at scenario time ``t_s`` (noise seeded by ``frame_index``), outside the
        stream: the agent learns its background from the scenario's first frames before the start."""
        pose = self._robot_pose() if self._robot_pose is not None else None
        bgr, _ = self._render(self.world, self.config.sensor, t_s, robot_pose=pose, frame_index=frame_index,
                              noise=self.noise)
        return bgr

    # --- before the start (agents/vision/interface.py PreStartFrameSource) ---------------------------------

    def warmup_due(self) -> bool:
        """The scenario has not begun: a start is awaited, or the clock's start lies ahead."""
        return self._start is not None or self.clock.scenario_time(self._now()) < 0

    def warmup_frame(self, k: int) -> np.ndarray:
        """Frame ``k`` of the scenario at scenario time ``k / fps``, noise seeded ``-1 - k`` (not a stream frame)."""
        return self.render(k / self.fps, frame_index=-1 - k)

    def warmup_id(self) -> tuple[str, int, str] | None:
        """(scenario JSON, seed, sensor); None when a live robot pose is drawn (frames not deterministic)."""
        if self.render_pose() is not None:
            return None
        return self.world.scenario.model_dump_json(), self.config.seed, self.config.sensor

    @property
    def awaits_start(self) -> bool:
        return self._start is not None

    def waiting_reason(self) -> str:
        return self._start.waiting_reason() if self._start is not None else ""

    def wait_start(self, stop_event: threading.Event) -> bool:
        """Block until the simulator's ScenarioStart (StartSignal) and start the clock; False when stopped."""
        if self._start is None:
            return True
        t0 = self._start.wait(stop_event)
        if t0 is None:
            return False
        self.clock.start(t0)
        log.info("scenario started at %.3f (in %.2f s)", t0, t0 - self._now())
        return True

    # --- the stream ----------------------------------------------------------------------------------------

    def _wait_start(self) -> bool:
        """Block until the clock has a start (polling the stop event); False when stopped first."""
        while not self.clock.started:
            if sleep_until_stopped(0.05, self._stop):
                return False
        return True

    def read(self) -> tuple[np.ndarray, float] | None:
        if self.realtime:
            if not self._wait_start():
                return None
            # newest frame first: the frame due at the current wall time, skipping the ones in between
            due = math.floor(self.clock.scenario_time(self._now()) * self.fps + 1e-9)
            if due > self.index:
                self.dropped += due - self.index
                self.index = due
        t_s = self.index / self.fps
        if t_s > self.world.duration_s:
            return None
        t_unix = self.clock.unix_at(t_s)
        if self.realtime and sleep_until_stopped(t_unix - self._now(), self._stop):
            return None
        pose = self._robot_pose() if self._robot_pose is not None else None
        bgr, mask = self._render(self.world, self.config.sensor, t_s, robot_pose=pose, frame_index=self.index,
                                 noise=self.noise)
        self.last_mask = mask
        self.index += 1
        self.delivered += 1
        return bgr, t_unix

    def close(self) -> None:
        pass


class SimVisionPlugin:
    """The vision source plugin of ``type: sim`` (``agents/vision/interface.py`` VisionSourcePlugin)."""

    config_model = SimSourceConfig

    def camera_model(self, cfg: SimSourceConfig) -> OmniCameraModel:
        """The scenario's camera ``cfg.sensor``; SourceError naming scenario and sensor when there is none."""
        from agents.sim.world import World

        try:
            return World(cfg.scenario, seed=cfg.seed).scenario.camera(cfg.sensor).model
        except (KeyError, ValueError, OSError) as exc:
            raise SourceError(f"source: simulator {cfg.scenario!r}/{cfg.sensor!r}: {exc}") from exc

    def open(self, cfg: SimSourceConfig, node, *, robot_id: str = "robot") -> SimFrameSource:
        """The realtime simulated camera on ``node``: the robot drawn where the robot agent has driven it (its true
        pose on the truth key), the clock started by the simulator's ScenarioStart when ``await_start``."""
        follower = LiveRobotPose(robot_id)
        node.subscribe(node.keys.truth, follower.on_truth, GroundTruth)
        start = None
        if cfg.await_start:
            start = StartSignal(cfg)
            node.subscribe(node.keys.sim_start, start.on_start, ScenarioStart)
        return SimFrameSource(cfg, now=node.clock.now, robot_pose=follower.pose, stop_event=node.stop_event,
                              start=start)


#: ``agents.plugins.PLUGINS[("vision", "sim")]``
PLUGIN = SimVisionPlugin()
