"""Path planning on the known map: what the expert, the oracle and the layout checks plan with.

1. :func:`clearance_map`: a 5 cm grid over the world holding each cell's distance to the nearest
   box (capped at 1 m); cells closer than the inflation radius (:func:`inflation_radius`: robot
   half-width + margin, at least the footprint's half-diagonal so the robot can turn anywhere on
   the path) are occupied. :func:`add_box_clearance` adds one box (a moving obstacle's current
   pose) to a copy of such a map.
2. :func:`astar`: 8-connected A* from start to goal whose step cost grows near obstacles, so paths
   keep to the middle of free space instead of grazing the inflated boundary.
3. :func:`smooth_path`: Laplacian smoothing of the grid path that never moves a point into
   occupied space, then resampling every 5 cm.

:func:`plan_on_grid` / :func:`plan_path` chain the three and raise :class:`NoPathError` when the
goal cannot be reached. This module reads the scene geometry only (no layouts, no expert).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from .camera import RobotSpec, get_robot
from .geometry import points_to_rect_distance, polyline_arclengths
from .scene import World

GRID_RESOLUTION = 0.05  # m
CLEARANCE_CAP = 1.0  # m; beyond this the planner does not care how far obstacles are
DEFAULT_MARGIN = 0.1  # m added to the robot's half-width when inflating obstacles
PREFERRED_CLEARANCE = 0.35  # m beyond the inflation radius where the clearance cost vanishes


class NoPathError(RuntimeError):
    """No collision-free path from the start to the goal on this map (for this inflation)."""


@dataclass
class ClearanceMap:
    """Distance to the nearest box [m] on a grid; cell (row, col) has its centre at
    ``origin + (col, row) * resolution``."""

    clearance: np.ndarray  # (rows, cols)
    origin: np.ndarray  # (2,) world xy of cell (0, 0)'s centre
    resolution: float

    def to_cell(self, xy) -> tuple[int, int]:
        col, row = np.round((np.asarray(xy, dtype=np.float64) - self.origin) / self.resolution).astype(int)
        return int(np.clip(row, 0, self.clearance.shape[0] - 1)), int(
            np.clip(col, 0, self.clearance.shape[1] - 1)
        )

    def to_world(self, cells: np.ndarray) -> np.ndarray:
        """(K, 2) (row, col) -> (K, 2) world xy."""
        cells = np.asarray(cells, dtype=np.float64)
        return self.origin + cells[:, ::-1] * self.resolution

    def at(self, xy: np.ndarray) -> np.ndarray:
        """Clearance at world points (K, 2), bilinearly interpolated."""
        grid = (np.asarray(xy, dtype=np.float64) - self.origin) / self.resolution
        rows, cols = self.clearance.shape
        c = np.clip(grid[:, 0], 0, cols - 1.001)
        r = np.clip(grid[:, 1], 0, rows - 1.001)
        c0, r0 = np.floor(c).astype(int), np.floor(r).astype(int)
        fc, fr = c - c0, r - r0
        g = self.clearance
        top = g[r0, c0] * (1 - fc) + g[r0, c0 + 1] * fc
        bottom = g[r0 + 1, c0] * (1 - fc) + g[r0 + 1, c0 + 1] * fc
        return top * (1 - fr) + bottom * fr


def clearance_map(
    world: World, resolution: float = GRID_RESOLUTION, ignore_ids=(), cap: float = CLEARANCE_CAP
) -> ClearanceMap:
    """Distance from every grid cell to the nearest box (walls and obstacles, minus ``ignore_ids``),
    computed exactly per box inside a window of ``cap`` around it."""
    x_min, y_min, x_max, y_max = world.bounds()
    origin = np.array([x_min, y_min])
    cols = int(np.ceil((x_max - x_min) / resolution)) + 1
    rows = int(np.ceil((y_max - y_min) / resolution)) + 1
    clearance = np.full((rows, cols), cap)
    ignore = {int(i) for i in ignore_ids}
    for box in world.boxes:
        if box.object_id in ignore:
            continue
        reach = float(np.linalg.norm(box.half_size)) + cap
        c0 = max(int(np.floor((box.center[0] - reach - x_min) / resolution)), 0)
        c1 = min(int(np.ceil((box.center[0] + reach - x_min) / resolution)) + 1, cols)
        r0 = max(int(np.floor((box.center[1] - reach - y_min) / resolution)), 0)
        r1 = min(int(np.ceil((box.center[1] + reach - y_min) / resolution)) + 1, rows)
        if c0 >= c1 or r0 >= r1:
            continue
        xs = origin[0] + np.arange(c0, c1) * resolution
        ys = origin[1] + np.arange(r0, r1) * resolution
        points = np.stack(np.meshgrid(xs, ys), axis=-1)
        window = clearance[r0:r1, c0:c1]
        np.minimum(window, points_to_rect_distance(points, box.center, box.half_size, box.yaw), out=window)
    return ClearanceMap(clearance, origin, resolution)


def inflation_radius(spec: RobotSpec, margin: float = DEFAULT_MARGIN) -> float:
    """Obstacle inflation: half-width + margin, and never less than the half-diagonal (+1 cm), so
    the footprint is free in every orientation on the planned path."""
    return max(spec.width_m / 2 + margin, spec.half_diagonal + 0.01)


_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def astar(
    free: np.ndarray, step_cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]
) -> list[tuple[int, int]]:
    """8-connected A* on a grid. Moving into cell c costs (move length in cells) x step_cost[c]
    (step_cost >= 1, so the Euclidean heuristic is admissible). Diagonal moves may not cut an
    occupied corner. Returns the cells from start to goal, or [] if the goal is unreachable."""
    rows, cols = free.shape
    if not (free[start] and free[goal]):
        return []
    # Plain Python lists and flat indices: scalar numpy indexing would dominate the run time.
    is_free = free.ravel().tolist()
    cost_of = step_cost.ravel().tolist()
    start_i, goal_i = start[0] * cols + start[1], goal[0] * cols + goal[1]
    goal_r, goal_c = goal
    diagonal = math.sqrt(2.0)
    g = {start_i: 0.0}
    parent: dict[int, int] = {}
    frontier = [(math.hypot(start[0] - goal_r, start[1] - goal_c), 0.0, start_i)]
    closed = set()
    while frontier:
        _, cost, cell = heapq.heappop(frontier)
        if cell in closed:
            continue
        if cell == goal_i:
            path = [cell]
            while path[-1] in parent:
                path.append(parent[path[-1]])
            return [divmod(i, cols) for i in reversed(path)]
        closed.add(cell)
        r, c = divmod(cell, cols)
        for dr, dc in _NEIGHBOURS:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < rows and 0 <= nc < cols):
                continue
            n = nr * cols + nc
            if not is_free[n] or n in closed:
                continue
            if dr and dc and not (is_free[r * cols + nc] and is_free[nr * cols + c]):
                continue
            new_cost = cost + (diagonal if dr and dc else 1.0) * cost_of[n]
            if new_cost < g.get(n, math.inf):
                g[n] = new_cost
                parent[n] = cell
                heapq.heappush(frontier, (new_cost + math.hypot(nr - goal_r, nc - goal_c), new_cost, n))
    return []


def resample_polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    """Points every ``spacing`` metres along a polyline (the last point kept)."""
    arcs = polyline_arclengths(points)
    if arcs[-1] < 1e-9:
        return points[:1].copy()
    samples = np.append(np.arange(0.0, arcs[-1], spacing), arcs[-1])
    return np.stack([np.interp(samples, arcs, points[:, 0]), np.interp(samples, arcs, points[:, 1])], axis=1)


def smooth_path(
    points: np.ndarray, grid: ClearanceMap, min_clearance: float, iterations: int = 60, rate: float = 0.5
) -> np.ndarray:
    """Laplacian smoothing (endpoints fixed) that rejects any move ending closer than
    ``min_clearance`` to an obstacle, then resampling every ``grid.resolution``."""
    path = resample_polyline(points, grid.resolution)
    for _ in range(iterations):
        if len(path) < 3:
            break
        target = path.copy()
        target[1:-1] += rate * ((path[:-2] + path[2:]) / 2 - path[1:-1])
        ok = grid.at(target) > min_clearance
        path = np.where(ok[:, None], target, path)
    return resample_polyline(path, grid.resolution)


def add_box_clearance(grid: ClearanceMap, box, cap: float = CLEARANCE_CAP) -> ClearanceMap:
    """A copy of ``grid`` that also keeps clear of ``box`` (a :class:`~.scene.Box` at its current
    pose): how the expert re-plans around the moving obstacle without rebuilding the static map."""
    rows, cols = grid.clearance.shape
    reach = float(np.linalg.norm(box.half_size)) + cap
    lo = np.floor((box.center - reach - grid.origin) / grid.resolution).astype(int)
    hi = np.ceil((box.center + reach - grid.origin) / grid.resolution).astype(int) + 1
    c0, r0 = max(lo[0], 0), max(lo[1], 0)
    c1, r1 = min(hi[0], cols), min(hi[1], rows)
    clearance = grid.clearance.copy()
    if c0 < c1 and r0 < r1:
        xs = grid.origin[0] + np.arange(c0, c1) * grid.resolution
        ys = grid.origin[1] + np.arange(r0, r1) * grid.resolution
        distance = points_to_rect_distance(
            np.stack(np.meshgrid(xs, ys), axis=-1), box.center, box.half_size, box.yaw
        )
        np.minimum(clearance[r0:r1, c0:c1], distance, out=clearance[r0:r1, c0:c1])
    return ClearanceMap(clearance, grid.origin, grid.resolution)


def plan_on_grid(grid: ClearanceMap, start_xy, goal_xy, inflation: float) -> np.ndarray:
    """Smoothed path (K, 2), points one grid cell apart, from ``start_xy`` to ``goal_xy`` keeping
    more than ``inflation`` from every obstacle. Raises :class:`NoPathError` if there is none."""
    free = grid.clearance > inflation
    # Cost 1 far from obstacles, rising quadratically to 1 + 8 at the inflation boundary.
    closeness = np.clip((inflation + PREFERRED_CLEARANCE - grid.clearance) / PREFERRED_CLEARANCE, 0.0, 1.0)
    step_cost = 1.0 + 8.0 * closeness**2
    start, goal = _nearest_free(grid, free, start_xy), _nearest_free(grid, free, goal_xy)
    cells = astar(free, step_cost, start, goal)
    if not cells:
        raise NoPathError(
            f"no collision-free path from {np.round(start_xy, 2)} to {np.round(goal_xy, 2)} (inflation {inflation:.2f} m)"
        )
    points = np.vstack(
        [
            np.asarray(start_xy, dtype=np.float64)[None],
            grid.to_world(np.array(cells))[1:-1],
            np.asarray(goal_xy, dtype=np.float64)[None],
        ]
    )
    return smooth_path(points, grid, inflation)


def plan_path(
    world: World,
    start_xy,
    goal_xy,
    robot: RobotSpec | str = "robomaster",
    *,
    margin: float = DEFAULT_MARGIN,
    resolution: float = GRID_RESOLUTION,
    ignore_ids=(),
) -> np.ndarray:
    """Smoothed collision-free path (K, 2) for the robot centre from ``start_xy`` to ``goal_xy``,
    points 5 cm apart, on the map of all boxes but ``ignore_ids``. Raises :class:`NoPathError` if
    no path exists."""
    spec = get_robot(robot)
    return plan_on_grid(
        clearance_map(world, resolution, ignore_ids), start_xy, goal_xy, inflation_radius(spec, margin)
    )


def _nearest_free(grid: ClearanceMap, free: np.ndarray, xy) -> tuple[int, int]:
    cell = grid.to_cell(xy)
    if free[cell]:
        return cell
    rows, cols = np.nonzero(free)
    if len(rows) == 0:
        raise NoPathError("the map has no free cell")
    nearest = int(np.argmin((rows - cell[0]) ** 2 + (cols - cell[1]) ** 2))
    return int(rows[nearest]), int(cols[nearest])
