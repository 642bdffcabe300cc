"""Benchmark of the robot's A* planner against SciPy's Dijkstra (scipy.sparse.csgraph) on the same grids.

    python tests/benchmarks/bench_robot_planner.py [--repeat N]

Per grid (the shipped scenarios' site maps inflated by the robot radius + margin, and random clutter):
both solve the same 8-connected graph without corner cutting (costs 1 and sqrt 2). Printed: cells, our
A* path cost, the peer's shortest-path cost (must be equal: A* with the octile heuristic is optimal),
time per query for both, and the smoothed path length (line-of-sight shortcut, shorter than the grid path).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
from scipy.sparse import coo_matrix  # noqa: E402
from scipy.sparse.csgraph import dijkstra  # noqa: E402

from agents.robot.planner import OccupancyGrid, PlannerConfig, astar, build_grid, path_length, plan_path  # noqa: E402
from agents.sim.robot_io import site_from_world  # noqa: E402
from agents.sim.world import World  # noqa: E402


def grid_graph(occ: np.ndarray):
    """Sparse adjacency of the free cells, 8-connected, diagonals only when both orthogonals are free."""
    ny, nx = occ.shape
    idx = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, w = [], [], []
    for di, dj in [(0, 1), (1, 0), (1, 1), (1, -1)]:
        i0, i1 = max(0, -di), ny - max(0, di)
        j0, j1 = max(0, -dj), nx - max(0, dj)
        a = np.zeros_like(occ)
        a[i0:i1, j0:j1] = ~occ[i0:i1, j0:j1] & ~occ[i0 + di:i1 + di, j0 + dj:j1 + dj]
        if di and dj:
            a[i0:i1, j0:j1] &= ~occ[i0 + di:i1 + di, j0:j1] & ~occ[i0:i1, j0 + dj:j1 + dj]
        ii, jj = np.nonzero(a)
        rows.append(idx[ii, jj])
        cols.append(idx[ii + di, jj + dj])
        w.append(np.full(ii.size, math.hypot(di, dj)))
    r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    return coo_matrix((ww, (r, c)), shape=(ny * nx, ny * nx)).tocsr(), idx


def far_free_pair(g: OccupancyGrid, rng):
    free = np.argwhere(~g.occ)
    a = free[rng.integers(len(free))]
    d = np.hypot(*(free - a).T)
    b = free[np.argmax(d)]
    return tuple(int(v) for v in a), tuple(int(v) for v in b)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    cfg = PlannerConfig()
    rng = np.random.default_rng(0)
    cases = []
    for name in ("robot_pursuit", "occluded_boxes", "boxes_moved", "two_crossing"):
        try:
            w = World(name)
        except Exception as e:  # noqa: BLE001
            print(f"skip {name}: {e}")
            continue
        cases.append((name, build_grid(site_from_world(w, 0.0), cfg.resolution_m, cfg.robot_radius_m + cfg.margin_m)))
    occ = rng.random((120, 160)) < 0.2
    cases.append(("random 20% clutter", OccupancyGrid(occ, 0.0, 0.0, 0.1)))
    print(f"{'grid':<20} {'cells':>6} {'A* cost':>9} {'scipy cost':>10} {'A* ms':>7} {'scipy ms':>9} "
          f"{'smoothed m':>10}")
    for name, g in cases:
        s, t = far_free_pair(g, rng)
        t0 = time.perf_counter()
        for _ in range(args.repeat):
            cells = astar(g, s, t)
        t_ours = (time.perf_counter() - t0) / args.repeat
        G, idx = grid_graph(g.occ)
        t0 = time.perf_counter()
        for _ in range(args.repeat):
            dist = dijkstra(G, directed=False, indices=idx[s])
        t_peer = (time.perf_counter() - t0) / args.repeat
        peer = dist[idx[t]]
        ours = math.inf if cells is None else sum(math.hypot(a[0] - b[0], a[1] - b[1])
                                                  for a, b in zip(cells[:-1], cells[1:]))
        sm = plan_path(g, g.centre(*s), g.centre(*t))
        sm_len = path_length(sm) if sm is not None else math.inf
        print(f"{name:<20} {g.occ.size:>6} {ours * g.res_m:>9.3f} {peer * g.res_m:>10.3f} {t_ours * 1e3:>7.1f} "
              f"{t_peer * 1e3:>9.1f} {sm_len:>10.3f}")
        if math.isfinite(peer) and abs(ours - peer) > 1e-6:
            print(f"  MISMATCH on {name}: A* {ours} vs Dijkstra {peer}")
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
