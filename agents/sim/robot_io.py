"""The simulator's robot plugin: the robot agent's drive, senses and start in the shared deterministic world.

``agents.plugins.PLUGINS[("robot", "sim")]`` names :data:`PLUGIN`; the robot agent resolves it for::

    source:
      type: sim               # the default of a robot config
      scenario: robot_pursuit # shipped scenario name or YAML path (it must have a robot)
      seed: 0
      t0_unix: null           # scenario start, UNIX s (None = the agent's start, or see await_start)
      await_start: false      # true: wait for the simulator's ScenarioStart on dps/<site>/sim/start
      speed: 1.0              # scenario seconds per wall second; the drive advances as fast
      sensor: robot_cam       # the scenario's robot camera id

and builds the interfaces of ``agents.robot.interface`` on the world of that scenario:

- the drive: the robot's kinematic base model (``agents.robot.drive.SimHolonomicDrive``, seeded wheel slip) at
  the scenario's home pose; its TRUE pose is what the camera is rendered at and what the agent publishes as
  ``GroundTruth`` (kind ``robot``) for the simulated static cameras;
- the senses (:class:`SimSenses`): camera frames rendered at the true pose, the site map from the world's room
  and boxes where they are at scenario time, the scripted voices of the intruders as heard at the robot;
- the head (``open_head``, with a ``head:`` section in the robot's config): ``agents/sim/head_io.py``;
- the clock (:class:`SimClock`): the scenario clock (``agents.sim.source.ScenarioClock``) and, with
  ``await_start``, the wait for ``ScenarioStart`` (``StartSignal``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from agents.robot.drive import DriveConfig, SimHolonomicDrive
from agents.robot.interface import Box, Heard, RobotIO, SiteMap, Wall
from agents.sim.source import ScenarioClock, SimSourceConfig, StartSignal
from agents.sim.world import RobotPose, World
from common.messages import ScenarioStart, TruthObject
from common.node import Node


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
    """Camera, site map and microphone of the simulated robot (``agents.robot.interface.RobotSenses``).

    State: the world, the robot's true pose (a callable: the simulated drive's), the robot-camera renderer and
    the number of frames rendered (the frame index of the sensor noise)."""

    def __init__(self, world: World, true_pose: Callable[[], np.ndarray]):
        self.world = world
        r = world.robot
        if r is None:
            raise ValueError(f"scenario {world.scenario.name!r} has no robot (field 'robot')")
        self.camera_id = r.camera_id
        self.cam = world.scenario.camera(self.camera_id).model
        self._true_pose = true_pose
        self._renderer = None
        self.frames = 0

    def frame(self, t_s: float, pose: np.ndarray | None = None) -> np.ndarray:
        """Robot camera image (H, W, 3) uint8 BGR at scenario time ``t_s`` and the true pose (3,) (given, or
        the drive's now)."""
        from agents.sim.camera_render import get_renderer
        if pose is None:
            pose = self._true_pose()
        if self._renderer is None:
            self._renderer = get_renderer(self.world, self.camera_id)
        img, _ = self._renderer.render(t_s, RobotPose(float(pose[0]), float(pose[1]), float(pose[2])),
                                       frame_index=self.frames)
        self.frames += 1
        return img

    def site_map(self, t_s: float) -> SiteMap:
        return site_from_world(self.world, t_s)

    def site_version(self, t_s: float) -> tuple:
        return boxes_key(self.world, t_s)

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

    def reply_recorder(self, track_xy: np.ndarray, t_s: float):
        """The reply of the intruder nearest to ``track_xy`` at ``t_s``: its scripted voice through the robot's
        microphone model (``VoiceVerifier.simulated_reply``) at its distance from the robot's true pose at the
        request; no audio ("nobody at the track position" / "no reply") when nobody is there or they are silent."""
        xy, pose = np.array(track_xy, dtype=float), self._true_pose()

        def record(voice) -> Heard:
            person, _ = self.people_near(xy, t_s)
            vc = self.voice_of(person.id) if person is not None else None
            if vc is None:
                return Heard(None, {"reason": "no reply" if person is not None else "nobody at the track position"})
            dist = math.hypot(person.x_m - pose[0], person.y_m - pose[1])
            return Heard(voice.simulated_reply(vc.text, vc.voice, vc.level_db, dist), {"distance_m": round(dist, 2)})

        return record


class SimClock:
    """Scenario time of the senses (``t_s = (now - t0_unix) * speed``) and, with ``await_start``, the wait for the
    simulator's ScenarioStart (``agents.robot.interface.RobotClock``)."""

    def __init__(self, cfg: SimSourceConfig, node: Node):
        self.awaits_start = cfg.await_start
        self._start = StartSignal(cfg)
        if cfg.await_start:
            node.subscribe(node.keys.sim_start, self._start.on_start, ScenarioStart)
        self._clock = ScenarioClock(cfg, node.clock.now())

    @property
    def started(self) -> bool:
        return self._clock.started

    def time_s(self, now_unix: float) -> float:
        return self._clock.scenario_time(now_unix)

    def waiting_reason(self) -> str:
        return self._start.waiting_reason()

    def wait(self, stop_event) -> bool:
        t0 = self._start.wait(stop_event)
        if t0 is None:
            return False
        self._clock.start(t0)
        return True


def load_world(cfg: SimSourceConfig) -> World:
    """The simulated world of the ``source:`` section; ValueError naming the field when unusable."""
    from agents.sim.scenario import ScenarioError
    try:
        world = World(cfg.scenario, cfg.seed)
    except ScenarioError as e:
        raise ValueError(f"source.scenario: {e}") from None
    if world.robot is None:
        raise ValueError(f"source.scenario: scenario {world.scenario.name!r} has no robot")
    if cfg.sensor != world.robot.camera_id:
        raise ValueError(f"source.sensor: {cfg.sensor!r} is not the robot camera "
                         f"({world.robot.camera_id!r}) of scenario {world.scenario.name!r}")
    return world


class SimRobotPlugin:
    """``source: {type: sim}`` of the robot agent (``agents.robot.interface.RobotPlugin``)."""

    config_model = SimSourceConfig

    def open(self, cfg: SimSourceConfig, node: Node, drive: DriveConfig) -> RobotIO:
        """The world of ``cfg``, the drive at its home pose, the senses and the scenario clock (subscribed to
        ScenarioStart with ``await_start``); ValueError ``source.<field>: ...`` when the world is unusable."""
        world = load_world(cfg)
        clock = SimClock(cfg, node)
        r = world.robot
        home = np.array([r.home.x_m, r.home.y_m, r.home.heading_rad])
        base = SimHolonomicDrive(drive, home)
        speed = float(cfg.speed)

        def truth() -> TruthObject:
            tp, tv = base.true_pose(), base.true_velocity_site() * speed
            return TruthObject(id=r.id, kind="robot", x_m=float(tp[0]), y_m=float(tp[1]), vx_mps=float(tv[0]),
                               vy_mps=float(tv[1]), attrs={"heading_rad": float(tp[2]), "radius_m": r.radius_m})

        return RobotIO(drive=base, senses=SimSenses(world, base.true_pose), clock=clock, home_pose=home,
                       radius_m=r.radius_m, time_scale=speed, truth=truth)

    def open_head(self, head_cfg, io: RobotIO, node: Node):
        """The simulated head (``agents/sim/head_io.py``) on the robot that :meth:`open` built: its ears and camera
        at the drive's true pose + the pan, in the same world."""
        from agents.sim.head_io import open_head
        return open_head(io.senses.world, io.drive.true_pose, head_cfg)


#: the plugin object of ``PLUGINS[("robot", "sim")]``
PLUGIN = SimRobotPlugin()
