"""Kinematics of the three-omni-wheel base against geometry, and the simulated drive's limits and slip."""

import math

import numpy as np
import pytest

from agents.robot.drive import (DriveConfig, SimHolonomicDrive, body_to_wheels, integrate_pose, wheel_matrix,
                                wheels_to_body)


def test_wheel_body_round_trip():
    rng = np.random.default_rng(1)
    J = wheel_matrix(0.04, 0.2)
    for _ in range(50):
        v = rng.normal(size=3)
        assert np.allclose(wheels_to_body(J, body_to_wheels(J, v)), v, atol=1e-12)


def test_wheel_speeds_match_contact_point_geometry():
    """Independent truth: wheel rim speed = velocity of the contact point projected on the rolling direction."""
    r, L = 0.05, 0.18
    J = wheel_matrix(r, L)
    vx, vy, om = 0.3, -0.2, 0.7
    w = body_to_wheels(J, [vx, vy, om])
    for i, a in enumerate(np.deg2rad([0, 120, 240])):
        p = np.array([L * math.cos(a), L * math.sin(a)])          # contact point
        v_contact = np.array([vx, vy]) + om * np.array([-p[1], p[0]])  # v + omega x p
        roll = np.array([-math.sin(a), math.cos(a)])
        assert w[i] * r == pytest.approx(v_contact @ roll, abs=1e-12)
    # pure rotation: all wheels equal; pure translation: wheel speeds sum to zero
    assert np.allclose(body_to_wheels(J, [0, 0, 1.0]), L / r)
    assert abs(body_to_wheels(J, [0.4, 0.1, 0]).sum()) < 1e-12


def test_integrate_pose_closed_form_matches_fine_euler():
    pose, v, dt = np.array([1.0, 2.0, 0.3]), np.array([0.5, 0.2, 0.9]), 1.3
    p = pose.copy()
    n = 20000
    for _ in range(n):
        c, s = math.cos(p[2]), math.sin(p[2])
        p = p + np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]) * dt / n
    assert np.allclose(integrate_pose(pose, v, dt), p, atol=1e-4)


def test_limits_and_slip_drift():
    cfg = DriveConfig(max_speed_mps=0.5, max_accel_mps2=0.5, slip_mean=0.03, slip_std=0.02, seed=3)
    d = SimHolonomicDrive(cfg)
    d.command_velocity(2.0, 0.0, 0.0)
    dt = 0.05
    speeds = []
    for _ in range(200):
        prev = d.velocity()
        d.step(dt)
        speeds.append(np.hypot(*d.velocity()[:2]))
        assert np.hypot(*(d.velocity()[:2] - prev[:2])) <= cfg.max_accel_mps2 * dt + 1e-12
    assert max(speeds) == pytest.approx(0.5, abs=1e-9)
    odo, true = d.odometry(), d.true_pose()
    # 10 s: odometry ~ 4.75 m (1 s ramp); truth about 3 % shorter because the wheels slip
    assert odo[0] == pytest.approx(0.25 + 0.5 * 9.0, abs=0.02)  # discrete ramp adds dt*a*dt/2 = 0.0125
    assert 0.01 < (odo[0] - true[0]) / odo[0] < 0.06
    with pytest.raises(ValueError, match="vx_mps"):
        d.command_velocity(float("nan"), 0, 0)


def test_estop_brakes_at_emergency_deceleration():
    cfg = DriveConfig(slip_std=0.0, slip_mean=0.0)
    d = SimHolonomicDrive(cfg)
    d.command_velocity(0.8, 0, 0)
    for _ in range(40):
        d.step(0.05)
    d.emergency_stop()
    d.command_velocity(0.8, 0, 0)  # ignored while latched
    n = 0
    while np.hypot(*d.velocity()[:2]) > 0:
        d.step(0.05)
        n += 1
    assert n * 0.05 <= 0.8 / cfg.estop_accel_mps2 + 0.05 + 1e-9
