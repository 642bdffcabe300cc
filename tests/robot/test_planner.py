"""Occupancy grid, A* and smoothing against exact geometry."""

import math

import numpy as np
import pytest

from agents.robot.planner import (Box, OccupancyGrid, PathPlanner, PlannerConfig, SiteMap, Wall, astar, build_grid,
                                  obstacle_distance, path_length, plan_path)


def room_with_box():
    return SiteMap(0, 0, 10, 6, walls=[Wall(5, 0, 5, 3.5, 0.2)], boxes=[Box(7.5, 3.0, 1.0, 2.0, 0.3)])


def test_inflation_is_exact_distance():
    site = room_with_box()
    g = build_grid(site, 0.1, 0.3)
    xs = site.x_min_m + (np.arange(g.occ.shape[1]) + 0.5) * 0.1
    ys = site.y_min_m + (np.arange(g.occ.shape[0]) + 0.5) * 0.1
    px, py = np.meshgrid(xs, ys)
    # a cell just inside the inflated box corner (independent: corner + 0.29 m along the diagonal) is blocked
    c, s = math.cos(0.3), math.sin(0.3)
    corner = np.array([7.5, 3.0]) + np.array([[c, -s], [s, c]]) @ np.array([0.5, 1.0])
    diag = np.array([[c, -s], [s, c]]) @ (np.array([1.0, 1.0]) / math.sqrt(2))
    assert obstacle_distance(site, np.array(corner[0] + 0.29 * diag[0]), np.array(corner[1] + 0.29 * diag[1])) == \
        pytest.approx(0.29, abs=1e-9)
    # the wall (x = 5 +- 0.1) inflated by 0.3: cells with |x - 5| < 0.4 and y < 3.5 are blocked
    col = (np.abs(xs - 5.0) < 0.4 - 1e-9)
    assert g.occ[(ys < 3.4)][:, col].all()
    assert not g.occ[(ys > 1.0) & (ys < 3.0)][:, (np.abs(xs - 5.0) > 0.41) & (xs > 1) & (xs < 6.2)].any()


def test_path_goes_around_wall_and_box_with_clearance():
    site = room_with_box()
    g = build_grid(site, 0.1, 0.3)
    path = plan_path(g, (1.0, 1.0), (9.0, 1.0))
    assert path is not None
    # continuous check at 1 cm: every point keeps >= 0.3 m - half a cell diagonal from every obstacle
    dense = np.concatenate([np.linspace(a, b, max(2, int(np.hypot(*(b - a)) / 0.01)))
                            for a, b in zip(path[:-1], path[1:])])
    clearance = obstacle_distance(site, dense[:, 0], dense[:, 1])
    assert clearance.min() >= 0.3 - 0.0708
    # it must pass above the wall's free end at y = 3.5
    assert dense[:, 1].max() > 3.5 + 0.3
    # near-optimal: the shortest route touches the inflated wall tip; compare with the straight-line bound
    tip_r = 0.1 + 0.3
    lower = math.hypot(4.0, 2.5 + tip_r) * 2 - 0.5
    assert lower < path_length(path) < lower + 1.5
    assert np.allclose(path[0], (1, 1)) and np.allclose(path[-1], (9, 1))


def test_astar_matches_dijkstra_on_random_grid():
    """Second implementation: plain Dijkstra with the same moves must give the same path cost."""
    import heapq
    rng = np.random.default_rng(5)
    occ = rng.random((30, 30)) < 0.25
    occ[0, 0] = occ[29, 29] = False
    g = OccupancyGrid(occ, 0.0, 0.0, 1.0)
    cells = astar(g, (0, 0), (29, 29))
    moves = [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)]
    dist = {(0, 0): 0.0}
    heap = [(0.0, (0, 0))]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > dist[(i, j)]:
            continue
        for di, dj in moves:
            ni, nj = i + di, j + dj
            if not g.free(ni, nj) or (di and dj and (occ[i + di, j] or occ[i, j + dj])):
                continue
            nd = d + math.hypot(di, dj)
            if nd < dist.get((ni, nj), math.inf):
                dist[(ni, nj)] = nd
                heapq.heappush(heap, (nd, (ni, nj)))
    if cells is None:
        assert (29, 29) not in dist
    else:
        cost = sum(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(cells[:-1], cells[1:]))
        assert cost == pytest.approx(dist[(29, 29)], abs=1e-9)


def test_unreachable_goal_returns_none():
    site = SiteMap(0, 0, 6, 6, walls=[Wall(3, 0, 3, 6, 0.2)])
    assert plan_path(build_grid(site, 0.1, 0.3), (1, 3), (5, 3)) is None


def test_replans_when_goal_moves():
    site = room_with_box()
    pp = PathPlanner(site, PlannerConfig(replan_goal_moved_m=0.3, replan_period_s=100))
    pp.update(0.0, (1, 1), (2, 5))
    pp.update(0.1, (1, 1), (2.1, 5))  # small move: kept
    assert pp.replans == 1
    p = pp.update(0.2, (1, 1), (3, 5))
    assert pp.replans == 2 and np.allclose(p[-1], (3, 5))
