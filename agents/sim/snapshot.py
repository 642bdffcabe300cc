"""A picture of a scenario at one instant: the site plan seen from above beside every camera's image.

``dps sim snapshot --scenario NAME --t S --out FILE.png``: for checking a scenario by eye (paths, boxes,
sensor placements, what each camera sees). The plan is drawn north up, ``px_per_m`` pixels per metre.
"""

from __future__ import annotations

import cv2
import numpy as np

from agents.sim.camera_render import get_renderer
from agents.sim.offline import offline_cameras
from agents.sim.world import World


def draw_plan(world: World, t_s: float, px_per_m: float = 60.0, margin_px: int = 30) -> np.ndarray:
    """Top view (BGR uint8) of room, clutter, boxes, intruder paths, people, robot and sensors at ``t_s``."""
    sc = world.scenario
    P = np.asarray(sc.room.polygon_m, dtype=np.float64)
    lo, hi = P.min(axis=0), P.max(axis=0)
    W = int((hi[0] - lo[0]) * px_per_m) + 2 * margin_px
    H = int((hi[1] - lo[1]) * px_per_m) + 2 * margin_px

    def px(xy) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        return np.stack([margin_px + (xy[:, 0] - lo[0]) * px_per_m,
                         H - margin_px - (xy[:, 1] - lo[1]) * px_per_m], axis=1).round().astype(np.int32)

    img = np.full((H, W, 3), 255, np.uint8)
    cv2.fillPoly(img, [px(P)], (205, 215, 225))
    cv2.polylines(img, [px(P)], True, (60, 60, 60), 3)
    for cl in sc.clutter:
        cv2.fillPoly(img, [px(cl.polygon_m)], (90, 160, 90))
    for b in world.boxes_at(t_s):
        c, s = np.cos(b.yaw_rad), np.sin(b.yaw_rad)
        L, Wd = b.size_m[0] / 2, b.size_m[1] / 2
        corners = [(b.cx_m + c * x - s * y, b.cy_m + s * x + c * y)
                   for x, y in ((-L, -Wd), (L, -Wd), (L, Wd), (-L, Wd))]
        cv2.fillPoly(img, [px(corners)], tuple(int(v) for v in b.rgb[::-1]))
        cv2.putText(img, b.id, tuple(px((b.cx_m, b.cy_m))[0] - [15, 0]), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
    for p in sc.intruders:
        torso = tuple(int(v) for v in p.colours_rgb[1][::-1])
        cv2.polylines(img, [px(p.path_m)], False, torso, 1, cv2.LINE_AA)
    r = sc.robot
    if r is not None and r.script:
        cv2.polylines(img, [px([(q.x_m, q.y_m) for q in r.script])], False, (90, 70, 60), 1, cv2.LINE_AA)
    for p in world.people_at(t_s):
        c = px((p.x_m, p.y_m))[0]
        cv2.circle(img, tuple(c), int(p.radius_m * px_per_m), tuple(int(v) for v in p.colours_rgb[1][::-1]), -1)
        cv2.circle(img, tuple(c), int(p.radius_m * px_per_m), (0, 0, 0), 1)
        cv2.putText(img, p.id, tuple(c + [8, -8]), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    rp = world.robot_pose_at(t_s)
    if rp is not None:
        c = px((rp.x_m, rp.y_m))[0]
        cv2.circle(img, tuple(c), int(r.radius_m * px_per_m), (90, 70, 60), -1)
        tip = px((rp.x_m + 0.4 * np.cos(rp.heading_rad), rp.y_m + 0.4 * np.sin(rp.heading_rad)))[0]
        cv2.line(img, tuple(c), tuple(tip), (255, 255, 255), 2)
    for a in sc.sensors.arrays:
        c = px((a.x_m, a.y_m))[0]
        cv2.circle(img, tuple(c), max(3, int(a.diameter_m / 2 * px_per_m)), (200, 60, 0), 2)
        cv2.putText(img, a.id, tuple(c + [8, 14]), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (200, 60, 0), 1)
    for cam in sc.sensors.cameras:
        c = px((cam.model.x_m, cam.model.y_m))[0]
        cv2.drawMarker(img, tuple(c), (0, 0, 200), cv2.MARKER_TRIANGLE_UP, 14, 2)
        cv2.putText(img, cam.id, tuple(c + [8, 14]), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 200), 1)
    cv2.putText(img, f"{sc.name}  t = {t_s:.2f} s", (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    return img


def snapshot(world: World, t_s: float, height_px: int = 480) -> np.ndarray:
    """Plan and every camera image side by side, all scaled to ``height_px`` rows (BGR uint8)."""
    tiles = [draw_plan(world, t_s)]
    for cid in offline_cameras(world) or []:
        bgr, _ = get_renderer(world, cid).render(t_s, robot_pose=world.robot_pose_at(t_s))
        bgr = bgr.copy()
        cv2.putText(bgr, cid, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 255, 255), 1)
        tiles.append(bgr)
    tiles = [cv2.resize(t, (int(t.shape[1] * height_px / t.shape[0]), height_px)) for t in tiles]
    return np.hstack(tiles)
