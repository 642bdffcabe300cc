"""Behaviours in the pure closed loop (simulated drive with slip, pose estimator, fake fused tracks at 10 Hz)."""

import numpy as np
import pytest

from agents.robot.behaviours import BehaviourConfig
from agents.robot.drive import DriveConfig
from agents.robot.planner import Box, PlannerConfig, SiteMap, Wall, obstacle_distance
from agents.robot.simloop import ClosedLoop, Walker

SITE = SiteMap(0, 0, 12, 8, walls=[Wall(6, 0, 6, 4.5, 0.2)], boxes=[Box(9.0, 5.5, 1.2, 1.2, 0.0)])
DRIVE = DriveConfig(max_speed_mps=0.8, max_accel_mps2=0.8, slip_mean=0.02, slip_std=0.02, seed=11)
BEH = BehaviourConfig(max_speed_mps=0.6, brake_accel_mps2=0.6, stale_stop_s=1.0)
PLAN = PlannerConfig()


def test_reaches_standoff_of_walking_intruder_within_derived_bound():
    # the intruder walks back and forth behind the wall at 0.3 m/s; the robot starts on the other side
    walker = Walker(1, [(10.5, 2.0), (10.5, 7.0)], speed_mps=0.3)
    loop = ClosedLoop(SITE, (1.5, 1.5, 0.0), [walker], DRIVE, PLAN, BEH, seed=4)
    loop.run(0.2)
    loop.beh.goto_track(1)
    loop.run(120.0, until=lambda lp: lp.beh.status.state == "done")
    log = loop.log.arrays()
    assert loop.beh.status.state == "done", loop.beh.status
    t_done = log["t"][-1] - 0.2
    # Bound: the route is at most the detour over the wall tip (start -> tip -> farthest intruder point);
    # speed v_eff = min(v_max, a_b (T_stale - 1/rate)) less slip (mean + 3 std); gap closes at >= v_eff - v_walk;
    # plus the time lost accelerating (v/2a) and braking (v/2a_b) and 1 s for the controller's corner slow-downs.
    tip = np.array([6.0, 4.5 + 0.1 + 0.35])
    route = np.hypot(*(tip - (1.5, 1.5))) + np.hypot(*(np.array([10.5, 7.0]) - tip))
    v_eff = min(BEH.max_speed_mps, BEH.brake_accel_mps2 * (BEH.stale_stop_s - 0.1)) * (1 - 0.02 - 3 * 0.02)
    bound = (route - BEH.standoff_m) / (v_eff - walker.speed_mps) + v_eff / (2 * DRIVE.max_accel_mps2) \
        + v_eff / (2 * BEH.brake_accel_mps2) + 1.0
    print(f"reached standoff after {t_done:.2f} s, derived bound {bound:.2f} s")
    assert t_done < bound, (t_done, bound)
    # truth: at the end the robot is at the standoff (within tolerance) from the true person
    d_end = np.hypot(*(log["true"][-1, :2] - log["people"][-1, 0]))
    assert abs(d_end - BEH.standoff_m) < BEH.arrive_tol_m + 0.25
    # never inside an obstacle: true clearance of the footprint centre >= robot radius
    clearance = obstacle_distance(SITE, log["true"][:, 0], log["true"][:, 1])
    assert clearance.min() > PLAN.robot_radius_m, clearance.min()
    # keeps following: 20 s later still about at standoff
    loop.run(20.0)
    d = np.hypot(*(np.asarray(loop.log.true)[-1, :2] - np.asarray(loop.log.people)[-1, 0]))
    assert d < BEH.standoff_m + BEH.resume_hysteresis_m + BEH.arrive_tol_m + 0.3


def test_stale_fused_data_stops_robot_within_configured_time():
    walker = Walker(1, [(10.0, 1.5), (10.0, 6.5)], speed_mps=0.3)
    t_cut = 4.0
    loop = ClosedLoop(SITE, (1.5, 6.5, 0.0), [walker], DRIVE, PLAN, BEH, seed=5, fused_until_s=t_cut)
    loop.run(0.2)
    loop.beh.goto_track(1)
    loop.run(12.0)
    log = loop.log.arrays()
    # last fused data received at t_cut + latency
    t_last_rx = t_cut + 0.05
    moving = log["t"][log["speed"] > 1e-6]
    assert log["speed"][(log["t"] > 2.0) & (log["t"] < t_cut)].max() > 0.3  # it was really driving
    assert moving.max() <= t_last_rx + BEH.stale_stop_s + loop.dt_s + 1e-9
    assert loop.beh.status.state == "failed" and "stale" in loop.beh.status.detail


def test_goto_point_and_patrol_and_home():
    loop = ClosedLoop(SITE, (1.0, 1.0, 0.5), [], DRIVE, PLAN, BEH, seed=6)
    loop.run(0.2)
    loop.beh.goto_point((10.0, 2.0))
    loop.run(60.0, until=lambda lp: lp.beh.status.state != "running")
    assert loop.beh.status.state == "done"
    true = np.asarray(loop.log.true)
    assert np.hypot(*(true[-1, :2] - (10.0, 2.0))) < BEH.arrive_tol_m + 0.1
    assert obstacle_distance(SITE, true[:, 0], true[:, 1]).min() > PLAN.robot_radius_m
    wps = [(10.0, 3.0), (7.5, 7.0), (3.0, 7.0)]
    loop.beh.patrol(wps, loop=False)
    visited = []
    for _ in range(2400):
        loop.step()
        p = loop.log.true[-1][:2]
        for k, w in enumerate(wps):
            if np.hypot(*(p - w)) < 0.35 and k not in visited:
                visited.append(k)
        if loop.beh.status.state != "running":
            break
    assert loop.beh.status.state == "done" and visited == [0, 1, 2]
    loop.beh.home()
    loop.run(60.0, until=lambda lp: lp.beh.status.state != "running")
    assert loop.beh.status.state == "done"
    assert np.hypot(*(np.asarray(loop.log.true)[-1, :2] - (1.0, 1.0))) < 0.3


def test_estop_latches_until_stop():
    loop = ClosedLoop(SITE, (1.0, 1.0, 0.0), [], DRIVE, PLAN, BEH, seed=7)
    loop.run(0.2)
    loop.beh.goto_point((5.0, 6.0))
    loop.run(4.0)
    v0 = loop.log.speed[-1]
    assert v0 > 0.3
    loop.beh.estop()
    t0 = loop.t_s
    loop.run(3.0)
    log = loop.log.arrays()
    assert log["t"][log["speed"] > 1e-6].max() - t0 <= v0 / DRIVE.estop_accel_mps2 + 2 * loop.dt_s
    with pytest.raises(RuntimeError, match="emergency stop"):
        loop.beh.goto_point((2.0, 2.0))
    loop.beh.stop()
    loop.run(0.5)
    assert not loop.beh.estopped and not loop.drive.estopped
    loop.beh.goto_point((2.0, 2.0))
    loop.run(20.0, until=lambda lp: lp.beh.status.state != "running")
    assert loop.beh.status.state == "done"
