"""Site plan for the map: walls, boxes and sensors read tolerantly from a scenario or site YAML.

The monitor only draws the plan, so it accepts the shapes a scenario file (``agents/sim/scenarios/*.yaml``)
or a hand-written site YAML is likely to use, and ignores what it does not understand (listed in
``plan["warnings"]``). Output (all metres / radians, site frame)::

    {"name": str,
     "bounds": [xmin, ymin, xmax, ymax],
     "walls": [[x1, y1, x2, y2], ...],                 # segments
     "boxes": [[[x, y], [x, y], ...], ...],            # closed polygons
     "sensors": [{"id", "kind", "x_m", "y_m", "heading_rad", "fov_rad", "range_m"}, ...],
     "home": [x, y] | None, "patrol": [[x, y], ...],
     "warnings": [str, ...]}

Accepted inputs (any nesting under ``site:`` / ``scenario:`` too):

- room: ``room: {width_m, height_m}`` or ``bounds: [xmin, ymin, xmax, ymax]`` -> four outer walls;
- walls: ``[x1, y1, x2, y2]``, ``[[x1, y1], [x2, y2], ...]`` (polyline), ``{from|start|a: [x, y], to|end|b: [x, y]}``
  or ``{points: [[x, y], ...]}``;
- boxes / obstacles: ``{x_m|x, y_m|y, w_m|width_m|size_x_m, h_m|depth_m|height_m|size_y_m, angle_rad|yaw_rad}``
  (centre and size), ``{min: [x, y], max: [x, y]}``, ``{polygon|points: [[x, y], ...]}``, ``{size_m: [w, h]}``;
- sensors / agents / cameras / microphones: ``{id|name|agent, kind|type|role, x_m|x, y_m|y, heading_rad|heading_deg,
  fov_rad|fov_deg, range_m}`` or ``{pose: {x_m, y_m, heading_rad}}`` / ``pose: [x, y, heading]``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

#: The sim helper's scenario files (relative to the repository root).
SCENARIO_GLOB = "agents/sim/scenarios/*.yaml"


#: Sensor kind of a sensor listed in a group without its own ``kind``.
GROUP_KINDS = {"arrays": "acoustic", "microphones": "acoustic", "cameras": "camera"}


def _num(d: dict, *names: str, default: float | None = None) -> float | None:
    for n in names:
        if n in d and d[n] is not None:
            try:
                v = float(d[n])
            except (TypeError, ValueError):
                continue
            if math.isfinite(v):
                return v
    return default


def _pt(p: Any) -> list[float] | None:
    if isinstance(p, dict):
        x, y = _num(p, "x_m", "x"), _num(p, "y_m", "y")
        return None if x is None or y is None else [x, y]
    try:
        x, y = float(p[0]), float(p[1])
    except (TypeError, ValueError, IndexError, KeyError):
        return None
    return [x, y] if math.isfinite(x) and math.isfinite(y) else None


def _wall_segments(w: Any) -> list[list[float]]:
    if isinstance(w, dict):
        for a, b in (("from", "to"), ("start", "end"), ("a", "b"), ("p1", "p2")):
            if a in w and b in w:
                pa, pb = _pt(w[a]), _pt(w[b])
                return [pa + pb] if pa and pb else []
        if "points" in w:
            return _wall_segments(w["points"])
        x1, y1, x2, y2 = (_num(w, k) for k in ("x1", "y1", "x2", "y2"))
        if None not in (x1, y1, x2, y2):
            return [[x1, y1, x2, y2]]
        return []
    if isinstance(w, (list, tuple)):
        if len(w) == 4 and all(isinstance(v, (int, float)) for v in w):
            return [[float(v) for v in w]]
        pts = [_pt(p) for p in w]
        pts = [p for p in pts if p]
        return [pts[i] + pts[i + 1] for i in range(len(pts) - 1)]
    return []


def _box_polygon(b: Any) -> list[list[float]] | None:
    if isinstance(b, (list, tuple)):
        if len(b) == 4 and all(isinstance(v, (int, float)) for v in b):  # [xmin, ymin, xmax, ymax]
            x0, y0, x1, y1 = (float(v) for v in b)
            return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
        pts = [p for p in (_pt(p) for p in b) if p]
        return pts if len(pts) >= 3 else None
    if not isinstance(b, dict):
        return None
    for k in ("polygon", "points", "corners"):
        if k in b:
            return _box_polygon(b[k])
    if "min" in b and "max" in b:
        lo, hi = _pt(b["min"]), _pt(b["max"])
        if lo and hi:
            return [[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]
    c = _pt(b.get("center_m") or b.get("centre_m") or b.get("centre") or b.get("center") or b.get("pos")
            or b.get("position")) or _pt(b)
    w = _num(b, "w_m", "width_m", "size_x_m", "sx_m", "w", "width")
    h = _num(b, "h_m", "depth_m", "length_m", "size_y_m", "sy_m", "height_m", "h", "depth")
    size = b.get("size_m") or b.get("size")
    if (w is None or h is None) and isinstance(size, (list, tuple)) and len(size) >= 2:
        w, h = float(size[0]), float(size[1])
    elif w is None and isinstance(size, (int, float)):
        w = h = float(size)
    if c is None or w is None or h is None:
        return None
    ang = _num(b, "angle_rad", "yaw_rad", "heading_rad", default=None)
    if ang is None:
        deg = _num(b, "angle_deg", "yaw_deg", default=0.0)
        ang = math.radians(deg)
    ca, sa = math.cos(ang), math.sin(ang)
    out = []
    for dx, dy in ((-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)):
        out.append([c[0] + ca * dx - sa * dy, c[1] + sa * dx + ca * dy])
    return out


def _sensor(s: Any, fallback_id: str) -> dict | None:
    if not isinstance(s, dict):
        return None
    pose = s.get("pose") or s.get("sensor") or s.get("position") or s
    if isinstance(pose, dict) and _num(pose, "x_m", "x") is None and isinstance(s.get("model"), dict):
        pose = s["model"]  # sim camera: the pose lives in the camera model
    if isinstance(pose, (list, tuple)):
        pose = {"x_m": pose[0], "y_m": pose[1], "heading_rad": pose[2] if len(pose) > 2 else 0.0}
    if not isinstance(pose, dict):
        return None
    x, y = _num(pose, "x_m", "x"), _num(pose, "y_m", "y")
    if x is None or y is None:
        return None
    h = _num(pose, "heading_rad", "yaw_rad", "theta_rad")
    if h is None:
        h = math.radians(_num(pose, "heading_deg", "yaw_deg", default=0.0))
    fov = _num(s, "fov_rad")
    if fov is None:
        deg = _num(s, "fov_deg")
        fov = math.radians(deg) if deg is not None else 2 * math.pi
    kind = str(s.get("kind") or s.get("type") or s.get("role") or "sensor")
    return {
        "id": str(s.get("id") or s.get("agent_id") or s.get("agent") or s.get("name") or fallback_id),
        "kind": kind,
        "x_m": x,
        "y_m": y,
        "heading_rad": h,
        "fov_rad": min(max(fov, 0.0), 2 * math.pi),
        "range_m": _num(s, "range_m", "max_range_m", default=None),
    }


def _find(doc: dict, *names: str) -> Any:
    for n in names:
        if n in doc:
            return doc[n]
    for nest in ("site", "scenario", "world", "map", "environment"):
        sub = doc.get(nest)
        if isinstance(sub, dict):
            v = _find(sub, *names)
            if v is not None:
                return v
    return None


def parse_site_plan(doc: Any, name: str = "site") -> dict:
    """Site plan dict (see module docstring) from a parsed YAML document; never raises on content."""
    plan: dict[str, Any] = {"name": name, "walls": [], "boxes": [], "sensors": [], "home": None, "patrol": [],
                            "warnings": []}
    if not isinstance(doc, dict):
        plan["warnings"].append("site plan is not a mapping")
        doc = {}
    bounds = None
    b = _find(doc, "bounds", "bounds_m")
    if isinstance(b, (list, tuple)) and len(b) == 4:
        try:
            bounds = [float(v) for v in b]
        except (TypeError, ValueError):
            plan["warnings"].append("bounds: not four numbers")
    room = _find(doc, "room", "area", "size")
    if isinstance(room, dict) and isinstance(room.get("polygon_m") or room.get("polygon"), list):
        poly = [p for p in (_pt(q) for q in (room.get("polygon_m") or room.get("polygon"))) if p]
        if len(poly) >= 3:
            plan["walls"].extend(_wall_segments(poly + [poly[0]]))
            xs_r, ys_r = [p[0] for p in poly], [p[1] for p in poly]
            bounds = [min(xs_r), min(ys_r), max(xs_r), max(ys_r)]
    if bounds is None and isinstance(room, dict):
        w = _num(room, "width_m", "w_m", "x_m", "size_x_m")
        h = _num(room, "height_m", "depth_m", "h_m", "y_m", "size_y_m")
        x0, y0 = _num(room, "x0_m", "origin_x_m", default=0.0), _num(room, "y0_m", "origin_y_m", default=0.0)
        if w and h:
            bounds = [x0, y0, x0 + w, y0 + h]
        b2 = room.get("bounds")
        if bounds is None and isinstance(b2, (list, tuple)) and len(b2) == 4:
            bounds = [float(v) for v in b2]
    if bounds is None and isinstance(room, (list, tuple)) and len(room) == 2:
        bounds = [0.0, 0.0, float(room[0]), float(room[1])]
    for w in _find(doc, "walls") or []:
        segs = _wall_segments(w)
        if not segs:
            plan["warnings"].append(f"walls: entry not understood: {str(w)[:60]}")
        plan["walls"].extend(segs)
    for key in ("boxes", "obstacles", "piles"):
        for bx in _find(doc, key) or []:
            poly = _box_polygon(bx)
            if poly is None:
                plan["warnings"].append(f"{key}: entry not understood: {str(bx)[:60]}")
            else:
                plan["boxes"].append(poly)
    n = 0
    for key in ("sensors", "agents", "cameras", "microphones", "arrays"):
        items = _find(doc, key)
        groups: list[tuple[str, Any]] = []
        if isinstance(items, dict) and all(isinstance(v, list) for v in items.values()):  # {arrays: [...], ...}
            groups = list(items.items())
        elif isinstance(items, dict):  # {id: {...}}
            groups = [(key, [dict(v, id=v.get("id", k)) if isinstance(v, dict) else v for k, v in items.items()])]
        else:
            groups = [(key, items)]
        for group, lst in groups:
            for s in lst or []:
                n += 1
                sen = _sensor(s, f"{group}{n}")
                if sen is not None and sen["kind"] == "sensor":
                    sen["kind"] = GROUP_KINDS.get(group, group)
                if sen is not None and not any(o["id"] == sen["id"] for o in plan["sensors"]):
                    plan["sensors"].append(sen)
    robot = _find(doc, "robot")
    if isinstance(robot, dict):
        plan["home"] = _pt(robot.get("home") or robot.get("start") or robot.get("pose") or robot)
        plan["patrol"] = [p for p in (_pt(q) for q in (robot.get("patrol") or [])) if p]
    home = _find(doc, "home")
    if plan["home"] is None and home is not None:
        plan["home"] = _pt(home)
    xs = [v for s in plan["walls"] for v in (s[0], s[2])] + [p[0] for bx in plan["boxes"] for p in bx]
    ys = [v for s in plan["walls"] for v in (s[1], s[3])] + [p[1] for bx in plan["boxes"] for p in bx]
    xs += [s["x_m"] for s in plan["sensors"]]
    ys += [s["y_m"] for s in plan["sensors"]]
    if bounds is None:
        bounds = [min(xs), min(ys), max(xs), max(ys)] if xs else [0.0, 0.0, 10.0, 10.0]
        if bounds[2] - bounds[0] < 1.0 or bounds[3] - bounds[1] < 1.0:
            bounds = [bounds[0] - 5, bounds[1] - 5, bounds[2] + 5, bounds[3] + 5]
    elif not plan["walls"]:
        x0, y0, x1, y1 = bounds
        plan["walls"] = [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]
    plan["bounds"] = bounds
    return plan


def load_site_plan(path: str | Path | None) -> dict:
    """Site plan from a YAML file; a missing/unreadable file gives an empty plan with a warning."""
    if path is None:
        return parse_site_plan({}, "site")
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        plan = parse_site_plan({}, p.stem)
        plan["warnings"].append(f"{p}: {exc}")
        return plan
    return parse_site_plan(doc, p.stem)
