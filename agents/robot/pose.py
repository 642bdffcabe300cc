"""Robot pose: odometric dead reckoning corrected by the robot's own fused track (an extended Kalman filter).

"An update on its position and the position of the intruder is received ten times per second and on this short
time interval the odometric data can be considered reliable" (002 Sec. 6). The state is the pose
``x = [x_m, y_m, heading_rad]`` with covariance ``P`` (3, 3).

Predict with an odometry increment: the body-frame displacement ``d = R(-th_odo) (odo_k - odo_{k-1})`` and
heading change ``dth`` are re-applied at the estimated heading,

    x' = x + [R(th) d, dth]                 F = [[1, 0, -dy_site], [0, 1, dx_site], [0, 0, 1]]
    P' = F P F' + Q,  Q = diag(k_xy^2 |d|, k_xy^2 |d|, k_th^2 |d| + k_rot^2 |dth|)

so the uncertainty grows with the distance travelled since the last correction (slip is proportional to motion).

Correct with the fused position of the robot's track (``Track.entity == "robot"``) ``z = track.x[:2]``,
``R = c * track.P[:2, :2]`` (``c >= 1`` because the track already contains this robot's own published pose), at
the track time (the pose at that time is looked up in a short history and the innovation applied now):

    y = z - H x(t),  S = H P H' + R,  K = P H' S^-1,  x += K y,  P = (I - K H) P (I - K H)' + K R K'

with ``H = [[1, 0, 0], [0, 1, 0]]``; the heading is corrected through the position-heading cross covariance that
motion builds up. Innovations beyond a chi-square gate are rejected (counted).
"""

from __future__ import annotations

import collections
import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.robot.drive import wrap_angle

H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


class PoseConfig(BaseModel):
    """Noise model of the odometry and settings of the correction."""

    model_config = ConfigDict(extra="forbid")
    xy_sigma_per_sqrt_m: float = Field(0.05, gt=0, description="position std growth, m per sqrt(m travelled)")
    heading_sigma_per_sqrt_m: float = Field(0.03, gt=0, description="heading std growth, rad per sqrt(m)")
    heading_sigma_per_sqrt_rad: float = Field(0.03, ge=0, description="heading std growth per sqrt(rad turned)")
    init_sigma_m: float = Field(0.2, gt=0, description="initial position std")
    init_heading_sigma_rad: float = Field(0.1, gt=0, description="initial heading std")
    min_sigma_m: float = Field(0.02, gt=0, description="floor on the published position std")
    fused_R_inflation: float = Field(2.0, ge=1.0, description="factor on the fused track covariance (own data reused)")
    gate_chi2: float = Field(13.8, gt=0, description="reject a correction beyond this Mahalanobis^2 (2 dof)")
    reset_after_rejects: int = Field(10, ge=1, description="consecutive gate rejects before re-initialising on z")
    history_s: float = Field(3.0, gt=0, description="how far back a correction may be applied")
    publish_rate_hz: float = Field(10.0, gt=0, le=100, description="pose measurement rate")


def odometry_increment(odo_prev: np.ndarray, odo_now: np.ndarray) -> tuple[np.ndarray, float]:
    """Body-frame displacement (2,) m and heading change (rad) between two odometry poses (3,)."""
    c, s = math.cos(odo_prev[2]), math.sin(odo_prev[2])
    dx, dy = odo_now[0] - odo_prev[0], odo_now[1] - odo_prev[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy]), wrap_angle(odo_now[2] - odo_prev[2])


def predict(x: np.ndarray, P: np.ndarray, d_body: np.ndarray, dth: float,
            cfg: PoseConfig) -> tuple[np.ndarray, np.ndarray]:
    """EKF prediction with an odometry increment; returns (x (3,), P (3, 3))."""
    c, s = math.cos(x[2]), math.sin(x[2])
    dxs, dys = c * d_body[0] - s * d_body[1], s * d_body[0] + c * d_body[1]
    x_new = np.array([x[0] + dxs, x[1] + dys, wrap_angle(x[2] + dth)])
    F = np.array([[1.0, 0.0, -dys], [0.0, 1.0, dxs], [0.0, 0.0, 1.0]])
    dist = math.hypot(*d_body)
    q_xy = cfg.xy_sigma_per_sqrt_m ** 2 * dist
    q_th = cfg.heading_sigma_per_sqrt_m ** 2 * dist + cfg.heading_sigma_per_sqrt_rad ** 2 * abs(dth)
    Q = np.diag([q_xy, q_xy, q_th])
    return x_new, F @ P @ F.T + Q  # P = F P F' + Q


def update_position(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """EKF update with a position innovation ``y`` (2,) and noise ``R`` (2, 2); returns (x, P, Mahalanobis^2)."""
    S = H @ P @ H.T + R  # S = H P H' + R
    Si = np.linalg.inv(S)
    K = P @ H.T @ Si  # K = P H' S^-1
    d2 = float(y @ Si @ y)
    x_new = x + K @ y
    x_new[2] = wrap_angle(x_new[2])
    IKH = np.eye(3) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form
    return x_new, 0.5 * (P_new + P_new.T), d2


class PoseEstimator:
    """Dead reckoning + fused-track correction. State: x, P, last odometry, a short (t, x) history."""

    def __init__(self, pose0: np.ndarray, t0_s: float, cfg: PoseConfig | None = None):
        self.cfg = cfg or PoseConfig()
        self.x = np.asarray(pose0, dtype=float).copy()
        self.P = np.diag([self.cfg.init_sigma_m ** 2] * 2 + [self.cfg.init_heading_sigma_rad ** 2])
        self._odo_prev: np.ndarray | None = None
        self._hist: collections.deque[tuple[float, np.ndarray]] = collections.deque()
        self._hist.append((t0_s, self.x.copy()))
        self.distance_since_fix_m = 0.0
        self.t_last_fix_s: float | None = None
        self.corrections = 0
        self.rejected = 0
        self.resets = 0
        self._consecutive_rejects = 0

    def on_odometry(self, t_s: float, odo: np.ndarray) -> None:
        """Feed the drive's odometry pose (3,) at time ``t_s``; predicts with the increment since the last call."""
        odo = np.asarray(odo, dtype=float)
        if self._odo_prev is not None:
            d, dth = odometry_increment(self._odo_prev, odo)
            self.x, self.P = predict(self.x, self.P, d, dth, self.cfg)
            self.distance_since_fix_m += math.hypot(*d)
        self._odo_prev = odo.copy()
        self._hist.append((t_s, self.x.copy()))
        while len(self._hist) > 2 and self._hist[0][0] < t_s - self.cfg.history_s:
            self._hist.popleft()

    def _pose_at(self, t_s: float) -> np.ndarray:
        """Estimated pose at ``t_s`` from the history (nearest sample at or before; oldest if earlier)."""
        best = self._hist[0][1]
        for t, x in self._hist:
            if t <= t_s:
                best = x
            else:
                break
        return best

    def on_fused_position(self, t_s: float, z: np.ndarray, R: np.ndarray) -> bool:
        """Correct with the fused robot position ``z`` (2,) m, covariance ``R`` (2, 2) m^2 at time ``t_s``.

        Returns False (and counts) when the data is not finite, ``R`` is not positive definite, the time is
        older than the history, or the innovation fails the gate.
        """
        z, R = np.asarray(z, dtype=float).reshape(-1), np.asarray(R, dtype=float)
        if z.shape != (2,) or R.shape != (2, 2) or not (np.all(np.isfinite(z)) and np.all(np.isfinite(R))):
            self.rejected += 1
            return False
        R = 0.5 * (R + R.T) * self.cfg.fused_R_inflation
        if np.any(np.linalg.eigvalsh(R) <= 0) or t_s < self._hist[0][0] - 1e-9:
            self.rejected += 1
            return False
        y = z - self._pose_at(t_s)[:2]
        x_new, P_new, d2 = update_position(self.x, self.P, y, R)
        if d2 > self.cfg.gate_chi2:
            self.rejected += 1
            self._consecutive_rejects += 1
            if self._consecutive_rejects < self.cfg.reset_after_rejects:
                return False
            # the estimate is lost (kidnapped, or the odometry drifted out of its covariance): restart on z
            x_new = self.x.copy()
            x_new[:2] = self.x[:2] + y
            P_new = self.P.copy()
            P_new[:2, :2], P_new[:2, 2], P_new[2, :2] = R, 0.0, 0.0
            self.resets += 1
        self._consecutive_rejects = 0
        shift = x_new - self.x
        self.x, self.P = x_new, P_new
        self._hist = collections.deque((t, h + shift) for t, h in self._hist)
        self.distance_since_fix_m = 0.0
        self.t_last_fix_s = t_s
        self.corrections += 1
        return True

    def pose(self) -> np.ndarray:
        """Current pose estimate (3,) [x_m, y_m, heading_rad]."""
        return self.x.copy()

    def position_cov(self) -> np.ndarray:
        """Position covariance (2, 2) m^2 to publish, floored at ``min_sigma_m``."""
        return self.P[:2, :2] + np.eye(2) * self.cfg.min_sigma_m ** 2

    def pose_cov(self) -> np.ndarray:
        """Full pose covariance (3, 3) (the ``sensor_cov`` of measurements taken from the robot)."""
        C = self.P.copy()
        C[:2, :2] = self.position_cov()
        return C
