"""Microphone array geometry, pose and channel map (002 section 4.1, Fig. 6; any array, issue 21).

The paper's array: 32 microphones equally spaced on a circle of 30 cm diameter. Microphone k
(0-based) sits at angle ``2*pi*k/n_mics`` counter-clockwise from the sensor x axis, so the
numbering runs CCW around the circle as in 002 Fig. 6.

Other arrays (issue 21): any number of microphones (2..256, odd included), by ``layout``:
- ``circular`` (default): ``n_mics`` on the circle (``first_mic_angle_rad`` gives mic 0's angle), or
  ``n_mics - 1`` on it plus one capsule at the centre (``center_mic: true``, the last microphone);
- ``linear``: ``n_mics`` along the sensor x axis, ``spacing_m`` apart, centred on the origin, mic 0 at
  the most negative x. A linear array cannot tell front from back (localize.py states the convention);
- ``irregular``: ``positions_m`` required.
``positions_m`` (2-D ``[x, y]`` or 3-D ``[x, y, z]`` in the sensor frame, z up from ``height_m``)
always overrides the layout's computed positions. Sample configs of real arrays: deploy/arrays/.

Frames:
- sensor frame: origin at the array centre, x along the sensor heading, CCW angles;
- site frame: ``p_site = Rot(heading_rad) @ p_sensor + (x_m, y_m)``.

``ArrayConfig`` is the validated description shared by the agent (config file), the simulator
(``dps sim render`` writes one next to the WAV) and the offline ``dps acoustic locate``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

SOUND_SPEED_MPS = 343.0


class ArrayConfig(BaseModel):
    """A microphone array: geometry (sensor frame), pose (site frame), channels, sample rate."""

    model_config = ConfigDict(extra="forbid")

    array_id: str = Field("array0", min_length=1, description="name of this array")
    n_mics: int = Field(32, ge=2, le=256, description="number of microphones (a centre capsule included)")
    layout: Literal["circular", "linear", "irregular"] = Field(
        "circular", description="circular (uniform circle, optional centre capsule), linear (along the "
        "sensor x axis) or irregular (positions_m)")
    diameter_m: float = Field(0.30, gt=0.0, le=5.0, description="circle diameter (m), layout circular")
    center_mic: bool = Field(False, description="layout circular: the last microphone sits at the centre, "
                             "the other n_mics - 1 on the circle")
    first_mic_angle_rad: float = Field(0.0, ge=-7.0, le=7.0, description="layout circular: angle of mic 0 "
                                       "on the circle, CCW from the sensor x axis (rad)")
    spacing_m: float = Field(0.05, gt=0.0, le=5.0, description="layout linear: distance between neighbours (m)")
    positions_m: list[tuple[float, float] | tuple[float, float, float]] | None = Field(
        None,
        description="explicit mic (x_m, y_m) or (x_m, y_m, z_m) in the sensor frame (z up from height_m); "
        "overrides the layout; default: uniform circle, mic k at angle 2*pi*k/n_mics CCW",
    )
    position_tolerance_m: float = Field(0.0005, ge=0.0, le=0.1, description="how well the capsule "
                                        "positions are known (m): with the aperture it sets the bearing std "
                                        "floor of the fixes (localize.py)")
    channel_map: list[int] | None = Field(
        None,
        description="channel_map[k] = input channel carrying microphone k; default identity",
    )
    n_channels: int | None = Field(
        None, ge=1, le=512, description="channels in the input stream; default n_mics"
    )
    sample_rate_hz: int = Field(16000, ge=4000, le=192000, description="sample rate (Hz)")
    sound_speed_mps: float = Field(SOUND_SPEED_MPS, gt=300.0, lt=360.0, description="c (m/s)")
    x_m: float = Field(0.0, description="array centre x in the site frame (m)")
    y_m: float = Field(0.0, description="array centre y in the site frame (m)")
    height_m: float = Field(1.2, ge=0.0, le=10.0, description="array height above floor (m)")
    heading_rad: float = Field(0.0, ge=-7.0, le=7.0, description="sensor x axis in the site frame (rad)")

    @model_validator(mode="after")
    def _check(self) -> "ArrayConfig":
        if self.positions_m is not None and len(self.positions_m) != self.n_mics:
            raise ValueError(
                f"positions_m: {len(self.positions_m)} positions given for n_mics={self.n_mics}"
            )
        if self.layout == "irregular" and self.positions_m is None:
            raise ValueError("positions_m: layout 'irregular' needs the microphone positions")
        if self.layout == "circular" and self.center_mic and self.positions_m is None and self.n_mics < 3:
            raise ValueError(f"n_mics: a circle with a centre capsule needs at least 3 (got {self.n_mics})")
        if self.positions_m is not None:
            p = np.array([tuple(q) + (0.0,) * (3 - len(q)) for q in self.positions_m], dtype=np.float64)
            if not np.all(np.isfinite(p)):
                raise ValueError("positions_m: non-finite coordinate")
            if np.abs(p).max() > 50.0:
                raise ValueError("positions_m: a microphone more than 50 m from the array origin")
            if np.linalg.norm(p[:, None] - p[None, :], axis=-1).max() < 1e-3:
                raise ValueError("positions_m: the microphones span less than 1 mm (no aperture)")
        n_ch = self.channels
        if self.channel_map is not None:
            if len(self.channel_map) != self.n_mics:
                raise ValueError(
                    f"channel_map: {len(self.channel_map)} entries for n_mics={self.n_mics}"
                )
            if len(set(self.channel_map)) != self.n_mics:
                raise ValueError("channel_map: entries must be distinct")
            bad = [c for c in self.channel_map if not 0 <= c < n_ch]
            if bad:
                raise ValueError(f"channel_map: channels {bad} outside 0..{n_ch - 1}")
        elif n_ch < self.n_mics:
            raise ValueError(f"n_channels: {n_ch} < n_mics={self.n_mics} without a channel_map")
        return self

    @property
    def channels(self) -> int:
        """Number of channels expected in the input stream."""
        return self.n_channels if self.n_channels is not None else self.n_mics

    @property
    def radius_m(self) -> float:
        return 0.5 * self.diameter_m


def circular_positions(n_mics: int, radius_m: float) -> np.ndarray:
    """Uniform circular array, mic k at angle 2*pi*k/n_mics CCW. Returns (n_mics, 2) metres."""
    phi = 2.0 * np.pi * np.arange(n_mics) / n_mics
    return radius_m * np.stack([np.cos(phi), np.sin(phi)], axis=1)


def mic_positions_sensor_3d(cfg: ArrayConfig) -> np.ndarray:
    """Microphone positions in the sensor frame, (n_mics, 3) metres (z up from the array's height_m)."""
    if cfg.positions_m is not None:
        return np.array([tuple(q) + (0.0,) * (3 - len(q)) for q in cfg.positions_m], dtype=np.float64)
    if cfg.layout == "linear":
        x = (np.arange(cfg.n_mics) - 0.5 * (cfg.n_mics - 1)) * cfg.spacing_m
        return np.c_[x, np.zeros((cfg.n_mics, 2))]
    n_ring = cfg.n_mics - 1 if cfg.center_mic else cfg.n_mics
    ring = circular_positions(n_ring, cfg.radius_m)
    if cfg.first_mic_angle_rad:
        ring = ring @ rotation(cfg.first_mic_angle_rad).T
    if cfg.center_mic:
        ring = np.r_[ring, np.zeros((1, 2))]
    return np.c_[ring, np.zeros(cfg.n_mics)]


def mic_positions_sensor(cfg: ArrayConfig) -> np.ndarray:
    """Microphone positions in the sensor frame, horizontal (n_mics, 2) metres."""
    if cfg.positions_m is None and cfg.layout == "circular" and not cfg.center_mic and not cfg.first_mic_angle_rad:
        return circular_positions(cfg.n_mics, cfg.radius_m)  # the paper's ring, bit for bit
    return mic_positions_sensor_3d(cfg)[:, :2]


def mic_positions_local(cfg: ArrayConfig) -> np.ndarray:
    """What the localization uses: (n_mics, 2) for a planar array, (n_mics, 3) when any capsule sits off
    the array plane (the third column its height above height_m)."""
    p3 = mic_positions_sensor_3d(cfg)
    if np.any(p3[:, 2] != 0.0):
        return p3
    return mic_positions_sensor(cfg)


def aperture_m(cfg: ArrayConfig) -> float:
    """Largest distance between two microphones (m); the paper's ring: its diameter."""
    if cfg.positions_m is None and cfg.layout == "circular" and not cfg.center_mic:
        return cfg.diameter_m if cfg.n_mics % 2 == 0 else float(cfg.diameter_m * np.sin(
            np.pi * (cfg.n_mics // 2) / cfg.n_mics))
    p = mic_positions_sensor_3d(cfg)
    return float(np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1).max())


def linear_axis_rad(cfg: ArrayConfig, tol_m: float = 1e-3) -> float | None:
    """Angle (sensor frame, rad) of the line through all microphones, oriented from mic 0 toward the
    farthest one, when the horizontal positions are collinear within ``tol_m``; else None."""
    p = mic_positions_sensor(cfg)
    q = p - p.mean(axis=0)
    _, s, vt = np.linalg.svd(q, full_matrices=False)
    if s.shape[0] > 1 and s[1] / np.sqrt(len(p)) > tol_m:
        return None
    d = vt[0]
    far = p[int(np.argmax(np.linalg.norm(p - p[0], axis=1)))] - p[0]
    if d @ far < 0:
        d = -d
    return float(np.arctan2(d[1], d[0]))


def rotation(heading_rad: float) -> np.ndarray:
    """2x2 rotation matrix Rot(heading)."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    return np.array([[c, -s], [s, c]])


def sensor_to_site(p_sensor: np.ndarray, cfg: ArrayConfig) -> np.ndarray:
    """Points (..., 2) sensor frame -> site frame (metres)."""
    return np.asarray(p_sensor) @ rotation(cfg.heading_rad).T + np.array([cfg.x_m, cfg.y_m])


def site_to_sensor(p_site: np.ndarray, cfg: ArrayConfig) -> np.ndarray:
    """Points (..., 2) site frame -> sensor frame (metres)."""
    return (np.asarray(p_site) - np.array([cfg.x_m, cfg.y_m])) @ rotation(cfg.heading_rad)


def mic_positions_site(cfg: ArrayConfig) -> np.ndarray:
    """Microphone positions in the site frame, (n_mics, 2) metres."""
    return sensor_to_site(mic_positions_sensor(cfg), cfg)


def mic_angles_rad(cfg: ArrayConfig) -> np.ndarray:
    """Angle of each microphone around the array centre, sensor frame, (n_mics,) rad."""
    p = mic_positions_sensor(cfg)
    return np.arctan2(p[:, 1], p[:, 0])


def apply_channel_map(block: np.ndarray, cfg: ArrayConfig) -> np.ndarray:
    """Input block (n_channels, n) -> microphone-ordered block (n_mics, n)."""
    if block.shape[0] != cfg.channels:
        raise ValueError(
            f"block has {block.shape[0]} channels, array {cfg.array_id!r} expects {cfg.channels}"
        )
    if cfg.channel_map is None:
        return block[: cfg.n_mics]
    return block[np.asarray(cfg.channel_map)]


def max_delay_s(cfg: ArrayConfig) -> float:
    """Largest physically possible inter-microphone delay: aperture / c (s)."""
    p = mic_positions_sensor_3d(cfg)
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    return float(d.max() / cfg.sound_speed_mps)


def load_array_yaml(path: str | Path) -> ArrayConfig:
    """Read an ArrayConfig from YAML (top level mapping, or under key ``array``)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f"{path}: cannot read array file ({exc})") from exc
    if isinstance(data, dict) and "array" in data and isinstance(data["array"], dict):
        data = data["array"]
    if not isinstance(data, dict):
        raise ValueError(f"{path}: array file must be a YAML mapping")
    try:
        return ArrayConfig.model_validate(data)
    except Exception as exc:
        raise ValueError(f"{path}: invalid array config: {exc}") from exc


def save_array_yaml(cfg: ArrayConfig, path: str | Path) -> None:
    """Write an ArrayConfig as YAML (round-trips through load_array_yaml)."""
    data = cfg.model_dump(exclude_none=True)
    if "positions_m" in data:
        data["positions_m"] = [list(map(float, p)) for p in data["positions_m"]]
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False))
