"""Sensor coverage: could this sensor have detected a target at a given place? (pure functions)

A Measurement declares its sensor's coverage in ``attrs["coverage"]`` (common/PROTOCOL.md "Coverage",
``common.messages.COVERAGE_KINDS``). The tracker counts a scan as a miss of a tentative track only when the
scan's coverage holds the track's predicted position (M-of-N initiation: :mod:`fusion_server.maintenance`).

Parsed forms (``Scan.cover``):

- ``None``: no coverage declared (or a malformed one): the sensor sees the whole site;
- :data:`AUDIBLE`: hears only targets that make a sound, so its silence about a target is never a miss;
- ``Sector(x_m, y_m, heading_rad, range_m, half_fov_rad)``: within ``range_m`` of the sensor position and
  within ``half_fov_rad`` of its heading (``half_fov_rad >= pi``: a disc).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

AUDIBLE = "audible"


class Sector(NamedTuple):
    """A field of view in the site frame: apex (x_m, y_m), axis heading_rad, radius range_m, half-angle."""

    x_m: float
    y_m: float
    heading_rad: float
    range_m: float
    half_fov_rad: float


class BadCoverage(ValueError):
    """A coverage dict that does not follow the protocol (the caller ignores it and counts it)."""


def _positive(d: dict, name: str) -> float:
    v = d.get(name)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadCoverage(f"coverage '{name}' missing or not a number")
    try:
        v = float(v)
    except OverflowError:  # an integer beyond float range
        raise BadCoverage(f"coverage '{name}' out of range") from None
    if math.isnan(v) or v <= 0:
        raise BadCoverage(f"coverage '{name}' must be > 0, got {v}")
    return v


def parse_coverage(attrs: Any, pose: tuple[float, float, float]) -> Sector | str | None:
    """The coverage of a Measurement (its ``attrs``) at the sensor ``pose`` = (x_m, y_m, heading_rad).

    Returns None (no coverage: whole site), :data:`AUDIBLE` or a :class:`Sector`. Raises :class:`BadCoverage`
    for a coverage entry that is present but malformed (not a dict, unknown kind, range/fov not > 0).
    ``range_m`` may be inf (no range limit); ``fov_rad >= 2 pi`` is a disc.
    """
    if not isinstance(attrs, dict):
        return None
    c = attrs.get("coverage")
    if c is None:
        return None
    if not isinstance(c, dict):
        raise BadCoverage(f"coverage is a {type(c).__name__}, not a map")
    kind = c.get("kind")
    if kind == AUDIBLE:
        return AUDIBLE
    if kind != "sector":
        raise BadCoverage(f"coverage kind {kind!r} is not one of 'sector', 'audible'")
    range_m, fov_rad = _positive(c, "range_m"), _positive(c, "fov_rad")
    return Sector(pose[0], pose[1], pose[2], range_m, min(fov_rad, 2.0 * math.pi) / 2.0)


def sector_holds(s: Sector, x_m: float, y_m: float) -> bool:
    """True when the point (x_m, y_m) lies in the sector: distance <= range_m and
    |wrap(atan2(dy, dx) - heading)| <= half_fov_rad (boundaries included)."""
    dx, dy = x_m - s.x_m, y_m - s.y_m
    if dx * dx + dy * dy > s.range_m * s.range_m:
        return False
    if s.half_fov_rad >= math.pi or (dx == 0.0 and dy == 0.0):
        return True
    off = math.atan2(dy, dx) - s.heading_rad
    off = math.atan2(math.sin(off), math.cos(off))  # wrapped to (-pi, pi]
    return abs(off) <= s.half_fov_rad


def could_see(cover: Sector | str | None, x_m: float, y_m: float) -> bool:
    """Could a sensor of this coverage have detected a target at (x_m, y_m)? (its silence is a miss)"""
    if cover is None:
        return True
    if cover == AUDIBLE:
        return False
    return sector_holds(cover, x_m, y_m)
