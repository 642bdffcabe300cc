"""Typed, versioned messages: the contract between DPS machines.

Every message is a dataclass. On the bus it is a msgpack map; in offline files it is one JSON object per
line (JSON Lines) with the same field names plus ``"type"`` and ``"v"`` (schema version). Decoding is where
validation happens (:mod:`common.validation`); a receiver never trusts a payload before that.

Conventions (documented in full in ``common/PROTOCOL.md``):

- times are UNIX seconds (float64), capture time, NTP-corrected by the sender;
- positions are metres in the site frame (x east, y north, z up), angles radians, CCW from the x axis;
- covariances are full symmetric positive-definite matrices in the units of their vector.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

SCHEMA_VERSION = 1

#: Detection kinds known to the protocol and the dimension of their ``z``. The fusion server adds a model
#: for each; a new kind needs an entry here, a measurement model, and a line in PROTOCOL.md.
DETECTION_DIMS: dict[str, int] = {
    "position": 2,  # z = [x_m, y_m] site frame
    "bearing": 1,  # z = [angle_rad] sensor frame (relative to sensor heading, CCW, wrapped to (-pi, pi])
    "relpos": 2,  # z = [x_m, y_m] sensor frame of a (moving) sensor; pose covariance in sensor_cov
}

TRACK_STATUSES = ("tentative", "confirmed", "coasting", "deleted")
ROBOT_ACTIONS = ("goto_track", "goto_point", "patrol", "stop", "estop", "home", "nudge", "verify_voice",
                 "look_at")  # look_at (issue 23): turn the robot's head; args {bearing_deg} or {track_id}
REPLY_STATES = ("accepted", "refused", "running", "done", "failed")
#: Lifecycle of a process, in its AgentStatus: starting (heavy start-up work, not yet measuring), ready
#: (working at its rate), degraded (working, but behind, dropping or missing a part; ``reason`` says what),
#: failed (cannot work; ``reason`` says why; the process may exit right after).
AGENT_STATES = ("starting", "ready", "degraded", "failed")
#: Coverage kinds an agent declares (Measurement ``attrs["coverage"]``, AgentStatus ``extra["coverage"]``):
#: whether a target at a given place *could* have been detected by that sensor, so that the fusion server
#: counts a miss only from a sensor that could have seen the target.
#:   {"kind": "sector", "range_m": R, "fov_rad": F}  - within R of the sensor pose and |bearing - heading| <= F/2
#:                                                    (F = 2 pi: a disc; an omnidirectional camera)
#:   {"kind": "audible"}                             - detects only targets that make a sound: its silence is
#:                                                    never a miss (acoustic arrays)
#: No coverage: the sensor is assumed to see the whole site.
COVERAGE_KINDS = ("sector", "audible")


@dataclass
class Pose2D:
    """Pose of a sensor in the site frame."""

    x_m: float
    y_m: float
    heading_rad: float = 0.0


@dataclass
class Detection:
    """One Gaussian observation of one object: ``z ~ N(h(x), R)`` with ``h`` named by ``kind``."""

    kind: str
    z: np.ndarray  # (d,) float64
    R: np.ndarray  # (d, d) float64, symmetric positive definite
    attrs: dict[str, Any] = field(default_factory=dict)
    entity: str | None = None  # a known entity ("robot"); None for an unknown target (intruder)


@dataclass
class Measurement:
    """All detections of one sensor at one capture instant ``t`` (UNIX s, NTP-corrected)."""

    TYPE: ClassVar[str] = "Measurement"
    agent: str
    seq: int
    t: float
    sensor: Pose2D
    detections: list[Detection]
    attrs: dict[str, Any] = field(default_factory=dict)
    sensor_cov: np.ndarray | None = None  # (3, 3) covariance of (x_m, y_m, heading_rad) of a moving sensor


@dataclass
class Track:
    """A fused track: state ``x = [x_m, y_m, vx_mps, vy_mps]`` with covariance ``P`` at time ``t``."""

    TYPE: ClassVar[str] = "Track"
    id: int
    t: float
    x: np.ndarray  # (4,)
    P: np.ndarray  # (4, 4)
    status: str
    sources: list[str] = field(default_factory=list)
    attrs: dict[str, Any] = field(default_factory=dict)
    entity: str | None = None


@dataclass
class ClockState:
    """NTP synchronisation state of a process."""

    synced: bool
    offset_s: float  # true time - local time, as last measured
    delay_s: float  # round-trip delay of the last good exchange
    server: str = ""
    last_sync_t: float = 0.0  # UNIX s of the last good exchange (0 = never)
    error: str = ""


@dataclass
class AgentStatus:
    """Health of one process, published periodically on ``status/<agent>``."""

    TYPE: ClassVar[str] = "AgentStatus"
    agent: str
    role: str
    t: float
    clock: ClockState
    rates_hz: dict[str, float] = field(default_factory=dict)  # per published/received stream
    counters: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)  # reason -> count
    extra: dict[str, Any] = field(default_factory=dict)
    state: str = "ready"  # one of AGENT_STATES
    reason: str = ""  # why the state is not "ready", in words a guard understands


@dataclass
class Event:
    """Something staff should see on the timeline (track started, identified, robot command, ...)."""

    TYPE: ClassVar[str] = "Event"
    t: float
    kind: str
    track_id: int | None = None
    text: str = ""
    attrs: dict[str, Any] = field(default_factory=dict)
    source: str = ""


@dataclass
class RobotCommand:
    """A command to a robot. ``request_id`` makes it idempotent."""

    TYPE: ClassVar[str] = "RobotCommand"
    request_id: str
    sender: str
    t: float
    action: str
    args: dict[str, Any] = field(default_factory=dict)


@dataclass
class RobotReply:
    """The robot's answer to a command: accepted/refused, then running (progress), then done/failed."""

    TYPE: ClassVar[str] = "RobotReply"
    request_id: str
    t: float
    state: str
    detail: str = ""
    progress: float = 0.0
    robot: str = ""


@dataclass
class TruthObject:
    """Ground truth of one simulated object."""

    id: str
    kind: str  # "person" | "robot" | "box"
    x_m: float
    y_m: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    attrs: dict[str, Any] = field(default_factory=dict)


@dataclass
class GroundTruth:
    """Simulator ground truth at time ``t``."""

    TYPE: ClassVar[str] = "GroundTruth"
    t: float
    objects: list[TruthObject]
    source: str = ""


@dataclass
class Image:
    """A JPEG image (robot close-up, camera thumbnail) with its metadata."""

    TYPE: ClassVar[str] = "Image"
    agent: str
    t: float
    kind: str  # "closeup" | "thumbnail"
    jpeg: bytes
    width: int
    height: int
    attrs: dict[str, Any] = field(default_factory=dict)


@dataclass
class AudioChunk:
    """A short mono PCM chunk (beamformed toward a track)."""

    TYPE: ClassVar[str] = "AudioChunk"
    agent: str
    t: float  # capture time of the first sample
    track_id: int | None
    rate_hz: int
    pcm: bytes  # int16 little-endian mono
    attrs: dict[str, Any] = field(default_factory=dict)


@dataclass
class ScenarioStart:
    """Simulator only: the scenario clock of a run (scenario second ``t_s`` is UNIX ``t0_unix + t_s / speed``).

    Published by ``dps sim`` once every simulated agent it started is ready, and repeated every second, so
    that simulated agents whose config leaves ``t0_unix`` unset start rendering at the same instant."""

    TYPE: ClassVar[str] = "ScenarioStart"
    t: float  # publication time, UNIX s
    scenario: str
    seed: int
    t0_unix: float
    speed: float = 1.0
    source: str = ""


#: Top-level message types by wire name.
MESSAGE_TYPES: dict[str, type] = {
    cls.TYPE: cls
    for cls in (Measurement, Track, AgentStatus, Event, RobotCommand, RobotReply, GroundTruth, Image, AudioChunk,
                ScenarioStart)
}

