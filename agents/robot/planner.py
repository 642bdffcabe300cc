"""Path planning for the robot: occupancy grid from the site map, 8-connected A*, line-of-sight smoothing.

The storage room of the paper has "piles of boxes [whose position] can change day after day" (002 Sec. 1), so the
grid is rebuilt from the current site map (walls and boxes) and every obstacle is inflated by the robot radius
(+ a margin): the robot is then a point on the grid. A cell is blocked when the exact Euclidean distance from its
centre to any wall segment (minus half the wall thickness) or any box rectangle is below the inflation radius.

Grid convention: ``occ[i, j]`` is the cell with centre ``(x0 + (j + 0.5) res, y0 + (i + 0.5) res)``; row ``i``
runs along y, column ``j`` along x.

Every plan is bounded (``PlannerConfig.max_expansions`` A* nodes, ``max_plan_s`` wall seconds, and at most
``max_smooth_samples`` line-of-sight samples for the smoothing): beyond the budget the planner answers "no path
within budget" (``PlanStats.reason == "budget"``) instead of searching on, so no request - however absurd - holds
the control loop. Points are compared with the grid's extent before any arithmetic on them: a coordinate far
outside (1e308, NaN) lies in no cell and never reaches ``int(floor(...))``.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.robot.interface import Box, SiteMap, Wall  # the site map the senses give (re-exported here)

SQRT2 = math.sqrt(2.0)


class PlannerConfig(BaseModel):
    """Occupancy-grid and replanning settings."""

    model_config = ConfigDict(extra="forbid")
    resolution_m: float = Field(0.1, gt=0, le=1.0, description="grid cell size")
    robot_radius_m: float = Field(0.25, gt=0, description="robot footprint radius, obstacles inflated by it")
    margin_m: float = Field(0.15, ge=0, description="extra clearance on the inflation: >= res/sqrt2 (cell centres) + pose error")
    replan_goal_moved_m: float = Field(0.3, gt=0, description="replan when the goal moved farther than this")
    replan_period_s: float = Field(2.0, gt=0, description="replan at least this often while following a path")
    max_expansions: int = Field(100_000, ge=100, le=50_000_000,
                                description="A* nodes expanded per plan at most; beyond: 'no path within budget'")
    max_plan_s: float = Field(0.5, gt=0, le=60.0, description="wall time per plan at most (A* checks it every "
                              "1024 nodes); beyond: 'no path within budget'")
    max_smooth_samples: int = Field(2_000_000, ge=1000, description="line-of-sight samples per path smoothing at "
                                    "most; beyond, the rest of the path is kept unsmoothed (still collision-free)")


# a coordinate is turned into a cell index only within this many cells of the grid (farther: no cell)
_FAR_CELLS = 1 << 30
_OUTSIDE = -(1 << 31)


@dataclass
class PlanStats:
    """What one plan cost: A* nodes expanded, smoothing samples, and why it ended without a path
    (``"unreachable"``, ``"budget"``, ``"no_free_cell"``; ``""`` when a path was found)."""

    expanded: int = 0
    smooth_samples: int = 0
    reason: str = ""
    budget_nodes: int = 0
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def _index(v: float, origin: float, res: float) -> int:
    """floor((v - origin) / res) for a coordinate near the grid; an outside sentinel for a far or non-finite one
    (compared before any arithmetic: |v| up to 1e308 never overflows)."""
    if not (isinstance(v, (int, float)) and math.isfinite(v)) or abs(v) > 1e15 or abs(origin) > 1e15:
        return _OUTSIDE
    f = (v - origin) / res
    if not math.isfinite(f) or abs(f) > _FAR_CELLS:
        return _OUTSIDE
    return int(math.floor(f))


def point_segment_distance(px: np.ndarray, py: np.ndarray, w: Wall) -> np.ndarray:
    """Distance (m) from points (any shape) to the segment of wall ``w`` (its centre line)."""
    ax, ay, bx, by = w.x0_m, w.y0_m, w.x1_m, w.y1_m
    dx, dy = bx - ax, by - ay
    L2 = dx * dx + dy * dy
    t = np.zeros_like(px) if L2 == 0 else np.clip(((px - ax) * dx + (py - ay) * dy) / L2, 0.0, 1.0)
    return np.hypot(px - (ax + t * dx), py - (ay + t * dy))


def point_box_distance(px: np.ndarray, py: np.ndarray, b: Box) -> np.ndarray:
    """Distance (m) from points to rectangle ``b`` (0 inside)."""
    c, s = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
    lx = c * (px - b.cx_m) + s * (py - b.cy_m)
    ly = -s * (px - b.cx_m) + c * (py - b.cy_m)
    ex = np.maximum(np.abs(lx) - b.width_m / 2, 0.0)
    ey = np.maximum(np.abs(ly) - b.depth_m / 2, 0.0)
    return np.hypot(ex, ey)


def obstacle_distance(site: SiteMap, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Clearance (m) from points to the nearest wall surface or box (inf when the site has no obstacle)."""
    d = np.full(np.shape(px), np.inf)
    for w in site.walls:
        d = np.minimum(d, point_segment_distance(px, py, w) - w.thickness_m / 2)
    for b in site.boxes:
        d = np.minimum(d, point_box_distance(px, py, b))
    return d


@dataclass
class OccupancyGrid:
    """Boolean grid ``occ`` (ny, nx), True = blocked for the robot centre; origin ``(x0_m, y0_m)``, cell ``res_m``."""

    occ: np.ndarray
    x0_m: float
    y0_m: float
    res_m: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.occ.shape

    def cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        """(row, col) of the cell containing a point (may be outside the grid; a point farther than 2^30 cells,
        or not finite, gets an outside sentinel cell)."""
        return _index(float(y_m), self.y0_m, self.res_m), _index(float(x_m), self.x0_m, self.res_m)

    def contains(self, x_m: float, y_m: float) -> bool:
        """True when the point lies on the grid (finite, inside its extent): a comparison, no arithmetic."""
        ny, nx = self.occ.shape
        return (math.isfinite(x_m) and math.isfinite(y_m)
                and self.x0_m <= x_m <= self.x0_m + nx * self.res_m and self.y0_m <= y_m <= self.y0_m + ny * self.res_m)

    def centre(self, i: int, j: int) -> tuple[float, float]:
        """Site coordinates (x_m, y_m) of the centre of cell (row i, col j)."""
        return self.x0_m + (j + 0.5) * self.res_m, self.y0_m + (i + 0.5) * self.res_m

    def inside(self, i: int, j: int) -> bool:
        return 0 <= i < self.occ.shape[0] and 0 <= j < self.occ.shape[1]

    def free(self, i: int, j: int) -> bool:
        return self.inside(i, j) and not self.occ[i, j]

    def free_point(self, x_m: float, y_m: float) -> bool:
        return self.free(*self.cell(x_m, y_m))

    def segment_free(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """True when every point of the segment a->b lies in a free cell (sampled at res/4). A segment with an end
        off the grid is not free (checked first: the sample count stays bounded by the grid's diagonal)."""
        if not (self.contains(float(a[0]), float(a[1])) and self.contains(float(b[0]), float(b[1]))):
            return False
        n = max(2, int(math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / (self.res_m / 4))) + 1)
        xs, ys = np.linspace(a[0], b[0], n), np.linspace(a[1], b[1], n)
        i = np.floor((ys - self.y0_m) / self.res_m).astype(int)
        j = np.floor((xs - self.x0_m) / self.res_m).astype(int)
        ny, nx = self.occ.shape
        if np.any((i < 0) | (i >= ny) | (j < 0) | (j >= nx)):
            return False
        return not bool(np.any(self.occ[i, j]))

    def nearest_free(self, i: int, j: int, max_radius_cells: int = 50) -> tuple[int, int] | None:
        """The free cell closest (Euclidean, in cells) to (i, j), or None within ``max_radius_cells``."""
        if self.free(i, j):
            return i, j
        ny, nx = self.occ.shape
        if not (-max_radius_cells <= i < ny + max_radius_cells and -max_radius_cells <= j < nx + max_radius_cells):
            return None
        i0, i1 = max(0, i - max_radius_cells), min(ny, i + max_radius_cells + 1)
        j0, j1 = max(0, j - max_radius_cells), min(nx, j + max_radius_cells + 1)
        if i0 >= i1 or j0 >= j1:
            return None
        sub = ~self.occ[i0:i1, j0:j1]
        if not sub.any():
            return None
        ii, jj = np.nonzero(sub)
        k = int(np.argmin((ii + i0 - i) ** 2 + (jj + j0 - j) ** 2))
        return int(ii[k] + i0), int(jj[k] + j0)


def build_grid(site: SiteMap, resolution_m: float, inflate_m: float) -> OccupancyGrid:
    """Occupancy grid of ``site``: a cell is blocked when its centre is closer than ``inflate_m`` to an obstacle.

    Cells outside the site rectangle do not exist; the site border itself counts as a wall (a cell centre closer
    than ``inflate_m`` to the border is blocked).
    """
    nx = max(1, int(math.ceil((site.x_max_m - site.x_min_m) / resolution_m)))
    ny = max(1, int(math.ceil((site.y_max_m - site.y_min_m) / resolution_m)))
    xs = site.x_min_m + (np.arange(nx) + 0.5) * resolution_m
    ys = site.y_min_m + (np.arange(ny) + 0.5) * resolution_m
    px, py = np.meshgrid(xs, ys)
    d = obstacle_distance(site, px, py)
    border = np.minimum.reduce([px - site.x_min_m, site.x_max_m - px, py - site.y_min_m, site.y_max_m - py])
    occ = (d < inflate_m) | (border < inflate_m)
    return OccupancyGrid(occ=occ, x0_m=site.x_min_m, y0_m=site.y_min_m, res_m=resolution_m)


_NEIGHBOURS = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
               (-1, -1, SQRT2), (-1, 1, SQRT2), (1, -1, SQRT2), (1, 1, SQRT2)]


def astar(grid: OccupancyGrid, start: tuple[int, int], goal: tuple[int, int], max_expansions: int | None = None,
          max_s: float | None = None, stats: PlanStats | None = None) -> list[tuple[int, int]] | None:
    """Shortest 8-connected path of cells from ``start`` to ``goal`` (both free), or None when unreachable.

    Step costs 1 (orthogonal) and sqrt(2) (diagonal, only when both orthogonal neighbours are free: no corner
    cutting); the octile distance is the admissible, consistent heuristic.

    Budget: at most ``max_expansions`` nodes are expanded (and, checked every 1024 nodes, at most ``max_s``
    seconds); beyond it the search stops and returns None with ``stats.reason = "budget"`` ("no path within
    budget"), whatever the goal. ``stats`` (optional) receives the count of expanded nodes.
    """
    st = stats if stats is not None else PlanStats()
    st.budget_nodes = max_expansions or 0
    if not (grid.free(*start) and grid.free(*goal)):
        st.reason = "no_free_cell"
        return None
    t_end = None if max_s is None else time.monotonic() + max_s
    occ = grid.occ
    ny, nx = occ.shape

    def h(c: tuple[int, int]) -> float:
        di, dj = abs(c[0] - goal[0]), abs(c[1] - goal[1])
        return (di + dj) + (SQRT2 - 2.0) * min(di, dj)

    g = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(h(start), 0.0, start)]
    closed: set[tuple[int, int]] = set()
    while heap:
        _, gc, c = heapq.heappop(heap)
        if c in closed:
            continue
        if c == goal:
            path = [c]
            while c in parent:
                c = parent[c]
                path.append(c)
            return path[::-1]
        if max_expansions is not None and st.expanded >= max_expansions:
            st.reason = "budget"
            return None
        if t_end is not None and (st.expanded & 1023) == 1023 and time.monotonic() > t_end:
            st.reason = "budget"
            st.extra["time_budget_s"] = max_s
            return None
        st.expanded += 1
        closed.add(c)
        ci, cj = c
        for di, dj, cost in _NEIGHBOURS:
            ni, nj = ci + di, cj + dj
            if not (0 <= ni < ny and 0 <= nj < nx) or occ[ni, nj]:
                continue
            if di and dj and (occ[ci + di, cj] or occ[ci, cj + dj]):
                continue
            n = (ni, nj)
            ng = gc + cost
            if ng < g.get(n, math.inf):
                g[n] = ng
                parent[n] = c
                heapq.heappush(heap, (ng + h(n), ng, n))
    st.reason = "unreachable"
    return None


def smooth_path(grid: OccupancyGrid, pts: np.ndarray, max_samples: int | None = None,
                stats: PlanStats | None = None) -> np.ndarray:
    """Line-of-sight shortcut ("string pulling"): keep a point only when the next ones are not all visible.

    ``pts`` (N, 2) site metres; returns (M, 2) with M <= N, same first and last point, every segment free.
    Bounded: once ``max_samples`` line-of-sight samples (res/4 apart) are spent, the remaining points are kept as
    they are (consecutive cell centres: free segments), so the cost is bounded whatever the path's length.
    """
    if len(pts) <= 2:
        return pts.copy()
    st = stats if stats is not None else PlanStats()
    step = grid.res_m / 4
    out = [pts[0]]
    k = 0
    while k < len(pts) - 1:
        nxt = k + 1
        for m in range(len(pts) - 1, k + 1, -1):
            if max_samples is not None and st.smooth_samples >= max_samples:
                break
            st.smooth_samples += int(math.hypot(*(pts[m] - pts[k])) / step) + 2
            if grid.segment_free(tuple(pts[k]), tuple(pts[m])):
                nxt = m
                break
        out.append(pts[nxt])
        k = nxt
    return np.array(out)


def path_length(pts: np.ndarray) -> float:
    """Length (m) of a polyline (N, 2)."""
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T))) if len(pts) > 1 else 0.0


def plan_path(grid: OccupancyGrid, start_xy: tuple[float, float], goal_xy: tuple[float, float],
              cfg: PlannerConfig | None = None, stats: PlanStats | None = None) -> np.ndarray | None:
    """Smoothed collision-free path (M, 2) from ``start_xy`` to ``goal_xy`` (site metres), or None.

    A start or goal inside an inflated obstacle is moved to the nearest free cell (the robot may have drifted
    into the margin; a person may stand next to a box). The first point is the true start, the last the goal
    (or its nearest free cell centre). ``cfg`` gives the budget (default ``PlannerConfig()``); ``stats`` receives
    its use and, for None, the reason (``no_free_cell``: start or goal off the grid or walled in; ``unreachable``;
    ``budget``: no path within the budget).
    """
    cfg = cfg or PlannerConfig()
    st = stats if stats is not None else PlanStats()
    t0 = time.monotonic()
    try:
        return _plan_path(grid, start_xy, goal_xy, cfg, st)
    finally:
        st.seconds = time.monotonic() - t0


def _plan_path(grid: OccupancyGrid, start_xy: tuple[float, float], goal_xy: tuple[float, float],
               cfg: PlannerConfig, st: PlanStats) -> np.ndarray | None:
    s = grid.nearest_free(*grid.cell(*start_xy))
    gcell = grid.cell(*goal_xy)
    g = grid.nearest_free(*gcell)
    if s is None or g is None:
        st.reason = "no_free_cell"
        return None
    cells = astar(grid, s, g, cfg.max_expansions, cfg.max_plan_s, st)
    if cells is None:
        return None
    pts = np.array([grid.centre(i, j) for i, j in cells], dtype=float)
    pts[0] = start_xy if grid.free_point(*start_xy) else pts[0]
    if g == gcell and grid.free_point(*goal_xy):
        pts[-1] = goal_xy
    if not grid.free_point(*start_xy):
        pts = np.vstack([np.asarray(start_xy, dtype=float), pts])
        return np.vstack([pts[:1], smooth_path(grid, pts[1:], cfg.max_smooth_samples, st)])
    return smooth_path(grid, pts, cfg.max_smooth_samples, st)


class PathPlanner:
    """Keeps the current path and replans when the goal moves, the period elapses, or the map changes."""

    def __init__(self, site: SiteMap, cfg: PlannerConfig | None = None):
        self.cfg = cfg or PlannerConfig()
        self.set_site(site)
        self.path: np.ndarray | None = None
        self.goal: np.ndarray | None = None
        self._t_plan = -math.inf
        self.replans = 0
        self.last: PlanStats = PlanStats()  # the cost (and the reason of a failure) of the last plan
        self.over_budget = 0  # plans that ended "no path within budget"

    def set_site(self, site: SiteMap) -> None:
        """Rebuild the grid (boxes moved); forces a replan."""
        self.site = site
        self.grid = build_grid(site, self.cfg.resolution_m, self.cfg.robot_radius_m + self.cfg.margin_m)
        self.path = None

    def update(self, t_s: float, start_xy: tuple[float, float], goal_xy: tuple[float, float]) -> np.ndarray | None:
        """The path to follow now (M, 2) from the current position, replanning if needed; None if no path."""
        goal = np.asarray(goal_xy, dtype=float)
        need = (self.path is None or self.goal is None
                or float(np.hypot(*(goal - self.goal))) > self.cfg.replan_goal_moved_m
                or t_s - self._t_plan > self.cfg.replan_period_s)
        if need:
            self.last = PlanStats()
            self.path = plan_path(self.grid, (float(start_xy[0]), float(start_xy[1])), (float(goal[0]), float(goal[1])),
                                  self.cfg, self.last)
            self.over_budget += self.last.reason == "budget"
            self.goal = goal
            self._t_plan = t_s
            self.replans += 1
        return self.path

    def reset(self) -> None:
        self.path, self.goal, self._t_plan = None, None, -math.inf

    def failure(self) -> str:
        """Why the last plan gave no path, in words (empty when it gave one)."""
        st = self.last
        if st.reason == "budget":
            if "time_budget_s" in st.extra:
                return f"no path within budget ({st.extra['time_budget_s']:g} s, {st.expanded} nodes)"
            return f"no path within budget ({st.budget_nodes} nodes)"
        return {"unreachable": "unreachable", "no_free_cell": "no free cell at the start or the goal"}.get(st.reason, "")
