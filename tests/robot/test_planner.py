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


def _walled_in_goal(L: float, res: float):
    """An L x L m site with a closed 4 x 4 m room in its middle: its centre is a valid point no path reaches."""
    c = L / 2
    walls = [Wall(c - 2, c - 2, c + 2, c - 2, 0.2), Wall(c + 2, c - 2, c + 2, c + 2, 0.2),
             Wall(c + 2, c + 2, c - 2, c + 2, 0.2), Wall(c - 2, c + 2, c - 2, c - 2, 0.2)]
    return build_grid(SiteMap(0, 0, L, L, walls=walls), res, 0.4), (c, c)


def test_the_node_budget_bounds_an_absurd_but_valid_plan():
    """A goal inside a closed room of a 200 x 200 m site: unbounded, A* expands every reachable cell before
    it knows; with a budget it stops at exactly the budget and answers "no path within budget"."""
    from agents.robot.planner import PlanStats
    g, goal = _walled_in_goal(200.0, 0.5)
    free_cells = int((~g.occ).sum())
    unbounded = PlanStats()
    assert plan_path(g, (1.0, 1.0), goal, PlannerConfig(resolution_m=0.5, max_expansions=10 ** 7, max_plan_s=60),
                     unbounded) is None
    assert unbounded.reason == "unreachable" and unbounded.expanded > 0.9 * free_cells - 16 * 16
    budget = 20_000
    assert unbounded.expanded > 5 * budget  # the request is absurd for this budget
    st = PlanStats()
    assert plan_path(g, (1.0, 1.0), goal, PlannerConfig(resolution_m=0.5, max_expansions=budget, max_plan_s=60),
                     st) is None
    print(f"planner: unbounded {unbounded.expanded} nodes in {unbounded.seconds:.2f} s; budget {budget}: "
          f"{st.expanded} nodes in {st.seconds:.3f} s")
    assert st.reason == "budget" and st.expanded == budget
    # a reachable goal under the same budget is still planned
    ok = PlanStats()
    path = plan_path(g, (1.0, 1.0), (30.0, 20.0), PlannerConfig(resolution_m=0.5, max_expansions=budget), ok)
    assert path is not None and ok.reason == "" and ok.expanded <= budget
    assert np.allclose(path[-1], (30.0, 20.0))


def test_the_time_budget_stops_a_plan_and_the_planner_says_why():
    from agents.robot.behaviours import Behaviours
    from agents.robot.planner import PlanStats
    g, goal = _walled_in_goal(200.0, 0.5)
    st = PlanStats()
    assert plan_path(g, (1.0, 1.0), goal, PlannerConfig(resolution_m=0.5, max_expansions=10 ** 7, max_plan_s=1e-4),
                     st) is None
    assert st.reason == "budget" and st.extra["time_budget_s"] == 1e-4 and st.expanded < 150_000
    # the behaviour's failure names the budget
    site = SiteMap(0, 0, 200, 200, walls=[Wall(98, 98, 102, 98, 0.2), Wall(102, 98, 102, 102, 0.2),
                                          Wall(102, 102, 98, 102, 0.2), Wall(98, 102, 98, 98, 0.2)])
    pp = PathPlanner(site, PlannerConfig(resolution_m=0.5, max_expansions=5000))
    beh = Behaviours(pp)
    from agents.robot.behaviours import TrackView
    beh.on_track(TrackView(9, 0.0, np.array([1.0, 1.0, 0, 0]), "confirmed", 0.0))
    beh.goto_point((100.0, 100.0))
    beh.step(0.0, np.array([1.0, 1.0, 0.0]))
    assert beh.status.state == "failed" and "no path within budget (5000 nodes)" in beh.status.detail, beh.status
    assert pp.over_budget == 1 and pp.last.expanded == 5000


@pytest.mark.parametrize("x,y", [(1e308, 0.0), (-1e308, 1e308), (float("nan"), 1.0), (float("inf"), 1.0),
                                 (1e15, 1e15), (3e9, 2.0)])
def test_far_or_non_finite_points_are_in_no_cell(x, y):
    g = build_grid(room_with_box(), 0.1, 0.3)
    i, j = g.cell(x, y)
    assert not g.inside(i, j) and not g.free(i, j) and not g.free_point(x, y)
    assert g.nearest_free(i, j) is None
    assert not g.segment_free((1.0, 1.0), (x, y))
    from agents.robot.planner import PlanStats
    st = PlanStats()
    assert plan_path(g, (1.0, 1.0), (x, y), stats=st) is None and st.reason == "no_free_cell"
    assert plan_path(g, (x, y), (1.0, 1.0), stats=st) is None


def test_smoothing_is_bounded_and_keeps_the_path_free():
    from agents.robot.planner import PlanStats
    site = room_with_box()
    g = build_grid(site, 0.1, 0.3)
    full = plan_path(g, (1.0, 1.0), (9.0, 1.0))
    cells = astar(g, g.cell(1.0, 1.0), g.cell(9.0, 1.0))
    pts = np.array([g.centre(i, j) for i, j in cells])
    from agents.robot.planner import smooth_path
    st = PlanStats()
    cheap = smooth_path(g, pts, max_samples=1000, stats=st)
    assert st.smooth_samples <= 1000 + 4 * int(math.hypot(10, 6) / 0.1) + 2  # at most one segment beyond
    assert len(full) <= len(cheap) <= len(pts)
    assert np.allclose(cheap[0], pts[0]) and np.allclose(cheap[-1], pts[-1])
    assert all(g.segment_free(tuple(a), tuple(b)) for a, b in zip(cheap[:-1], cheap[1:]))
