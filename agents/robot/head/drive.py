"""The head's pan axis: what the robot software needs from a pan head, its limits, and a kinematic model of one.

The robot turns its head (two ears and the forward camera, issue 23 item 1) through :class:`PanHead`, a
``typing.Protocol`` like ``agents.robot.interface.DriveBase``. A real pan head implements it on its servo or
stepper controller (e.g. a Dynamixel servo on a serial bus):

- ``command_pan(target_deg)``: the angle to go to, degrees relative to the robot body's forward axis,
  counter-clockwise (positive = LEFT, the azimuth convention of ``sphere.py``). The head clamps the target to
  its range (``pan_min_deg``..``pan_max_deg``) and moves at most ``max_speed_dps``; the target is kept until the
  next call. A non-finite target is refused (ValueError naming the field) and the head stays where it is.
- ``step(dt_s)``: called by the agent's control loop every ``dt_s`` (s); a real driver reads the encoder here
  (the simulator advances the axis).
- ``pan_deg()``: the MEASURED pan angle now (encoder), degrees, same convention; it is what goes into every head
  measurement's sensor pose (robot heading + pan) and into the robot's status.
- ``target_deg()``: the clamped target being driven to; ``moving`` whether the axis has not reached it.
- ``cfg``: the :class:`PanConfig` (range and speed) the head was opened with.

A real driver must also stop the axis by itself at its end stops; the software never commands outside
``PanConfig``'s range. Units: degrees and seconds (``_deg``, ``_dps``, ``_s``).
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

from pydantic import BaseModel, ConfigDict, Field, model_validator


class PanConfig(BaseModel):
    """Range and speed of the pan axis (``head.pan:``); defaults: a servo head that turns +-90 deg at 90 deg/s."""

    model_config = ConfigDict(extra="forbid")
    pan_min_deg: float = Field(-90.0, ge=-180.0, le=0.0, description="rightmost pan angle (deg, + left)")
    pan_max_deg: float = Field(90.0, ge=0.0, le=180.0, description="leftmost pan angle (deg, + left)")
    max_speed_dps: float = Field(90.0, gt=0.0, le=720.0, description="pan speed limit (deg/s)")
    max_accel_dps2: float = Field(360.0, gt=0.0, le=10000.0, description="pan acceleration limit (deg/s^2)")
    reached_deg: float = Field(2.0, gt=0.0, le=20.0, description="the axis has reached its target within this")

    @model_validator(mode="after")
    def _range(self) -> "PanConfig":
        if self.pan_max_deg - self.pan_min_deg < 1.0:
            raise ValueError("pan_max_deg: the pan range must span at least 1 deg")
        return self

    def clamp(self, pan_deg: float) -> float:
        """``pan_deg`` limited to the range."""
        return min(max(float(pan_deg), self.pan_min_deg), self.pan_max_deg)


@runtime_checkable
class PanHead(Protocol):
    """The pan axis of the robot's head, simulated or real (see the module docstring)."""

    cfg: PanConfig

    def command_pan(self, target_deg: float) -> None: ...

    def step(self, dt_s: float) -> None: ...

    def pan_deg(self) -> float: ...

    def target_deg(self) -> float: ...

    @property
    def moving(self) -> bool: ...


class SimPanHead:
    """Kinematic pan axis: trapezoidal motion to the clamped target with the speed and acceleration limits.

    State: the pan angle, its rate and the target (all degrees, deg/s)."""

    def __init__(self, cfg: PanConfig | None = None, start_deg: float = 0.0):
        self.cfg = cfg or PanConfig()
        self._pan = self.cfg.clamp(start_deg)
        self._rate = 0.0
        self._target = self._pan

    def command_pan(self, target_deg: float) -> None:
        if not (isinstance(target_deg, (int, float)) and math.isfinite(target_deg)):
            raise ValueError(f"command_pan: target_deg is not finite ({target_deg!r})")
        self._target = self.cfg.clamp(target_deg)

    def step(self, dt_s: float) -> None:
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"step: dt_s must be a positive finite number, got {dt_s!r}")
        c = self.cfg
        err = self._target - self._pan
        # the fastest rate that still stops at the target: v^2 = 2 a d
        v_stop = math.sqrt(2.0 * c.max_accel_dps2 * abs(err))
        want = math.copysign(min(c.max_speed_dps, v_stop, abs(err) / dt_s), err)
        dv = max(-c.max_accel_dps2 * dt_s, min(c.max_accel_dps2 * dt_s, want - self._rate))
        self._rate += dv
        new = self._pan + self._rate * dt_s
        if (self._target - new) * err <= 0:  # passed or reached the target
            new, self._rate = self._target, 0.0
        self._pan = c.clamp(new)

    def pan_deg(self) -> float:
        return self._pan

    def target_deg(self) -> float:
        return self._target

    @property
    def moving(self) -> bool:
        return abs(self._target - self._pan) > self.cfg.reached_deg or abs(self._rate) > 1e-6
