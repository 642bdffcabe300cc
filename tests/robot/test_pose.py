"""Pose estimator: corrected dead reckoning vs ground truth, covariance growth, gating, against filterpy."""

import math

import numpy as np
import pytest

from agents.robot.drive import DriveConfig
from agents.robot.planner import SiteMap
from agents.robot.pose import PoseConfig, PoseEstimator, update_position
from agents.robot.simloop import ClosedLoop

OPEN = SiteMap(0, 0, 20, 20)


def _square_patrol(use_estimator, seed=2):
    drive = DriveConfig(slip_mean=0.04, slip_std=0.03, seed=seed)
    loop = ClosedLoop(OPEN, (3.0, 3.0, 0.0), [], drive, use_estimator=use_estimator, seed=seed, fused_noise_m=0.05)
    loop.run(0.2)
    loop.beh.patrol([(15, 3), (15, 15), (3, 15), (3, 3)], loop=True)
    loop.run(120.0)
    log = loop.log.arrays()
    return loop, log


def test_correction_bounds_error_while_odometry_drifts():
    loop, log = _square_patrol(True)
    err_est = np.hypot(*(log["est"][:, :2] - log["true"][:, :2]).T)
    err_odo = np.hypot(*(log["odo"][:, :2] - log["true"][:, :2]).T)
    assert err_odo[-1] > 1.0          # 4 % slip over ~60 m: the raw odometry is metres off
    assert err_est.max() < 0.2        # corrected at 10 Hz with 5 cm fused noise
    assert loop.pose.corrections > 1000 and loop.pose.rejected < 20


def test_covariance_grows_with_distance_without_correction():
    est = PoseEstimator(np.zeros(3), 0.0, PoseConfig())
    traces, t = [], 0.0
    for k in range(1, 101):
        t += 0.1
        est.on_odometry(t, np.array([0.05 * k, 0.0, 0.0]))
        traces.append(np.trace(est.position_cov()))
    assert np.all(np.diff(traces) > 0)
    assert est.distance_since_fix_m == pytest.approx(4.95, abs=1e-9)
    assert est.on_fused_position(t, np.array([4.96, 0.02]), np.eye(2) * 0.01)
    assert np.trace(est.position_cov()) < traces[-1] and est.distance_since_fix_m == 0.0


def test_update_matches_filterpy():
    from filterpy.kalman import KalmanFilter
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    P = A @ A.T + np.eye(3) * 0.1
    x = rng.normal(size=3)
    z = rng.normal(size=2)
    R = np.array([[0.2, 0.05], [0.05, 0.1]])
    kf = KalmanFilter(dim_x=3, dim_z=2)
    kf.x, kf.P, kf.H, kf.R = x.copy(), P.copy(), np.array([[1.0, 0, 0], [0, 1.0, 0]]), R
    kf.update(z)
    xn, Pn, _ = update_position(x, P, z - x[:2], R)
    xn_ref = kf.x.copy()
    assert np.allclose(xn[:2], xn_ref[:2], atol=1e-12)
    assert math.remainder(xn[2] - xn_ref[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(Pn, kf.P, atol=1e-12)


def test_bad_and_outlier_corrections_rejected_then_reset():
    est = PoseEstimator(np.zeros(3), 0.0, PoseConfig(reset_after_rejects=3))
    est.on_odometry(0.0, np.zeros(3))
    assert not est.on_fused_position(0.0, np.array([np.nan, 0.0]), np.eye(2))
    assert not est.on_fused_position(0.0, np.array([0.0, 0.0]), -np.eye(2))
    assert not est.on_fused_position(0.0, np.array([5.0, 5.0]), np.eye(2) * 0.01)
    assert not est.on_fused_position(0.0, np.array([5.0, 5.0]), np.eye(2) * 0.01)
    assert est.on_fused_position(0.0, np.array([5.0, 5.0]), np.eye(2) * 0.01)  # third in a row: re-initialise
    assert np.allclose(est.pose()[:2], (5.0, 5.0)) and est.resets == 1
