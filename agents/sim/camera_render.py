"""Omnidirectional images of the simulated site (static camera and robot camera) with ground-truth masks.

The image is ray cast through the unified projection model (:mod:`agents.vision.omnicam`): every pixel of
the mirror ring is lifted once to a ray; the static scene (tiled floor, walls, ceiling, boxes) is cast once
per box configuration (moves are instantaneous, so this is cached) and people and the robot are cast per
frame only inside the image box their vertical extent projects to. Per frame: waving clutter, slow
lighting drift (global gain and a drifting window-light gradient), darkness, and Gaussian sensor noise
seeded by (seed, camera, frame index), so the same seed gives identical frames.

Mask values: 0 = background, ``k`` = person with ``PersonState.mask_id == k`` (1..250), 255 = the robot.
A mask pixel is set exactly where that body is the first surface along the pixel's ray (occlusion by
boxes, walls and other bodies included); people with ``visible: false`` are neither drawn nor masked.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from agents.sim import raycast
from agents.sim.world import RobotPose, World, stable_rng
from agents.vision.omnicam import OmniCameraModel, camera_rotation, lift, valid_pixel_mask

ROBOT_MASK_ID = 255
LIGHT_DIR = np.array([0.4, 0.3, 0.866]) / np.linalg.norm([0.4, 0.3, 0.866])
UNLIT_BODY_GAIN = 0.1
TEX_RES_M = 0.01  # floor texture resolution, m/px


def _bgr(rgb) -> np.ndarray:
    return np.array([rgb[2], rgb[1], rgb[0]], dtype=np.float32)


@dataclass
class _Background:
    albedo: np.ndarray  # (M, 3) float32 BGR, unlit
    depth: np.ndarray  # (M,) float32 ray distance to the first static surface, m
    gradient: np.ndarray  # (M,) float32 in [-1, 1]: window-light gradient (site x of the hit)
    clutter_idx: list[tuple[np.ndarray, np.ndarray, int]]  # per region: ring indices, phase (n,), region index


def floor_texture(scenario) -> tuple[np.ndarray, np.ndarray]:
    """Tiled floor albedo image (BGR float32, TEX_RES_M per pixel) and its site-frame origin (2,) m.

    Deterministic from the scenario only (the site does not change with the seed).
    """
    room = scenario.room
    P = np.asarray(room.polygon_m, dtype=np.float64)
    lo, hi = P.min(axis=0) - 0.2, P.max(axis=0) + 0.2
    w, h = (np.ceil((hi - lo) / TEX_RES_M)).astype(int)
    rng = stable_rng(0, "floor", scenario.name)
    ys, xs = np.mgrid[0:h, 0:w]
    x, y = lo[0] + xs * TEX_RES_M, lo[1] + ys * TEX_RES_M
    tile = room.floor_tile_m
    ix, iy = np.floor(x / tile).astype(int), np.floor(y / tile).astype(int)
    nt = int(ix.max() + 2), int(iy.max() + 2)
    tile_gain = 1.0 + 0.07 * rng.standard_normal(nt)
    tile_tint = 0.015 * rng.standard_normal((*nt, 3))
    g = tile_gain[ix - ix.min(), iy - iy.min()]
    base = _bgr(room.floor_rgb)
    tex = base * (g[..., None] + tile_tint[ix - ix.min(), iy - iy.min()])
    # low-frequency mottling and grout lines
    small = rng.standard_normal((h // 20 + 2, w // 20 + 2)).astype(np.float32)
    mott = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    tex *= (1.0 + 0.05 * mott)[..., None]
    fx, fy = x / tile - np.floor(x / tile), y / tile - np.floor(y / tile)
    grout = (np.minimum(fx, 1 - fx) * tile < 0.012) | (np.minimum(fy, 1 - fy) * tile < 0.012)
    tex[grout] *= 0.55
    return np.clip(tex, 0, 255).astype(np.float32), lo


def _remap_points(tex: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``tex`` (h, w, 3) at float pixel coordinates (n,), (n, 3) (cv2.remap in rows)."""
    n = mx.size
    cols = 1024
    pad = (-n) % cols
    mx2 = np.concatenate([mx, np.zeros(pad, np.float32)]).reshape(-1, cols)
    my2 = np.concatenate([my, np.zeros(pad, np.float32)]).reshape(-1, cols)
    out = cv2.remap(tex, mx2, my2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 3)[:n]


class CameraRenderer:
    """Renders one camera of a world; holds the lifted rays and the cached static background."""

    def __init__(self, world: World, camera_id: str):
        sc = world.scenario
        self.world = world
        self.camera_id = camera_id
        self.is_robot = sc.robot is not None and sc.robot.camera_id == camera_id
        placement = sc.camera(camera_id)
        self.model: OmniCameraModel = placement.model
        self.fps = placement.fps
        self.noise_sigma = placement.noise_sigma
        H, W = self.model.height_px, self.model.width_px
        ring = valid_pixel_mask(self.model)
        self.ring_idx = np.flatnonzero(ring.ravel())
        self.ring_map = np.full(H * W, -1, dtype=np.int64)
        self.ring_map[self.ring_idx] = np.arange(len(self.ring_idx))
        self.ring_map = self.ring_map.reshape(H, W)
        v, u = np.divmod(self.ring_idx, W)
        self.rays_cam = lift(self.model, np.stack([u, v], axis=1).astype(np.float64))
        self.floor_tex, self.tex_origin = floor_texture(sc)
        self._bg: OrderedDict = OrderedDict()
        P = np.asarray(sc.room.polygon_m, dtype=np.float64)
        self._x_span = (P[:, 0].min(), P[:, 0].max())
        self._convex = raycast.is_convex(P)

    # --- geometry -------------------------------------------------------------------------------------
    def model_at(self, pose: RobotPose | None) -> OmniCameraModel:
        """The camera model at a robot pose (the robot camera follows the robot; static cameras ignore it)."""
        if self.is_robot and pose is not None:
            return self.model.with_pose(pose.x_m, pose.y_m, pose.heading_rad)
        return self.model

    def _rays(self, cam: OmniCameraModel) -> tuple[np.ndarray, np.ndarray]:
        C = np.array([cam.x_m, cam.y_m, cam.height_m])
        return C, self.rays_cam @ camera_rotation(cam).T

    def _background(self, cam: OmniCameraModel, boxes) -> _Background:
        key = (round(cam.x_m, 4), round(cam.y_m, 4), round(cam.yaw_rad, 4), tuple(b.key() for b in boxes))
        if key in self._bg:
            self._bg.move_to_end(key)
            return self._bg[key]
        bg = self._cast_static(cam, boxes)
        self._bg[key] = bg
        while len(self._bg) > 4:
            self._bg.popitem(last=False)
        return bg

    def _cast_static(self, cam: OmniCameraModel, boxes) -> _Background:
        """Cast every ring pixel against floor, ceiling, walls and boxes; unlit albedo and depth per pixel."""
        sc = self.world.scenario
        room = sc.room
        C, D = self._rays(cam)
        M = D.shape[0]
        poly = np.asarray(room.polygon_m, dtype=np.float64)
        t_floor = raycast.ray_plane_z(C, D, 0.0)
        t_ceil = raycast.ray_plane_z(C, D, room.wall_height_m)
        if self._convex and raycast.point_in_polygon(C[None, :2], poly)[0]:
            t_wall, wall_k = raycast.ray_walls_convex(C, D, poly, room.wall_height_m)
        else:
            t_wall, wall_k = raycast.ray_walls(C, D, poly, room.wall_height_m)
        t_box, box_k, box_face = np.full(M, np.inf), np.full(M, -1), np.full(M, -1)
        for k, b in enumerate(boxes):
            roi = self._box_roi(cam, b)
            t, face = raycast.ray_box(C, D[roi], b.cx_m, b.cy_m, b.yaw_rad, b.size_m)
            better = t < t_box[roi]
            sel = roi[better]
            t_box[sel] = t[better]
            box_k[sel] = k
            box_face[sel] = face[better]
        depth = np.minimum(np.minimum(t_floor, t_ceil), np.minimum(t_wall, t_box))
        depth = np.where(np.isfinite(depth), depth, 50.0)
        hit = C + depth[:, None] * D
        albedo = np.zeros((M, 3), dtype=np.float32)
        # floor (texture lookup)
        is_floor = (t_floor <= depth) & np.isfinite(t_floor)
        fxy = hit[is_floor, :2]
        mx = ((fxy[:, 0] - self.tex_origin[0]) / TEX_RES_M).astype(np.float32)
        my = ((fxy[:, 1] - self.tex_origin[1]) / TEX_RES_M).astype(np.float32)
        albedo[is_floor] = _remap_points(self.floor_tex, mx, my)
        # ceiling
        is_ceil = (t_ceil <= depth) & ~is_floor
        albedo[is_ceil] = _bgr(room.ceiling_rgb)
        # walls: per-wall shade, vertical gradient, skirting board, a door on wall 0
        is_wall = (t_wall <= depth) & ~is_floor & ~is_ceil
        wi = np.flatnonzero(is_wall)
        k = wall_k[wi]
        hw = hit[wi]
        z = hw[:, 2]
        A = poly[k]
        s_m = np.hypot(hw[:, 0] - A[:, 0], hw[:, 1] - A[:, 1])
        shade = (0.92 + 0.08 * np.cos(1.7 * k)) * (0.85 + 0.15 * z / room.wall_height_m)
        shade *= np.where(z < 0.1, 0.45, 1.0) * np.where(s_m % 1.6 < 0.02, 0.9, 1.0)  # skirting, panel seams
        col = shade[:, None].astype(np.float32) * _bgr(room.wall_rgb)[None, :]
        door = (k == 0) & (s_m > 5.0) & (s_m < 6.0) & (z < 2.1)
        col[door] = _bgr((120, 85, 55))
        albedo[wi] = col
        # boxes: face shading by the light direction
        bi = np.flatnonzero((t_box <= depth) & ~is_floor & ~is_ceil & ~is_wall)
        if bi.size:
            face_shade = np.stack([0.6 + 0.4 * np.clip(raycast.box_face_normals(b.yaw_rad) @ LIGHT_DIR, 0, 1)
                                   for b in boxes]).astype(np.float32)  # (n_boxes, 6)
            rgb = np.stack([_bgr(b.rgb) for b in boxes])  # (n_boxes, 3)
            kb = box_k[bi]
            albedo[bi] = rgb[kb] * face_shade[kb, box_face[bi]][:, None]
        gx0, gx1 = self._x_span
        gradient = np.clip(2.0 * (hit[:, 0] - gx0) / max(gx1 - gx0, 1e-6) - 1.0, -1, 1).astype(np.float32)
        clutter = []
        floor_idx = np.flatnonzero(is_floor)
        for r, cl in enumerate(sc.clutter):
            inside = raycast.point_in_polygon(fxy, np.asarray(cl.polygon_m))
            idx = floor_idx[inside]
            p = fxy[inside]
            phase = (7.0 * p[:, 0] + 3.0 * np.sin(9.0 * p[:, 1]) + 5.0 * np.cos(6.0 * p[:, 0] + 4.0 * p[:, 1]))
            clutter.append((idx, phase.astype(np.float32), r))
        return _Background(albedo, depth.astype(np.float32), gradient, clutter)

    # --- bodies ---------------------------------------------------------------------------------------
    def _bodies(self, t_s: float, robot_pose: RobotPose | None) -> list[tuple[int, float, float, list]]:
        """(mask id, x_m, y_m, [(z0, z1, r, bgr, gain), ...]) of everything that moves and is drawn."""
        out = []
        for p in self.world.people_at(t_s):
            if not p.visible:
                continue
            gain = 1.0 if p.lit else UNLIT_BODY_GAIN
            bands = [(z0, z1, r, _bgr(c), gain)
                     for (z0, z1, r), c in zip(raycast.body_bands(p.height_m, p.radius_m), p.colours_rgb)]
            out.append((p.mask_id, p.x_m, p.y_m, bands))
        rc = self.world.robot
        if rc is not None and robot_pose is not None and not self.is_robot:
            cam_h = rc.camera.height_m
            bands = [(0.0, rc.height_m, rc.radius_m, _bgr(rc.rgb), 1.0),
                     (rc.height_m, max(cam_h - 0.03, rc.height_m + 0.01), 0.04, _bgr((160, 160, 160)), 1.0),
                     (max(cam_h - 0.03, rc.height_m + 0.01), cam_h + 0.08, 0.07, _bgr((20, 20, 20)), 1.0)]
            out.append((ROBOT_MASK_ID, robot_pose.x_m, robot_pose.y_m, bands))
        return out

    def _box_roi(self, cam: OmniCameraModel, b) -> np.ndarray:
        """Ring indices inside the image box of a box's edges (sampled: edges project to conic arcs)."""
        c, s = np.cos(b.yaw_rad), np.sin(b.yaw_rad)
        L, Wd, Hh = b.size_m
        corners = np.array([[sx * L / 2, sy * Wd / 2] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        f = np.linspace(0.0, 1.0, 9)
        edge = np.concatenate([corners[i] + f[:, None] * (corners[(i + 1) % 4] - corners[i]) for i in range(4)])
        xy = np.c_[b.cx_m + c * edge[:, 0] - s * edge[:, 1], b.cy_m + s * edge[:, 0] + c * edge[:, 1]]
        zs = np.linspace(0.0, Hh, 5)
        pts = np.concatenate([np.c_[xy, np.full(len(xy), z)] for z in zs])
        rel = np.array([cam.x_m - b.cx_m, cam.y_m - b.cy_m])
        inside = abs(c * rel[0] + s * rel[1]) <= L / 2 and abs(-s * rel[0] + c * rel[1]) <= Wd / 2
        return self._image_box(cam, pts, whole=inside)

    def _image_box(self, cam: OmniCameraModel, pts: np.ndarray, whole: bool = False, pad_px: int = 3) -> np.ndarray:
        """Ring indices of the pixels in the bounding box of the projected points (all when ``whole`` or
        when a point has no image)."""
        H, W = self.model.height_px, self.model.width_px
        px = cam.project(pts)
        if whole or np.isnan(px).any():
            return np.arange(len(self.ring_idx))
        u0, v0 = np.floor(px.min(axis=0)).astype(int) - pad_px
        u1, v1 = np.ceil(px.max(axis=0)).astype(int) + pad_px + 1
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W), min(v1, H)
        if u1 <= u0 or v1 <= v0:
            return np.zeros(0, dtype=np.int64)
        idx = self.ring_map[v0:v1, u0:u1].ravel()
        return idx[idx >= 0]

    def _roi(self, cam: OmniCameraModel, x_m: float, y_m: float, z1_m: float, r_m: float) -> np.ndarray:
        """Ring indices of the pixels inside the image box of a body's bounding cylinder.

        Vertical lines project to radial segments, so circles at the bottom, middle and top bound it."""
        a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        ring = np.stack([x_m + r_m * np.cos(a), y_m + r_m * np.sin(a)], axis=1)
        pts = np.concatenate([np.c_[ring, np.full(24, z)] for z in (0.0, 0.5 * z1_m, z1_m)])
        inside_xy = np.hypot(cam.x_m - x_m, cam.y_m - y_m) <= r_m
        return self._image_box(cam, pts, whole=inside_xy, pad_px=2)

    # --- frame ----------------------------------------------------------------------------------------
    def lighting(self, t_s: float) -> tuple[float, float]:
        """(global gain, gradient amplitude) at ``t_s``: slow sinusoidal drift of 002's lighting changes."""
        L = self.world.scenario.lighting
        g = L.gain * (1.0 + L.drift_amplitude * np.sin(2 * np.pi * t_s / L.drift_period_s))
        if L.dark:
            g *= L.dark_gain
        a = L.gradient_amplitude * np.sin(2 * np.pi * t_s / (1.7 * L.drift_period_s) + 1.0) * g
        return float(g), float(a)

    def render(self, t_s: float, robot_pose: RobotPose | None = None, frame_index: int | None = None,
               noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Image (H, W, 3) uint8 BGR and person mask (H, W) uint8 at scenario time ``t_s``.

        robot_pose: the robot's pose (None = the world's scripted/home pose). frame_index seeds the sensor
        noise (None = ``round(t_s * fps)``).
        """
        if robot_pose is None:
            robot_pose = self.world.robot_pose_at(t_s)
        cam = self.model_at(robot_pose)
        boxes = self.world.boxes_at(t_s)
        bg = self._background(cam, boxes)
        albedo = bg.albedo.copy()
        for idx, phase, r in bg.clutter_idx:
            cl = self.world.scenario.clutter[r]
            w = 2 * np.pi * cl.freq_hz * t_s
            val = 0.5 + 0.5 * np.sin(w + phase) * np.cos(0.37 * w + 0.5 * phase)
            a, b = _bgr(cl.rgb_a), _bgr(cl.rgb_b)
            albedo[idx] = a[None, :] + (b - a)[None, :] * val[:, None]
        H, W = self.model.height_px, self.model.width_px
        mask_ring = np.zeros(len(self.ring_idx), dtype=np.uint8)
        bodies = self._bodies(t_s, robot_pose)
        if bodies:
            C = np.array([cam.x_m, cam.y_m, cam.height_m])
            R = camera_rotation(cam)
            zbuf = bg.depth.copy()
        for mask_id, bx, by, bands in bodies:
            roi = self._roi(cam, bx, by, max(b[1] for b in bands), max(b[2] for b in bands))
            if roi.size == 0:
                continue
            Droi = self.rays_cam[roi] @ R.T
            t, band, normal = raycast.ray_body(C, Droi, bx, by, [b[:3] for b in bands])
            front = t < zbuf[roi]
            if not front.any():
                continue
            sel = roi[front]
            zbuf[sel] = t[front]
            mask_ring[sel] = mask_id
            nd = normal[front] @ LIGHT_DIR
            shade = np.where(normal[front, 2] < -0.5, 0.55, 0.82 + 0.18 * nd).astype(np.float32)
            cols = np.stack([bands[k][3] * bands[k][4] for k in range(len(bands))])
            albedo[sel] = cols[band[front]] * shade[:, None]
        g, a = self.lighting(t_s)
        img = albedo * (g + a * bg.gradient)[:, None]
        if noise and self.noise_sigma > 0:
            fi = int(round(t_s * self.fps)) if frame_index is None else int(frame_index)
            rng = stable_rng(self.world.seed, "camnoise", self.camera_id, str(fi))
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(self.noise_sigma)
        out = np.zeros((H * W, 3), dtype=np.uint8)
        out[self.ring_idx] = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        mask = np.zeros(H * W, dtype=np.uint8)
        mask[self.ring_idx] = mask_ring
        return out.reshape(H, W, 3), mask.reshape(H, W)


_RENDERERS: OrderedDict[tuple[int, str], CameraRenderer] = OrderedDict()
_MAX_RENDERERS = 8


def get_renderer(world: World, camera_id: str) -> CameraRenderer:
    """A cached renderer for (world, camera) (the last few are kept: each holds its lifted rays)."""
    key = (id(world), camera_id)
    r = _RENDERERS.get(key)
    if r is None or r.world is not world:
        r = CameraRenderer(world, camera_id)
        _RENDERERS[key] = r
    _RENDERERS.move_to_end(key)
    while len(_RENDERERS) > _MAX_RENDERERS:
        _RENDERERS.popitem(last=False)
    return r


def render_frame(world: World, camera_id: str, t_s: float, robot_pose: RobotPose | None = None,
                 frame_index: int | None = None, noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(bgr uint8 HxWx3, person mask uint8 HxW) of camera ``camera_id`` at scenario time ``t_s``.

    Works for static cameras and the robot camera. ``robot_pose``: anything with ``x_m, y_m, heading_rad``
    (RobotPose, common.messages.Pose2D); None = the scenario's scripted or home pose. ``frame_index`` seeds
    the sensor noise (None = round(t_s * fps)). See the module docstring for mask values.
    """
    return get_renderer(world, camera_id).render(t_s, robot_pose, frame_index, noise)
