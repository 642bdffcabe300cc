"""Ray casting against the simulated site: floor, ceiling, walls, boxes and bodies (vertical cylinders).

Pure functions on arrays. A ray is ``X(t) = C + t D`` with ``C`` (3,) the viewpoint in the site frame (m)
and ``D`` (N, 3) unit directions; every function returns the distance ``t`` (N,) in metres to the first
hit (``inf`` where there is none) plus what was hit. Used by :mod:`agents.sim.camera_render`.
"""

from __future__ import annotations

import numpy as np

EPS = 1e-6


def ray_plane_z(C: np.ndarray, D: np.ndarray, z_m: float) -> np.ndarray:
    """Distance to the horizontal plane ``z = z_m`` (forward hits only), (N,)."""
    dz = D[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z_m - C[2]) / dz
    return np.where((np.abs(dz) > EPS) & (t > EPS), t, np.inf)


def ray_walls(C: np.ndarray, D: np.ndarray, polygon_m: np.ndarray, wall_height_m: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """First hit on the vertical walls standing on the polygon's edges (0 <= z <= wall_height_m).

    polygon_m: (K, 2). Returns t (N,) and the wall (edge) index (N,) int (-1 = none).
    Edge k runs from vertex k to vertex k+1 (cyclic). Solves ``C_xy + t D_xy = A + s (B - A)``.
    """
    P = np.asarray(polygon_m, dtype=np.float64)
    n = D.shape[0]
    t_best = np.full(n, np.inf)
    idx = np.full(n, -1, dtype=np.int32)
    dx, dy = D[:, 0], D[:, 1]
    for k in range(len(P)):
        A, B = P[k], P[(k + 1) % len(P)]
        e = B - A
        den = dx * (-e[1]) - dy * (-e[0])  # det([D_xy, -e])
        w = A - C[:2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[0] * (-e[1]) - w[1] * (-e[0])) / den
            s = (dx * w[1] - dy * w[0]) / den
        z = C[2] + t * D[:, 2]
        hit = (np.abs(den) > EPS) & (t > EPS) & (s >= 0) & (s <= 1) & (z >= 0) & (z <= wall_height_m)
        better = hit & (t < t_best)
        t_best = np.where(better, t, t_best)
        idx[better] = k
    return t_best, idx


def ray_box(C: np.ndarray, D: np.ndarray, cx_m: float, cy_m: float, yaw_rad: float,
            size_m: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """First hit on a box standing on the floor (slab method in the box frame).

    size_m = (length along yaw, width, height). Returns t (N,) and the hit face (N,) int8:
    0/1 = -x/+x, 2/3 = -y/+y (box frame), 4 = top, 5 = bottom; -1 = no hit.
    """
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    ox, oy = C[0] - cx_m, C[1] - cy_m
    o = np.array([c * ox + s * oy, -s * ox + c * oy, C[2]])
    d = np.stack([c * D[:, 0] + s * D[:, 1], -s * D[:, 0] + c * D[:, 1], D[:, 2]], axis=1)
    lo = np.array([-size_m[0] / 2, -size_m[1] / 2, 0.0])
    hi = np.array([size_m[0] / 2, size_m[1] / 2, size_m[2]])
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(d) > 1e-12, d, 1e-12)
    t1 = (lo - o) * inv
    t2 = (hi - o) * inv
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    t_enter = tmin.max(axis=1)
    axis = tmin.argmax(axis=1)
    t_exit = tmax.min(axis=1)
    hit = (t_enter <= t_exit) & (t_enter > EPS)
    # face: which slab we entered through, and on which side (the ray moves against the face normal)
    face = (2 * axis + (d[np.arange(len(d)), axis] < 0)).astype(np.int8)
    face = np.where(axis == 2, np.where(d[:, 2] < 0, 4, 5), face).astype(np.int8)
    return np.where(hit, t_enter, np.inf), np.where(hit, face, -1).astype(np.int8)


def box_face_normals(yaw_rad: float) -> np.ndarray:
    """Site-frame outward normals of the faces numbered as in :func:`ray_box`, (6, 3)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    ex, ey = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    return np.array([-ex, ex, -ey, ey, [0, 0, 1.0], [0, 0, -1.0]])


def ray_cylinder(C: np.ndarray, D: np.ndarray, cx_m: float, cy_m: float, z0_m: float, z1_m: float,
                 radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """First hit on a closed vertical cylinder (side and both caps).

    Returns t (N,) and the outward normal at the hit (N, 3) (zeros where there is no hit).
    """
    ox, oy = C[0] - cx_m, C[1] - cy_m
    dx, dy, dz = D[:, 0], D[:, 1], D[:, 2]
    a = dx * dx + dy * dy
    b = 2.0 * (ox * dx + oy * dy)
    cc = ox * ox + oy * oy - radius_m * radius_m
    disc = b * b - 4.0 * a * cc
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        t_side = (-b - sq) / (2.0 * a)
    z = C[2] + t_side * dz
    side_ok = (disc > 0) & (a > EPS) & (t_side > EPS) & (z >= z0_m) & (z <= z1_m)
    t_side = np.where(side_ok, t_side, np.inf)
    t = t_side
    normal = np.zeros((D.shape[0], 3))
    hx, hy = ox + t_side * dx, oy + t_side * dy
    normal[side_ok, 0] = hx[side_ok] / radius_m
    normal[side_ok, 1] = hy[side_ok] / radius_m
    for zc, nz in ((z1_m, 1.0), (z0_m, -1.0)):
        tc = ray_plane_z(C, D, zc)
        px, py = ox + tc * dx, oy + tc * dy
        with np.errstate(invalid="ignore"):
            cap_ok = np.isfinite(tc) & (px * px + py * py <= radius_m * radius_m) & (tc < t) & (dz * nz < 0)
        t = np.where(cap_ok, tc, t)
        normal[cap_ok] = (0.0, 0.0, nz)
    return t, normal


def body_bands(height_m: float, radius_m: float) -> list[tuple[float, float, float]]:
    """The three colour bands of a person (legs, torso, head) as (z0_m, z1_m, radius_m)."""
    return [
        (0.0, 0.47 * height_m, 0.8 * radius_m),
        (0.47 * height_m, 0.84 * height_m, radius_m),
        (0.84 * height_m, height_m, 0.55 * radius_m),
    ]


def ray_body(C: np.ndarray, D: np.ndarray, cx_m: float, cy_m: float,
             bands: list[tuple[float, float, float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First hit on a body made of stacked cylinders ``bands`` [(z0, z1, r), ...].

    Returns t (N,), band index (N,) int8 (-1 = none) and normal (N, 3).
    """
    n = D.shape[0]
    t_best = np.full(n, np.inf)
    band = np.full(n, -1, dtype=np.int8)
    normal = np.zeros((n, 3))
    for k, (z0, z1, r) in enumerate(bands):
        t, nk = ray_cylinder(C, D, cx_m, cy_m, z0, z1, r)
        better = t < t_best
        t_best = np.where(better, t, t_best)
        band[better] = k
        normal[better] = nk[better]
    return t_best, band, normal


def point_in_polygon(xy: np.ndarray, polygon_m: np.ndarray) -> np.ndarray:
    """Even-odd rule: (N, 2) points -> (N,) bool inside the polygon (K, 2)."""
    P = np.asarray(polygon_m, dtype=np.float64)
    x, y = xy[:, 0], xy[:, 1]
    inside = np.zeros(len(xy), dtype=bool)
    for k in range(len(P)):
        (x1, y1), (x2, y2) = P[k], P[(k + 1) % len(P)]
        cond = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xint = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= cond & (x < xint)
    return inside


def _signed_area(polygon_m: np.ndarray) -> float:
    x, y = polygon_m[:, 0], polygon_m[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def is_convex(polygon_m: np.ndarray) -> bool:
    """True when the polygon (K, 2) is convex (no reflex vertex)."""
    P = np.asarray(polygon_m, dtype=np.float64)
    e = np.roll(P, -1, axis=0) - P
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    return bool(np.all(cross >= -1e-12) or np.all(cross <= 1e-12))


def inside_convex(xy: np.ndarray, polygon_m: np.ndarray) -> np.ndarray:
    """(N, 2) points -> (N,) bool strictly inside a convex polygon (either orientation)."""
    P = np.asarray(polygon_m, dtype=np.float64)
    sgn = 1.0 if _signed_area(P) > 0 else -1.0
    inside = np.ones(len(xy), dtype=bool)
    for k in range(len(P)):
        a, b = P[k], P[(k + 1) % len(P)]
        inside &= sgn * ((b[0] - a[0]) * (xy[:, 1] - a[1]) - (b[1] - a[1]) * (xy[:, 0] - a[0])) > 0
    return inside


def ray_walls_convex(C: np.ndarray, D: np.ndarray, polygon_m: np.ndarray, wall_height_m: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`ray_walls` for a viewpoint inside a *convex* room: the exit edge is the nearest edge the ray
    moves out through, ``t_k = (c_k - n_k . C) / (n_k . D)`` over edges with ``n_k . D > 0`` (outward
    normals ``n_k``). Same outputs (t (N,), edge index (N,), -1 / inf when above the walls)."""
    P = np.asarray(polygon_m, dtype=np.float64)
    sgn = 1.0 if _signed_area(P) > 0 else -1.0
    e = np.roll(P, -1, axis=0) - P
    n = sgn * np.stack([e[:, 1], -e[:, 0]], axis=1)  # outward for either orientation
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    c = np.sum(n * P, axis=1)
    dist = c - n @ C[:2]  # (K,) >= 0 inside
    speed = D[:, :2] @ n.T  # (N, K)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(speed > EPS, dist[None, :] / speed, np.inf)
    k = np.argmin(t, axis=1).astype(np.int32)
    t_best = t[np.arange(len(t)), k]
    z = C[2] + t_best * D[:, 2]
    ok = np.isfinite(t_best) & (z >= 0) & (z <= wall_height_m)
    return np.where(ok, t_best, np.inf), np.where(ok, k, -1).astype(np.int32)
