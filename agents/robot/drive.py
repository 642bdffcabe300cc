"""Drive of the mobile robot: the holonomic three-wheel base's kinematics and limits, and its kinematic model.

The robot software drives any base through ``agents.robot.interface.DriveBase`` (the real-base contract).
This module holds what a driver of the Golem-like base needs (``DriveConfig``, the wheel kinematics, the limits)
and ``SimHolonomicDrive``, the kinematic model of that base with seeded wheel slip and a true pose, that the
simulator's robot plugin (``agents/sim/robot_io.py``) and the robot's offline closed loop (``simloop.py``) drive.

The paper's robot is a Golem platform, "an holonomic robot driven by three motors with omnidirectional wheels"
(002 Sec. 6). Three omni wheels sit at mounting angles ``alpha_i = 0, 120, 240 deg`` on a circle of radius
``L`` around the body centre; wheel ``i`` rolls along the tangent ``(-sin alpha_i, cos alpha_i)``. The inverse
kinematics (body velocity -> wheel angular speeds) is

    w = J @ [vx, vy, omega],   J[i] = [-sin alpha_i, cos alpha_i, L] / r            (wheel radius r)

and the forward kinematics is ``[vx, vy, omega] = J^-1 @ w`` (J is invertible for three wheels at 120 deg).
Body velocities are in the robot frame (x forward, y left, omega CCW); poses are ``[x_m, y_m, heading_rad]`` in
the site frame.

Wheel slip: the simulator turns each wheel at the commanded (limited) speed, and the encoders measure exactly
that, but the ground moves the robot by ``(1 - s_i) * w_i`` with a seeded random slip ``s_i`` per step. The
odometry integrates the encoder speeds, the true pose integrates the slipped ones, so odometry drifts from the
truth as the robot drives - the reason the pose is corrected from the fused track (``agents/robot/pose.py``).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.robot.interface import DriveBase


def wheel_matrix(wheel_radius_m: float, base_radius_m: float, angles_rad: np.ndarray | None = None) -> np.ndarray:
    """Inverse-kinematics matrix ``J`` (3, 3): wheel angular speeds (rad/s) = J @ [vx_mps, vy_mps, omega_radps].

    ``angles_rad`` (3,) are the wheel mounting angles in the body frame (default 0, 120, 240 deg).
    """
    if angles_rad is None:
        angles_rad = np.deg2rad([0.0, 120.0, 240.0])
    a = np.asarray(angles_rad, dtype=float)
    J = np.stack([-np.sin(a), np.cos(a), np.full_like(a, base_radius_m)], axis=1) / wheel_radius_m
    return J


def body_to_wheels(J: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """Wheel angular speeds (3,) rad/s from body velocity (3,) [vx_mps, vy_mps, omega_radps]: ``w = J v``."""
    return J @ np.asarray(v_body, dtype=float)


def wheels_to_body(J: np.ndarray, w_radps: np.ndarray) -> np.ndarray:
    """Body velocity (3,) [vx_mps, vy_mps, omega_radps] from wheel angular speeds (3,): ``v = J^-1 w``."""
    return np.linalg.solve(J, np.asarray(w_radps, dtype=float))


def integrate_pose(pose: np.ndarray, v_body: np.ndarray, dt_s: float) -> np.ndarray:
    """Advance a pose (3,) [x_m, y_m, heading_rad] by a constant body velocity (3,) for ``dt_s`` seconds.

    Exact for constant (vx, vy, omega): the body-frame displacement is rotated along the arc (midpoint rule is
    replaced by the closed form of the integral of R(theta0 + omega t) dt).
    """
    x, y, th = (float(v) for v in pose)
    vx, vy, om = (float(v) for v in v_body)
    if abs(om) < 1e-9:
        c, s = math.cos(th), math.sin(th)
        dx, dy = (c * vx - s * vy) * dt_s, (s * vx + c * vy) * dt_s
    else:
        th1 = th + om * dt_s
        # integral of R(theta) [vx, vy] dt with theta = th + om t
        sin_d, cos_d = math.sin(th1) - math.sin(th), math.cos(th1) - math.cos(th)
        dx = (vx * sin_d + vy * cos_d) / om
        dy = (-vx * cos_d + vy * sin_d) / om
    return np.array([x + dx, y + dy, wrap_angle(th + om * dt_s)])


def wrap_angle(a_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.atan2(math.sin(a_rad), math.cos(a_rad))
    return math.pi if w == -math.pi else w


def site_to_body(v_site: np.ndarray, heading_rad: float) -> np.ndarray:
    """Rotate a site-frame planar velocity (2,) into the body frame of a robot with the given heading."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    vx, vy = float(v_site[0]), float(v_site[1])
    return np.array([c * vx + s * vy, -s * vx + c * vy])


class DriveConfig(BaseModel):
    """Geometry and limits of the holonomic three-wheel base (defaults: Golem-sized robot)."""

    model_config = ConfigDict(extra="forbid")
    wheel_radius_m: float = Field(0.04, gt=0, description="omni wheel radius")
    base_radius_m: float = Field(0.20, gt=0, description="distance body centre -> wheel contact")
    max_speed_mps: float = Field(0.8, gt=0, description="limit on the planar speed |(vx, vy)|")
    max_omega_radps: float = Field(1.5, gt=0, description="limit on the yaw rate")
    max_accel_mps2: float = Field(0.8, gt=0, description="limit on the planar acceleration")
    max_alpha_radps2: float = Field(3.0, gt=0, description="limit on the yaw acceleration")
    estop_accel_mps2: float = Field(3.0, gt=0, description="deceleration used by an emergency stop")
    max_wheel_radps: float = Field(30.0, gt=0, description="motor limit on each wheel's angular speed")
    slip_mean: float = Field(0.02, ge=0, lt=0.5, description="mean fraction of wheel motion lost to slip")
    slip_std: float = Field(0.02, ge=0, lt=0.5, description="std of the per-step, per-wheel slip fraction")
    seed: int = Field(0, description="seed of the slip random generator")


def limit_velocity(v_body: np.ndarray, cfg: DriveConfig, J: np.ndarray) -> np.ndarray:
    """Clamp a body velocity (3,) to the speed, yaw-rate and per-wheel limits (scaling preserves direction)."""
    v = np.array(v_body, dtype=float)
    speed = math.hypot(v[0], v[1])
    if speed > cfg.max_speed_mps:
        v[:2] *= cfg.max_speed_mps / speed
    v[2] = float(np.clip(v[2], -cfg.max_omega_radps, cfg.max_omega_radps))
    w_max = float(np.max(np.abs(J @ v)))
    if w_max > cfg.max_wheel_radps:
        v *= cfg.max_wheel_radps / w_max
    return v


def limit_accel(v_now: np.ndarray, v_target: np.ndarray, dt_s: float, accel_mps2: float,
                alpha_radps2: float) -> np.ndarray:
    """Move the body velocity (3,) toward ``v_target`` with at most ``accel * dt`` planar change this step."""
    dv = np.asarray(v_target, dtype=float) - v_now
    dv_lin = math.hypot(dv[0], dv[1])
    max_lin = accel_mps2 * dt_s
    if dv_lin > max_lin:
        dv[:2] *= max_lin / dv_lin
    dv[2] = float(np.clip(dv[2], -alpha_radps2 * dt_s, alpha_radps2 * dt_s))
    return v_now + dv


class SimHolonomicDrive(DriveBase):
    """Simulated three-omni-wheel base: limits, seeded wheel slip, a true pose and a drifting odometry.

    State across calls: setpoint, current body velocity, true pose, odometry pose, the slip RNG.
    """

    def __init__(self, cfg: DriveConfig | None = None, start_pose: np.ndarray | tuple = (0.0, 0.0, 0.0)):
        self.cfg = cfg or DriveConfig()
        self.J = wheel_matrix(self.cfg.wheel_radius_m, self.cfg.base_radius_m)
        self._rng = np.random.default_rng(self.cfg.seed)
        self._setpoint = np.zeros(3)
        self._v = np.zeros(3)  # body velocity the wheels are turning at (encoder view)
        self._true = np.array(start_pose, dtype=float)
        self._odo = np.array(start_pose, dtype=float)
        self._true_v_site = np.zeros(2)
        self._estop = False
        self.distance_m = 0.0  # odometric path length since start

    def command_velocity(self, vx_mps: float, vy_mps: float, omega_radps: float) -> None:
        """Set the body-frame velocity setpoint; non-finite values are refused (ValueError naming the field)."""
        for name, val in (("vx_mps", vx_mps), ("vy_mps", vy_mps), ("omega_radps", omega_radps)):
            if not math.isfinite(val):
                raise ValueError(f"command_velocity: {name} is not finite ({val!r})")
        self._setpoint = limit_velocity(np.array([vx_mps, vy_mps, omega_radps]), self.cfg, self.J)

    def emergency_stop(self) -> None:
        """Latch an emergency stop: brake at ``estop_accel_mps2`` and ignore setpoints until ``release``."""
        self._estop = True

    def release(self) -> None:
        """Clear a latched emergency stop (setpoint reset to zero)."""
        self._estop = False
        self._setpoint = np.zeros(3)

    @property
    def estopped(self) -> bool:
        return self._estop

    def step(self, dt_s: float) -> None:
        """Advance by ``dt_s`` s: accelerate toward the setpoint, turn the wheels, slip, integrate both poses."""
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"step: dt_s must be a positive finite number, got {dt_s!r}")
        cfg = self.cfg
        if self._estop:
            target, acc, alpha = np.zeros(3), cfg.estop_accel_mps2, cfg.estop_accel_mps2 / cfg.base_radius_m
        else:
            target, acc, alpha = self._setpoint, cfg.max_accel_mps2, cfg.max_alpha_radps2
        self._v = limit_accel(self._v, target, dt_s, acc, alpha)
        w = body_to_wheels(self.J, self._v)
        slip = np.clip(self._rng.normal(cfg.slip_mean, cfg.slip_std, 3), 0.0, 0.5) if np.any(w) else np.zeros(3)
        v_true = wheels_to_body(self.J, w * (1.0 - slip))
        prev = self._true.copy()
        self._true = integrate_pose(self._true, v_true, dt_s)
        self._true_v_site = (self._true[:2] - prev[:2]) / dt_s
        self._odo = integrate_pose(self._odo, self._v, dt_s)
        self.distance_m += math.hypot(self._v[0], self._v[1]) * dt_s

    def odometry(self) -> np.ndarray:
        """Encoder-integrated pose (3,) [x_m, y_m, heading_rad], site frame; drifts from the truth."""
        return self._odo.copy()

    def velocity(self) -> np.ndarray:
        """Encoder body velocity (3,) [vx_mps, vy_mps, omega_radps]."""
        return self._v.copy()

    def true_pose(self) -> np.ndarray:
        """Simulator ground truth pose (3,) [x_m, y_m, heading_rad] (not available on a real base)."""
        return self._true.copy()

    def true_velocity_site(self) -> np.ndarray:
        """Simulator ground truth planar velocity (2,) [vx_mps, vy_mps], site frame."""
        return self._true_v_site.copy()
