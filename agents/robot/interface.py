"""What the robot agent needs from the machine it runs on: a drive base, its senses, a start signal.

The robot's own code (``agents/robot/main.py`` and the behaviours, planner, pose estimator, recognition, commands
and voice modules) talks to the hardware only through the types of this module. Where they come from is the
``source:`` section of the robot's config: its ``type`` names a plugin of ``agents/plugins.py``
(``("robot", "sim")``: ``PLUGIN`` of ``agents/sim/robot_io.py``, the simulator) that builds them at start.

A real robot implements, in its own plugin module (registered in ``agents.plugins.PLUGINS`` as
``("robot", "<type>")``):

- a :class:`DriveBase`: velocity setpoints in the body frame, encoder odometry and velocity, a latched emergency
  stop (see its docstring: a real driver also needs a watchdog that stops the motors when setpoints stop). The
  base's model - ``DriveConfig`` (the ``drive:`` section: wheel geometry and limits), the three-omni-wheel
  kinematics a driver turns setpoints into wheel speeds with, and ``SimHolonomicDrive``, the kinematic base with
  wheel slip that a simulator drives - is ``agents/robot/drive.py``, the other interface module of the robot;
- a :class:`RobotSenses`: its camera (calibrated ``OmniCameraModel`` of ``agents.vision.omnicam`` and a
  ``frame`` call returning the newest BGR image), the site map (a stored site plan: walls and piles of boxes, and
  a cheap version key that changes when a box is moved) and, optionally, its microphone (``reply_recorder``; a
  robot without one returns ``Heard(None, {"reason": "no microphone"})``);
- a :class:`RobotClock`: the time base of its senses (the wall clock on a real robot: :class:`WallClock`) and
  the start gating (a real robot starts at once);
- the plugin object: ``config_model`` (a pydantic model of the whole ``source:`` mapping, ``type`` included,
  ``extra="forbid"``) and ``open(cfg, node, drive) -> RobotIO`` (:class:`RobotPlugin`), called once at start
  inside the agent's :class:`~common.node.Node`, with the validated section, the node (to subscribe to a start
  message, read ``node.clock``) and the robot's ``DriveConfig``. It raises ``ValueError`` naming the field
  (``"source.<field>: reason"``) when the section cannot be served; the agent then reports ``failed`` with it.
  Besides the three objects, :class:`RobotIO` carries the home pose (where the odometry starts), the body radius,
  the time scale of the drive (1 on a real robot) and, in a simulator only, the robot's true state (``truth``).
- optionally a head (issue 23): a plugin that serves one has ``open_head(head_cfg, io, node) -> HeadIO``, called
  once after ``open`` when the robot's config has a ``head:`` section (``agents.robot.head.pipeline.HeadConfig``);
  :class:`HeadIO` holds the pan axis (``agents.robot.head.drive.PanHead``) and the :class:`HeadSenses` (two ear
  signals, the head camera). A plugin without ``open_head`` and a config without ``head:``: no head, the robot
  behaves as before.

Units: poses ``[x_m, y_m, heading_rad]`` in the site frame, body velocities ``[vx_mps, vy_mps, omega_radps]``
(x forward, y left, omega CCW), times in seconds.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from pydantic import BaseModel

    from agents.robot.voice import VoiceVerifier
    from agents.vision.omnicam import OmniCameraModel
    from common.messages import TruthObject
    from common.node import Node


# ---------------------------------------------------------------------------------------------------- site map
@dataclass
class Wall:
    """A wall segment from ``(x0_m, y0_m)`` to ``(x1_m, y1_m)`` with a thickness."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    thickness_m: float = 0.1


@dataclass
class Box:
    """A pile of boxes: rectangle centred at ``(cx_m, cy_m)``, size ``width_m`` x ``depth_m``, rotated by ``yaw_rad``."""

    cx_m: float
    cy_m: float
    width_m: float
    depth_m: float
    yaw_rad: float = 0.0


@dataclass
class SiteMap:
    """What the planner needs of a site: its extent and the static obstacles."""

    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float
    walls: list[Wall] = field(default_factory=list)
    boxes: list[Box] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------------- drive
class DriveBase(abc.ABC):
    """What the robot software needs from a base, simulated or real.

    A real base implements this on top of its motor controller, for example over a serial link:

    - ``command_velocity(vx, vy, omega)``: set the body-frame velocity setpoint (m/s, m/s, rad/s). The base
      applies its own velocity/acceleration limits and keeps the setpoint until the next call; a real driver
      must also stop the motors by itself (watchdog) if no setpoint arrives for a few hundred milliseconds.
    - ``step(dt)``: called by the agent loop every ``dt`` seconds; a real driver reads the wheel encoders here
      and integrates them into the odometry (the simulator also advances physics).
    - ``odometry()``: the pose integrated from the encoders since start, ``[x_m, y_m, heading_rad]`` in the
      site frame (start pose given at construction). It drifts; the agent corrects it (``pose.py``).
    - ``velocity()``: the measured body velocity (3,) from the encoders.
    - ``emergency_stop()``: brake at the hardware's emergency deceleration and hold zero until ``release()``;
      ``estopped`` tells whether such a stop is latched.
    """

    @abc.abstractmethod
    def command_velocity(self, vx_mps: float, vy_mps: float, omega_radps: float) -> None: ...

    @abc.abstractmethod
    def step(self, dt_s: float) -> None: ...

    @abc.abstractmethod
    def odometry(self) -> np.ndarray: ...

    @abc.abstractmethod
    def velocity(self) -> np.ndarray: ...

    @abc.abstractmethod
    def emergency_stop(self) -> None: ...

    @abc.abstractmethod
    def release(self) -> None: ...

    @property
    @abc.abstractmethod
    def estopped(self) -> bool: ...


# ---------------------------------------------------------------------------------------------------- senses
@dataclass
class Heard:
    """A recorded reply to the robot's spoken prompt: ``audio`` (N,) mono float at the voice config's
    ``rate_hz`` (None = nothing to identify) and the evidence for the ``voice_verification`` event
    (e.g. ``{"reason": "no reply"}``, ``{"distance_m": 1.5}``)."""

    audio: np.ndarray | None
    attrs: dict[str, Any] = field(default_factory=dict)


class ReplyRecorder(Protocol):
    """Records the reply, in the perception worker (:meth:`RobotSenses.reply_recorder` prepares it)."""

    def __call__(self, voice: VoiceVerifier) -> Heard:
        """The reply; ``voice`` (the agent's verifier) gives the recording settings (``cfg.rate_hz``,
        ``cfg.record_s``) and, for a simulator, the robot's microphone model (``simulated_reply``)."""
        ...


class RobotSenses(Protocol):
    """The robot's camera, site map and microphone. ``t_s`` is the senses' time (:meth:`RobotClock.time_s`)."""

    #: calibrated model of the robot's omnidirectional camera (``agents.vision.omnicam``), heading = robot heading
    cam: OmniCameraModel

    def frame(self, t_s: float) -> np.ndarray:
        """The camera image (H, W, 3) uint8 BGR at time ``t_s`` (a real camera: its newest frame). The agent
        asks once at start (the first frame may be slow) and then from its perception worker thread."""
        ...

    def site_map(self, t_s: float) -> SiteMap:
        """Walls and boxes of the site as they are at ``t_s``."""
        ...

    def site_version(self, t_s: float) -> Hashable:
        """A cheap key that changes when the site map does (a box moved); checked every ``map_check_period_s``."""
        ...

    def reply_recorder(self, track_xy: np.ndarray, t_s: float) -> ReplyRecorder:
        """Prepare to record the reply of the person at ``track_xy`` (2,) m after the prompt at ``t_s``; called by
        the control loop when the request arrives, the returned recorder runs in the perception worker."""
        ...


class RobotClock(Protocol):
    """Time base of the senses and start gating (a simulator's scenario clock; the wall clock on a real robot)."""

    #: the agent reports ``ready`` with :meth:`waiting_reason` and blocks in :meth:`wait` before it moves
    awaits_start: bool

    @property
    def started(self) -> bool:
        """Whether :meth:`time_s` is known yet (before, the agent reads the site at ``t_s = 0``)."""
        ...

    def time_s(self, now_unix: float) -> float:
        """The senses' time at wall-clock ``now_unix`` (UNIX s)."""
        ...

    def waiting_reason(self) -> str:
        """Why the agent waits ("" when it does not)."""
        ...

    def wait(self, stop_event) -> bool:
        """Block until started (True), or until ``stop_event`` is set first (False)."""
        ...


class WallClock:
    """The :class:`RobotClock` of a real robot: senses on the wall clock, no start to wait for."""

    awaits_start = False
    started = True

    def time_s(self, now_unix: float) -> float:
        return now_unix

    def waiting_reason(self) -> str:
        return ""

    def wait(self, stop_event) -> bool:
        return True


class HeadSenses(Protocol):
    """The head's two ears and forward camera (issue 23). ``t_s`` is the senses' time (:meth:`RobotClock.time_s`).

    A real head: ``ears`` returns the newest ``duration_s`` of its two microphones from a ring buffer (the block
    ending at ``t_s``), ``frame`` the newest image of the head camera; both at the head's pan at that moment."""

    #: sample rate of the ear signals (Hz)
    fs_hz: float

    def ears(self, t_s: float, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The left and right ear signals (n,) float (Pa) of the ``duration_s`` ending at ``t_s``."""
        ...

    def frame(self, t_s: float) -> np.ndarray:
        """The head camera's image (H, W, 3) uint8 BGR at ``t_s`` (the camera model: ``head.camera`` config)."""
        ...


@dataclass
class HeadIO:
    """What ``open_head`` builds: the pan axis (``agents.robot.head.drive.PanHead``) and the senses."""

    pan: Any
    senses: HeadSenses


# ---------------------------------------------------------------------------------------------------- plugin
@dataclass
class RobotIO:
    """Everything a plugin's ``open`` builds for the agent.

    ``home_pose`` (3,) is where the odometry starts and the pose estimator's prior, ``radius_m`` the body radius
    (the coverage of the robot's pose measurement), ``time_scale`` the drive seconds per wall second (a simulator
    at speed k: k), ``truth`` (simulator only) the robot's true state as a ``TruthObject`` published beside each
    pose measurement so that simulated cameras can draw it."""

    drive: DriveBase
    senses: RobotSenses
    clock: RobotClock
    home_pose: np.ndarray
    radius_m: float
    time_scale: float = 1.0
    truth: Callable[[], TruthObject] | None = None
    head: HeadIO | None = None


class RobotPlugin(Protocol):
    """The object a ``("robot", type)`` entry of ``agents.plugins.PLUGINS`` names (see the module docstring)."""

    config_model: type[BaseModel]

    def open(self, cfg: Any, node: Node, drive: BaseModel) -> RobotIO:
        """Drive, senses and clock for the validated ``source:`` section ``cfg`` and the robot's ``drive:``
        section (``agents.robot.drive.DriveConfig``); ValueError ``source.<field>: ...`` when it cannot."""
        ...
