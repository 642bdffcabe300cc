"""Camera rendering speed of the simulator: render time per second of scenario, on one core.

For each shipped scenario and camera (the static camera; the robot camera where the robot has a script),
renders the first ``--seconds`` of the scenario at the camera's frame rate and reports CPU time per frame
and per scenario second (< 1.0 = faster than real time). Side by side, in the same run, the peer design:
a naive renderer that re-casts every pixel against the whole static scene and every body each frame (no
background cache, no per-body image boxes), i.e. the straightforward ray caster.

    OMP_NUM_THREADS=1 python tests/benchmarks/bench_sim_render.py [--seconds 3] [--naive-frames 5]

Floor (issue 4): >= 15 fps at 640x480 for the static camera on one core (render s per scenario s <= 1).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from agents.sim.camera_render import CameraRenderer  # noqa: E402
from agents.sim.offline import offline_cameras  # noqa: E402
from agents.sim.scenario import list_scenarios  # noqa: E402
from agents.sim.world import World  # noqa: E402


class NaiveRenderer(CameraRenderer):
    """The peer: no background cache and every body cast on every pixel."""

    def _background(self, cam, boxes):
        self._bg.clear()
        return super()._background(cam, boxes)

    def _roi(self, cam, x_m, y_m, z1_m, r_m):
        return np.arange(len(self.ring_idx))

    def _box_roi(self, cam, b):
        return np.arange(len(self.ring_idx))


def cpu_per_frame(r: CameraRenderer, world: World, n: int, fps: float, t_start: float = 0.0) -> float:
    r.render(t_start, robot_pose=world.robot_pose_at(t_start))  # warm-up: lifted rays, first background
    t = time.process_time()
    for k in range(n):
        ts = t_start + k / fps
        r.render(ts, robot_pose=world.robot_pose_at(ts), frame_index=k)
    return (time.process_time() - t) / n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=3.0, help="scenario seconds rendered per camera")
    p.add_argument("--naive-frames", type=int, default=5, help="frames rendered by the naive peer")
    p.add_argument("--scenario", action="append", help="only these scenarios")
    args = p.parse_args(argv)
    rows = []
    for name in args.scenario or list_scenarios():
        world = World(name, 0)
        for cid in offline_cameras(world):
            r = CameraRenderer(world, cid)
            fps = r.fps
            n = max(1, int(args.seconds * fps))
            # start where something moves: the first intruder's entry
            t_start = min((p.start_s for p in world.scenario.intruders), default=0.0) + 1.0
            if r.is_robot and len(world.scenario.robot.script) > 2:
                t_start = world.scenario.robot.script[1].t_s + 0.5  # while the robot drives
            ours = cpu_per_frame(r, world, n, fps, t_start)
            naive = cpu_per_frame(NaiveRenderer(world, cid), world, args.naive_frames, fps, t_start)
            rows.append((name, cid, f"{r.model.width_px}x{r.model.height_px}", fps, ours, naive))
    hdr = (f"{'scenario':16s} {'camera':10s} {'size':8s} {'fps':>4s} | {'ours ms/fr':>10s} {'ours fps':>8s} "
           f"{'s per scen s':>12s} | {'naive ms/fr':>11s} {'naive s/s':>9s} | {'speedup':>7s}")
    print(hdr)
    print("-" * len(hdr))
    for name, cid, size, fps, ours, naive in rows:
        print(f"{name:16s} {cid:10s} {size:8s} {fps:4.0f} | {1e3 * ours:10.1f} {1 / ours:8.1f} {ours * fps:12.2f} | "
              f"{1e3 * naive:11.1f} {naive * fps:9.2f} | {naive / ours:7.1f}x")
    print("\nCPU time on one core (process_time); 's per scen s' = render seconds per scenario second at the "
          "camera's fps (<= 1.0 keeps up with real time).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
