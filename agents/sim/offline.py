"""Offline rendering of a scenario to files, for agent benchmarks (``dps sim render``).

Output directory layout (``<cam>`` is a camera id of the scenario, the robot camera included when the
robot has a scripted path)::

    meta.json                 scenario, seed, t0_unix, duration, per camera: fps, frame count, files
    truth.jsonl               GroundTruth at every frame time of the first camera (t = t0_unix + k / fps)
    <cam>.avi                 MJPG video (or <cam>_frames/000000.png with --format png)
    <cam>_calib.yaml          OmniCameraModel (the robot camera: its parameters at the robot's home pose)
    <cam>_masks/000000.png    person masks (0 background, k = PersonState.mask_id, 255 robot)
    <cam>_poses.jsonl         robot camera only: the robot pose of every frame
    <cam>_floor_points.json   static cameras: visible floor-tile corners and their exact pixels, in the
                              points format of ``dps vision calibrate`` ({"points": [{"pixel", "site"}]})
    <array>.wav ...           written by agents.sim.acoustics.render_audio when that module is present

Frame ``k`` of a camera is rendered at scenario time ``k / fps`` with noise seeded by ``(seed, cam, k)``.
"""

from __future__ import annotations

import importlib.util
import json
import time
from pathlib import Path

import cv2
import numpy as np

from agents.sim import raycast
from agents.sim.camera_render import get_renderer
from agents.sim.world import World
from common.codec import to_json_line
from common.progress import step as progress_step


def _progress(msg: str, i: int, n: int, quiet: bool) -> None:
    progress_step(msg, i + 1, n, quiet)  # a bar on a terminal, periodic lines in a log


def offline_cameras(world: World) -> list[str]:
    """Static cameras, plus the robot camera when the robot has a script to follow."""
    ids = [c.id for c in world.scenario.sensors.cameras]
    r = world.scenario.robot
    if r is not None and r.script:
        ids.append(r.camera_id)
    return ids


def render_camera(world: World, camera_id: str, out_dir: Path, duration_s: float, fps: float | None = None,
                  fmt: str = "avi", t0_unix: float = 0.0, quiet: bool = False) -> dict:
    """Render one camera's video, calibration and masks into ``out_dir``; returns its meta entry."""
    r = get_renderer(world, camera_id)
    fps = float(fps or r.fps)
    n = int(np.floor(duration_s * fps + 1e-9)) + 1
    W, H = r.model.width_px, r.model.height_px
    r.model_at(world.robot_pose_at(0.0)).save_yaml(out_dir / f"{camera_id}_calib.yaml")
    mask_dir = out_dir / f"{camera_id}_masks"
    mask_dir.mkdir(parents=True, exist_ok=True)
    writer = None
    frame_dir = None
    if fmt == "avi":
        video = out_dir / f"{camera_id}.avi"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), fps, (W, H))
        if not writer.isOpened():
            raise RuntimeError(f"cv2.VideoWriter cannot write {video} (MJPG)")
        files = {"video": video.name}
    else:
        frame_dir = out_dir / f"{camera_id}_frames"
        frame_dir.mkdir(parents=True, exist_ok=True)
        files = {"frames": frame_dir.name + "/%06d.png"}
    poses = open(out_dir / f"{camera_id}_poses.jsonl", "w") if r.is_robot else None
    t_render = 0.0
    for k in range(n):
        t_s = k / fps
        pose = world.robot_pose_at(t_s)
        t1 = time.perf_counter()
        bgr, mask = r.render(t_s, robot_pose=pose, frame_index=k)
        t_render += time.perf_counter() - t1
        if writer is not None:
            writer.write(bgr)
        else:
            cv2.imwrite(str(frame_dir / f"{k:06d}.png"), bgr)
        cv2.imwrite(str(mask_dir / f"{k:06d}.png"), mask)
        if poses is not None:
            poses.write(json.dumps({"k": k, "t": t0_unix + t_s, "x_m": pose.x_m, "y_m": pose.y_m,
                                    "heading_rad": pose.heading_rad}) + "\n")
        _progress(f"{camera_id}", k, n, quiet)
    if writer is not None:
        writer.release()
    if poses is not None:
        poses.close()
        files["poses"] = f"{camera_id}_poses.jsonl"
    files.update({"calib": f"{camera_id}_calib.yaml", "masks": mask_dir.name + "/%06d.png"})
    if not r.is_robot:
        pts = floor_points(world, camera_id)
        (out_dir / f"{camera_id}_floor_points.json").write_text(json.dumps(pts))
        files["floor_points"] = f"{camera_id}_floor_points.json"
    return {"fps": fps, "frames": n, "width_px": W, "height_px": H, "files": files,
            "render_s_per_frame": t_render / max(n, 1), "robot": r.is_robot}


def floor_points(world: World, camera_id: str, t_s: float = 0.0, spacing_m: float | None = None) -> dict:
    """Floor-tile corners seen by a camera at ``t_s`` with their exact pixels (unified model), for
    calibration tests: ``{"points": [{"pixel": [u, v], "site": [x_m, y_m]}], "width_px", "height_px"}``.

    A corner is kept when its pixel is inside the mirror ring and no box or wall is on the ray to it.
    """
    r = get_renderer(world, camera_id)
    cam = r.model_at(world.robot_pose_at(t_s))
    room = world.scenario.room
    step = spacing_m or room.floor_tile_m
    P = np.asarray(room.polygon_m, dtype=np.float64)
    xs = np.arange(np.ceil(P[:, 0].min() / step) * step, P[:, 0].max() + 1e-9, step)
    ys = np.arange(np.ceil(P[:, 1].min() / step) * step, P[:, 1].max() + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys)
    site = np.c_[gx.ravel(), gy.ravel()]
    site = site[raycast.point_in_polygon(site, P)]
    px = cam.project(np.c_[site, np.zeros(len(site))])
    C = np.array([cam.x_m, cam.y_m, cam.height_m])
    target = np.c_[site, np.zeros(len(site))]
    dist = np.linalg.norm(target - C, axis=1)
    D = (target - C) / dist[:, None]
    t_first, _ = raycast.ray_walls(C, D, P, room.wall_height_m)
    for b in world.boxes_at(t_s):
        t_first = np.minimum(t_first, raycast.ray_box(C, D, b.cx_m, b.cy_m, b.yaw_rad, b.size_m)[0])
    out = []
    for (u, v), xy, d, tf in zip(px, site, dist, t_first):
        if not np.isfinite(u) or tf < d - 1e-6:  # no image, or a box/wall hides the corner
            continue
        iu, iv = int(round(u)), int(round(v))
        if not (0 <= iu < cam.width_px and 0 <= iv < cam.height_px) or r.ring_map[iv, iu] < 0:
            continue
        out.append({"pixel": [float(u), float(v)], "site": [float(xy[0]), float(xy[1])]})
    return {"points": out, "width_px": cam.width_px, "height_px": cam.height_px}


def write_truth(world: World, path: Path, duration_s: float, rate_hz: float, t0_unix: float = 0.0) -> int:
    """GroundTruth JSON Lines at ``rate_hz`` from 0 to ``duration_s``; returns the number of lines."""
    n = int(np.floor(duration_s * rate_hz + 1e-9)) + 1
    with open(path, "w", encoding="utf-8") as f:
        for k in range(n):
            f.write(to_json_line(world.truth_at(k / rate_hz, t0_unix=t0_unix)) + "\n")
    return n


def render_scenario(scenario: str, out_dir: str | Path, seed: int = 0, cameras: list[str] | None = None,
                    duration_s: float | None = None, fps: float | None = None, fmt: str = "avi",
                    t0_unix: float = 0.0, audio: bool = True, quiet: bool = False) -> dict:
    """Render everything a scenario's agents would sense into ``out_dir``; returns (and writes) meta.json."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    world = World(scenario, seed)
    dur = min(duration_s, world.duration_s) if duration_s else world.duration_s
    cams = cameras if cameras is not None else offline_cameras(world)
    meta = {"scenario": world.scenario.name, "seed": seed, "t0_unix": t0_unix, "duration_s": dur,
            "cameras": {}, "arrays": {}, "truth": "truth.jsonl"}
    for cid in cams:
        meta["cameras"][cid] = render_camera(world, cid, out, dur, fps, fmt, t0_unix, quiet)
    truth_rate = fps or (world.scenario.camera(cams[0]).fps if cams else 15.0)
    meta["truth_lines"] = write_truth(world, out / "truth.jsonl", dur, truth_rate, t0_unix)
    meta["truth_rate_hz"] = truth_rate
    if audio and importlib.util.find_spec("agents.sim.acoustics") is not None:
        from agents.sim import acoustics

        fn = getattr(acoustics, "render_audio", None)
        if fn is not None:
            import inspect

            params = inspect.signature(fn).parameters
            kw = {k: v for k, v in (("duration_s", dur), ("quiet", quiet)) if k in params}
            for a in world.scenario.sensors.arrays:
                res = fn(world, a.id, out, **kw)
                meta["arrays"][a.id] = {k: str(v) for k, v in res.items()} if isinstance(res, dict) else str(res)
        else:
            meta["arrays_note"] = "agents.sim.acoustics has no render_audio yet"
    (out / "meta.json").write_text(json.dumps(meta, indent=2, default=str))
    return meta
