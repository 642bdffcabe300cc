"""Scenario files: the validated description of a simulated site (plan, intruders, robot, sensors, conditions).

A scenario is a YAML file in ``agents/sim/scenarios/`` (or any path). Times ``*_s`` are scenario seconds
since the scenario start; positions are site-frame metres (x east, y north, z up, floor z = 0); colours are
RGB 0-255 (the convention of the ``colours`` attribute of common/messages.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from agents.vision.omnicam import OmniCameraModel, robot_camera_default

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

XY = tuple[float, float]
RGB = tuple[int, int, int]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RoomConfig(_Model):
    polygon_m: list[XY] = Field(min_length=3, description="room outline, site frame, m (walls on its edges)")
    wall_height_m: float = Field(2.8, gt=0.5, le=10.0, description="wall (and ceiling) height, m")
    rt60_s: float = Field(0.45, gt=0.0, le=3.0, description="target reverberation time for the acoustics, s")
    floor_tile_m: float = Field(0.5, gt=0.05, le=5.0, description="floor tile size, m")
    floor_rgb: RGB = Field((168, 150, 128), description="mean floor colour")
    wall_rgb: RGB = Field((196, 198, 188), description="mean wall colour")
    ceiling_rgb: RGB = Field((225, 225, 220), description="ceiling colour")


class BoxMove(_Model):
    t_s: float = Field(ge=0.0, description="scenario time of the move (instantaneous), s")
    center_m: XY
    yaw_rad: float = 0.0


class BoxConfig(_Model):
    id: str
    center_m: XY
    size_m: tuple[float, float, float] = Field(description="(length along yaw, width, height), m")
    yaw_rad: float = 0.0
    rgb: RGB = (150, 110, 70)
    moves: list[BoxMove] = Field(default_factory=list, description="later positions, sorted by t_s")

    @field_validator("size_m")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(v) <= 0:
            raise ValueError("all box sizes must be > 0")
        return v

    @field_validator("moves")
    @classmethod
    def _sorted(cls, v: list[BoxMove]) -> list[BoxMove]:
        if any(b.t_s < a.t_s for a, b in zip(v, v[1:])):
            raise ValueError("box moves must be sorted by t_s")
        return v


class StopConfig(_Model):
    waypoint: int = Field(ge=0, description="index in path_m where the intruder stops")
    duration_s: float = Field(gt=0.0, description="how long it stands still, s")


class VoiceConfig(_Model):
    text: str = Field(min_length=1, description="what the intruder says")
    voice: str = Field("en", description="espeak-ng voice name (e.g. en, en-us, en+f3)")
    start_s: float = Field(0.0, ge=0.0, description="scenario time when the utterance starts, s")
    repeat_s: float | None = Field(None, gt=0.0, description="repeat period, s (None = once)")
    level_db: float = Field(65.0, description="speech level at 1 m, dB SPL")


class TalkConfig(_Model):
    """A stretch of talking heard by the robot's head (issue 23): speech-like sound from the mouth, or only the lips
    moving (``lips_only``: seed 000's false lip movement)."""

    start_s: float = Field(ge=0.0, description="scenario time the talking starts, s")
    end_s: float = Field(gt=0.0, description="scenario time it ends, s")
    lips_only: bool = Field(False, description="the lips move, no sound")
    level_db: float = Field(68.0, ge=30.0, le=100.0, description="speech level at 1 m, dB SPL")

    @model_validator(mode="after")
    def _order(self) -> "TalkConfig":
        if self.end_s <= self.start_s:
            raise ValueError("end_s must be after start_s")
        return self


class IntruderConfig(_Model):
    id: str
    path_m: list[XY] = Field(min_length=1, description="waypoints, site frame, m")
    speed_mps: float = Field(1.3, gt=0.0, le=4.0, description="walking speed, m/s")
    start_s: float = Field(0.0, ge=0.0, description="time the intruder appears at path_m[0], s")
    end_s: float | None = Field(None, description="time it leaves the scene (None = stays at the last waypoint)")
    stops: list[StopConfig] = Field(default_factory=list)
    colours_rgb: tuple[RGB, RGB, RGB] = Field(description="body bands bottom to top: legs, torso, head")
    height_m: float = Field(1.75, gt=0.5, le=2.3)
    radius_m: float = Field(0.2, gt=0.05, le=0.5, description="torso radius, m (legs 0.8x, head 0.55x)")
    voice: VoiceConfig | None = None
    talking: list[TalkConfig] = Field(default_factory=list, description="what the robot's head hears and sees "
                                      "the person say (binaural audio, moving lips); none: silent, still lips")
    footsteps: bool = Field(True, description="render impulsive footsteps while walking")
    footstep_level_db: float = Field(60.0, description="footstep level at 1 m, dB SPL")
    visible: bool = Field(True, description="False: not drawn in any image")
    lit: bool = Field(True, description="False: in darkness (drawn nearly black)")

    @model_validator(mode="after")
    def _stops_in_path(self) -> "IntruderConfig":
        for s in self.stops:
            if s.waypoint >= len(self.path_m):
                raise ValueError(f"stop waypoint {s.waypoint} outside path_m (len {len(self.path_m)})")
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError("end_s must be after start_s")
        return self


class PoseConfig(_Model):
    x_m: float
    y_m: float
    heading_rad: float = 0.0


class RobotScriptPoint(_Model):
    t_s: float = Field(ge=0.0)
    x_m: float
    y_m: float
    heading_rad: float = 0.0


class RobotConfig(_Model):
    id: str = "robot"
    home: PoseConfig
    radius_m: float = Field(0.25, gt=0.05, le=1.0)
    height_m: float = Field(0.45, gt=0.05, le=1.5, description="body height (the camera mast rises above)")
    rgb: RGB = (60, 70, 90)
    max_speed_mps: float = Field(0.8, gt=0.0, le=3.0)
    max_accel_mps2: float = Field(1.0, gt=0.0, le=10.0)
    max_yaw_rate_radps: float = Field(2.0, gt=0.0, le=10.0)
    camera_id: str = "robot_cam"
    camera: OmniCameraModel = Field(default_factory=robot_camera_default,
                                    description="robot camera; x/y/yaw are overridden by the robot pose")
    camera_fps: float = Field(15.0, gt=0.0, le=120.0, description="robot camera frame rate, Hz")
    camera_noise_sigma: float = Field(2.5, ge=0.0, le=50.0, description="robot camera sensor noise, grey levels")
    script: list[RobotScriptPoint] = Field(default_factory=list,
                                           description="offline-rendering path (live runs follow commands)")
    head: dict | None = Field(None, description="the robot agent's head: section when the simulator runs it "
                              "(issue 23, agents/robot/head/pipeline.py HeadConfig; {} = defaults); None: no head")


class ArrayConfig(_Model):
    id: str
    x_m: float
    y_m: float
    heading_rad: float = 0.0
    height_m: float = Field(1.2, gt=0.0, le=10.0)
    n_mics: int = Field(32, ge=2, le=256)
    diameter_m: float = Field(0.30, gt=0.0, le=5.0)
    rate_hz: int = Field(16000, ge=8000, le=96000)


class CameraPlacement(_Model):
    id: str
    model: OmniCameraModel
    fps: float = Field(15.0, gt=0.0, le=120.0, description="frame rate, Hz")
    noise_sigma: float = Field(2.5, ge=0.0, le=50.0, description="per-pixel Gaussian sensor noise, grey levels")


class SensorsConfig(_Model):
    arrays: list[ArrayConfig] = Field(default_factory=list)
    cameras: list[CameraPlacement] = Field(default_factory=list)


class LightingConfig(_Model):
    gain: float = Field(1.0, gt=0.0, le=3.0, description="overall illumination gain")
    drift_amplitude: float = Field(0.08, ge=0.0, le=0.8, description="relative amplitude of slow drift")
    drift_period_s: float = Field(45.0, gt=1.0, description="period of the drift, s")
    gradient_amplitude: float = Field(0.05, ge=0.0, le=0.8, description="drifting window-light gradient")
    dark: bool = Field(False, description="scene in darkness (gain x dark_gain)")
    dark_gain: float = Field(0.06, gt=0.0, le=1.0)


class ClutterConfig(_Model):
    polygon_m: list[XY] = Field(min_length=3, description="floor region of waving clutter (a plant's shadow)")
    rgb_a: RGB = (40, 90, 40)
    rgb_b: RGB = (110, 160, 90)
    freq_hz: float = Field(1.2, gt=0.0, le=20.0)


class InterfererConfig(_Model):
    kind: Literal["noise", "tone", "speech"] = "noise"
    x_m: float
    y_m: float
    z_m: float = 1.0
    level_db: float = 55.0
    start_s: float = 0.0
    stop_s: float | None = None
    text: str = "the radio is playing in the next room"
    voice: str = "en+m3"


class AcousticsConfig(_Model):
    background_snr_db: float = Field(25.0, ge=-20.0, le=80.0, description="diffuse background noise SNR, dB")
    interferer: InterfererConfig | None = None


class Scenario(_Model):
    name: str
    description: str = ""
    duration_s: float = Field(gt=0.0, le=600.0)
    site: str = "lab"
    room: RoomConfig
    boxes: list[BoxConfig] = Field(default_factory=list)
    intruders: list[IntruderConfig] = Field(default_factory=list)
    robot: RobotConfig | None = None
    sensors: SensorsConfig = Field(default_factory=SensorsConfig)
    lighting: LightingConfig = Field(default_factory=LightingConfig)
    clutter: list[ClutterConfig] = Field(default_factory=list)
    acoustics: AcousticsConfig = Field(default_factory=AcousticsConfig)

    @model_validator(mode="after")
    def _unique_ids(self) -> "Scenario":
        ids = [b.id for b in self.boxes] + [p.id for p in self.intruders]
        ids += [a.id for a in self.sensors.arrays] + [c.id for c in self.sensors.cameras]
        if self.robot is not None:
            ids += [self.robot.id, self.robot.camera_id]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"duplicate ids: {dup}")
        if len(self.intruders) > 250:
            raise ValueError("at most 250 intruders (mask ids are uint8)")
        return self

    def camera(self, camera_id: str) -> CameraPlacement:
        """The placement of a static camera, or the robot camera (with the robot's home pose)."""
        for c in self.sensors.cameras:
            if c.id == camera_id:
                return c
        if self.robot is not None and self.robot.camera_id == camera_id:
            h = self.robot.home
            return CameraPlacement(id=camera_id, model=self.robot.camera.with_pose(h.x_m, h.y_m, h.heading_rad),
                                   fps=self.robot.camera_fps, noise_sigma=self.robot.camera_noise_sigma)
        raise KeyError(f"no camera {camera_id!r} in scenario {self.name!r}")

    def array(self, array_id: str) -> ArrayConfig:
        for a in self.sensors.arrays:
            if a.id == array_id:
                return a
        raise KeyError(f"no acoustic array {array_id!r} in scenario {self.name!r}")

    def sensor_ids(self) -> list[str]:
        ids = [a.id for a in self.sensors.arrays] + [c.id for c in self.sensors.cameras]
        if self.robot is not None:
            ids.append(self.robot.camera_id)
        return ids


class ScenarioError(ValueError):
    """A scenario file that cannot be found or does not validate (the message names file and field)."""


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios (file stems in agents/sim/scenarios/), sorted."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def scenario_path(name_or_path: str | Path) -> Path:
    """Resolve a shipped scenario name or a file path."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.exists():
        return p
    cand = SCENARIO_DIR / f"{name_or_path}.yaml"
    if cand.exists():
        return cand
    raise ScenarioError(f"unknown scenario {str(name_or_path)!r}; shipped: {', '.join(list_scenarios())}")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by shipped name or path. Raises ScenarioError naming file and field."""
    path = scenario_path(name_or_path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from exc
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        errs = "; ".join(f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in exc.errors())
        raise ScenarioError(f"{path}: {errs}") from exc
