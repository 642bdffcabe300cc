"""Path planning for the robot: occupancy grid from the site map, 8-connected A*, line-of-sight smoothing.

The storage room of the paper has "piles of boxes [whose position] can change day after day" (002 Sec. 1), so the
grid is rebuilt from the current site map (walls and boxes) and every obstacle is inflated by the robot radius
(+ a margin): the robot is then a point on the grid. A cell is blocked when the exact Euclidean distance from its
centre to any wall segment (minus half the wall thickness) or any box rectangle is below the inflation radius.

Grid convention: ``occ[i, j]`` is the cell with centre ``(x0 + (j + 0.5) res, y0 + (i + 0.5) res)``; row ``i``
runs along y, column ``j`` along x.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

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
        """(row, col) of the cell containing a point (may be outside the grid)."""
        return int(math.floor((y_m - self.y0_m) / self.res_m)), int(math.floor((x_m - self.x0_m) / self.res_m))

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
        """True when every point of the segment a->b lies in a free cell (sampled at res/4)."""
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


def astar(grid: OccupancyGrid, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
    """Shortest 8-connected path of cells from ``start`` to ``goal`` (both free), or None when unreachable.

    Step costs 1 (orthogonal) and sqrt(2) (diagonal, only when both orthogonal neighbours are free: no corner
    cutting); the octile distance is the admissible, consistent heuristic.
    """
    if not (grid.free(*start) and grid.free(*goal)):
        return None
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
    return None


def smooth_path(grid: OccupancyGrid, pts: np.ndarray) -> np.ndarray:
    """Line-of-sight shortcut ("string pulling"): keep a point only when the next ones are not all visible.

    ``pts`` (N, 2) site metres; returns (M, 2) with M <= N, same first and last point, every segment free.
    """
    if len(pts) <= 2:
        return pts.copy()
    out = [pts[0]]
    k = 0
    while k < len(pts) - 1:
        nxt = k + 1
        for m in range(len(pts) - 1, k + 1, -1):
            if grid.segment_free(tuple(pts[k]), tuple(pts[m])):
                nxt = m
                break
        out.append(pts[nxt])
        k = nxt
    return np.array(out)


def path_length(pts: np.ndarray) -> float:
    """Length (m) of a polyline (N, 2)."""
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T))) if len(pts) > 1 else 0.0


def plan_path(grid: OccupancyGrid, start_xy: tuple[float, float], goal_xy: tuple[float, float]) -> np.ndarray | None:
    """Smoothed collision-free path (M, 2) from ``start_xy`` to ``goal_xy`` (site metres), or None.

    A start or goal inside an inflated obstacle is moved to the nearest free cell (the robot may have drifted
    into the margin; a person may stand next to a box). The first point is the true start, the last the goal
    (or its nearest free cell centre).
    """
    s = grid.nearest_free(*grid.cell(*start_xy))
    gcell = grid.cell(*goal_xy)
    g = grid.nearest_free(*gcell)
    if s is None or g is None:
        return None
    cells = astar(grid, s, g)
    if cells is None:
        return None
    pts = np.array([grid.centre(i, j) for i, j in cells], dtype=float)
    pts[0] = start_xy if grid.free_point(*start_xy) else pts[0]
    if g == gcell and grid.free_point(*goal_xy):
        pts[-1] = goal_xy
    if not grid.free_point(*start_xy):
        pts = np.vstack([np.asarray(start_xy, dtype=float), pts])
        return np.vstack([pts[:1], smooth_path(grid, pts[1:])])
    return smooth_path(grid, pts)


class PathPlanner:
    """Keeps the current path and replans when the goal moves, the period elapses, or the map changes."""

    def __init__(self, site: SiteMap, cfg: PlannerConfig | None = None):
        self.cfg = cfg or PlannerConfig()
        self.set_site(site)
        self.path: np.ndarray | None = None
        self.goal: np.ndarray | None = None
        self._t_plan = -math.inf
        self.replans = 0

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
            self.path = plan_path(self.grid, (float(start_xy[0]), float(start_xy[1])), (float(goal[0]), float(goal[1])))
            self.goal = goal
            self._t_plan = t_s
            self.replans += 1
        return self.path

    def reset(self) -> None:
        self.path, self.goal, self._t_plan = None, None, -math.inf
