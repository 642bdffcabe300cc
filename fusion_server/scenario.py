"""Seeded scenario generator for fusion tests and benchmarks (simulator ground truth).

Walkers move in a rectangular site at about 1.3 m/s with smooth random turns, reflected at the walls
(they steer back toward the centre when within 3 m of a wall).
Sensors scan at their own rates with their own noise, detection probability and clutter; each scan is one
``Measurement``. Delivery: a base latency per sensor plus, for a fraction of scans, an extra delay
uniform in [0, max_extra_delay_s] so they arrive after newer scans (out of order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.messages import Detection, GroundTruth, Measurement, Pose2D, TruthObject


@dataclass
class SensorSpec:
    """One simulated sensor. ``kind`` "position" (site frame, isotropic ``sigma``) or "bearing" (``sigma``
    in rad, sensor frame)."""

    agent: str
    kind: str = "position"
    rate_hz: float = 10.0
    sigma: float = 0.3
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pd: float = 0.95
    clutter_per_scan: float = 0.0
    latency_s: float = 0.02


@dataclass
class Scenario:
    """Measurements in arrival order (with their arrival times), ground truth at ``truth_rate_hz`` and the
    truth id of every detection (None = clutter), keyed by (agent, seq, detection index)."""

    measurements: list[Measurement]
    arrival_s: list[float]
    truth: list[GroundTruth]
    det_truth: dict = field(default_factory=dict)
    sensors: list[SensorSpec] = field(default_factory=list)
    site_m: tuple[float, float] = (20.0, 20.0)


def default_sensors() -> list[SensorSpec]:
    """Three position sensors of different rates and noise: a 10 Hz camera (0.35 m), a 5 Hz camera (0.25 m)
    and a 3 Hz acoustic array (0.5 m), each with ~1 clutter detection per scan."""
    return [
        SensorSpec("cam1", "position", 10.0, 0.35, (0.0, 0.0, 0.0), 0.95, 1.0),
        SensorSpec("cam2", "position", 5.0, 0.25, (20.0, 0.0, math.pi / 2), 0.9, 1.0),
        SensorSpec("mic1", "position", 3.0, 0.5, (10.0, 20.0, -math.pi / 2), 0.85, 1.0),
    ]


def walk_paths(
    n_targets: int, duration_s: float, rng: np.random.Generator, site_m=(20.0, 20.0), dt_s: float = 0.01,
    speed_mps: float = 1.3, turn_rate_std: float = 0.6, margin_m: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Fine-grid paths. Returns (t (K,), pos (n, K, 2)); motion is piecewise linear between grid points."""
    K = int(round(duration_s / dt_s)) + 1
    t = np.arange(K) * dt_s
    pos = np.zeros((n_targets, K, 2))
    lo, hi = np.array([margin_m, margin_m]), np.array(site_m) - margin_m
    centre = 0.5 * (lo + hi)
    for i in range(n_targets):
        p = lo + rng.random(2) * (hi - lo)
        h = rng.uniform(-math.pi, math.pi)
        for k in range(K):
            pos[i, k] = p
            h += rng.normal(0.0, turn_rate_std * math.sqrt(dt_s))
            if np.any(p < lo + 3.0) or np.any(p > hi - 3.0):  # steer smoothly back toward the centre
                to_c = math.atan2(centre[1] - p[1], centre[0] - p[0])
                h += 0.8 * dt_s * math.atan2(math.sin(to_c - h), math.cos(to_c - h))
            p = np.clip(p + speed_mps * dt_s * np.array([math.cos(h), math.sin(h)]), lo, hi)
    return t, pos


def cv_paths(
    n_targets: int, duration_s: float, rng: np.random.Generator, q_m2ps3: float, speed_sigma_mps: float,
    site_m=(20.0, 20.0), dt_s: float = 0.005,
) -> tuple[np.ndarray, np.ndarray]:
    """Fine-grid paths drawn from the tracker's own motion model: constant velocity with *continuous*
    white-noise acceleration of PSD ``q_m2ps3`` (m^2/s^3) per axis, sampled exactly on the grid
    (x_{k+1} = F x_k + w_k, w_k ~ N(0, Q(dt)), 002 Sec. 5 motion model); start uniform in the site, start
    velocity N(0, speed_sigma_mps^2) per axis (the tracker's initiation prior). No walls: targets may leave
    the site. Returns (t (K,), pos (n, K, 2)); between grid points the piecewise-linear interpolation is off
    by ~sqrt(q) dt^1.5 (< 1e-3 m at dt = 5 ms), negligible against sensor noise."""
    from fusion_server.motion import cv_Q

    K = int(round(duration_s / dt_s)) + 1
    t = np.arange(K) * dt_s
    Q1 = cv_Q(dt_s, q_m2ps3)[np.ix_([0, 2], [0, 2])]  # one axis: (position, velocity)
    L = np.linalg.cholesky(Q1)
    w = rng.standard_normal((n_targets, K - 1, 2, 2)) @ L.T  # (n, K-1, axis, [pos, vel])
    p0 = rng.random((n_targets, 2)) * np.array(site_m)
    v0 = rng.normal(0.0, speed_sigma_mps, (n_targets, 2))
    v = np.concatenate([v0[:, None], v0[:, None] + np.cumsum(w[..., 1], axis=1)], axis=1)  # (n, K, 2)
    dp = dt_s * v[:, :-1] + w[..., 0]  # p_{k+1} = p_k + dt v_k + w_pos
    pos = np.concatenate([p0[:, None], p0[:, None] + np.cumsum(dp, axis=1)], axis=1)
    return t, pos


def _interp(t_grid: np.ndarray, pos: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Position (n, 2) and velocity (n, 2) at time t of piecewise-linear paths."""
    dt = t_grid[1] - t_grid[0]
    k = min(int(t / dt), len(t_grid) - 2)
    f = (t - t_grid[k]) / dt
    p = pos[:, k] + f * (pos[:, k + 1] - pos[:, k])
    return p, (pos[:, k + 1] - pos[:, k]) / dt


def generate(
    n_targets: int = 10, duration_s: float = 30.0, sensors: list[SensorSpec] | None = None, seed: int = 0,
    late_fraction: float = 0.4, max_extra_delay_s: float = 1.0, t0: float = 1_700_000_000.0,
    truth_rate_hz: float = 10.0, site_m=(20.0, 20.0), paths: tuple[np.ndarray, np.ndarray] | None = None,
) -> Scenario:
    """Generate a seeded scenario. ``paths`` (t, pos) overrides the random walkers (e.g. crossing)."""
    rng = np.random.default_rng(seed)
    sensors = sensors if sensors is not None else default_sensors()
    t_grid, pos = paths if paths is not None else walk_paths(n_targets, duration_s, rng, site_m)
    n_targets = pos.shape[0]
    duration_s = min(duration_s, float(t_grid[-1]))
    meas, arrival, det_truth = [], [], {}
    for s in sensors:
        phase = rng.uniform(0.0, 1.0 / s.rate_hz)
        n_scans = int((duration_s - phase) * s.rate_hz)
        for seq in range(n_scans):
            ts = phase + seq / s.rate_hz
            p, _ = _interp(t_grid, pos, ts)
            dets, ids = [], []
            for i in range(n_targets):
                if rng.random() > s.pd:
                    continue
                dets.append(_detect(s, p[i], rng))
                ids.append(i)
            for _ in range(rng.poisson(s.clutter_per_scan)):
                c = rng.random(2) * np.array(site_m)
                dets.append(_detect(s, c, rng))
                ids.append(None)
            order = rng.permutation(len(dets))
            dets = [dets[j] for j in order]
            for j, o in enumerate(order):
                det_truth[(s.agent, seq, j)] = ids[o]
            m = Measurement(agent=s.agent, seq=seq, t=t0 + ts, sensor=Pose2D(*s.pose), detections=dets)
            delay = s.latency_s + (rng.uniform(0.0, max_extra_delay_s) if rng.random() < late_fraction else 0.0)
            meas.append(m)
            arrival.append(t0 + ts + delay)
    order = sorted(range(len(meas)), key=lambda j: (arrival[j], meas[j].agent, meas[j].seq))
    truth = []
    for k in range(int(duration_s * truth_rate_hz) + 1):
        tt = k / truth_rate_hz
        p, v = _interp(t_grid, pos, tt)
        objs = [TruthObject(f"p{i}", "person", float(p[i, 0]), float(p[i, 1]), float(v[i, 0]), float(v[i, 1]))
                for i in range(n_targets)]
        truth.append(GroundTruth(t=t0 + tt, objects=objs, source="scenario"))
    return Scenario([meas[j] for j in order], [arrival[j] for j in order], truth, det_truth, sensors, site_m)


def _detect(s: SensorSpec, p: np.ndarray, rng: np.random.Generator) -> Detection:
    if s.kind == "position":
        return Detection("position", p + rng.normal(0.0, s.sigma, 2), np.eye(2) * s.sigma**2)
    if s.kind == "bearing":
        a = math.atan2(p[1] - s.pose[1], p[0] - s.pose[0]) - s.pose[2] + rng.normal(0.0, s.sigma)
        a = math.atan2(math.sin(a), math.cos(a))
        return Detection("bearing", np.array([a]), np.array([[s.sigma**2]]))
    raise ValueError(f"unknown sensor kind {s.kind!r}")


def crossing_paths(duration_s: float = 12.0, dt_s: float = 0.01, speed_mps: float = 1.3,
                   site_m=(20.0, 20.0)) -> tuple[np.ndarray, np.ndarray]:
    """Two walkers on straight lines crossing at the site centre at half time (X shape, 90 deg)."""
    K = int(round(duration_s / dt_s)) + 1
    t = np.arange(K) * dt_s
    c = np.array(site_m) / 2
    tc = duration_s / 2
    d1 = np.array([1.0, 1.0]) / math.sqrt(2)
    d2 = np.array([1.0, -1.0]) / math.sqrt(2)
    pos = np.stack([c + np.outer(t - tc, d1) * speed_mps, c + np.outer(t - tc, d2) * speed_mps])
    return t, pos
