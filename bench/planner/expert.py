"""Expert recovery paths: A* on the inflated occupancy grid to a viewpoint that sees the target.

Goal set: free cells of the inflated grid whose distance to the target is in
[d_min, d_max] and that have a line of sight to the target on the raw grid. One A* search with a goal
set (terminal cost ``w * |d - d_star|``, admissible heuristic ``max(0, |cell - target| - d_max)``) finds
the cheapest path, which is then string-pulled (``sim.astar.simplify``) on the inflated grid.
With ``comfort_weight`` > 0 every move also pays for passing near obstacles: its length is multiplied
by ``1 + comfort_weight * max(0, 1 - d / comfort_m)``, d the distance (m) of the cell to the nearest
obstacle, and the string pulling keeps the clearance the search bought (a shortcut may not come
nearer than min(comfort_m, the clearance of the stretch it replaces at the same fraction of its
length)). Paths then run down the middle of gaps and round corners at a distance where there is
room, instead of grazing the inflated obstacles. ``comfort_tube_m`` keeps the priced search within
a tube round the shortest path, i.e. on its route.
Pure numpy (search: `sim.astar.astar_to_goals`); blocking, ~10-100 ms per call on a 12 m room at 0.1 m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from algorithms.planning.geometry import resample_polyline, world_to_body
from sim.astar import Cell, astar_to_goals, simplify
from sim.occupancy import OccupancyGrid, obstacle_distance



@dataclass(frozen=True)
class ExpertConfig:
    """Expert settings.

    Attributes:
        drone_radius_m: obstacles are inflated by this (plus ``clearance_m``) for planning.
        clearance_m: extra safety margin.
        d_star: desired viewing distance (m); d_min/d_max: accepted goal distances (m).
        distance_weight: terminal cost per metre of |d - d_star|, in metres of path.
        min_path_m / max_path_m: expert paths outside this length are rejected.
        los_margin_m: the goal's line of sight to the target must clear obstacles by this much
            (robust to rounding when the path is stored and re-expressed).
        comfort_m: distance from obstacles (m) beyond which a move costs only its length.
        comfort_weight: extra cost per metre of a move right at an obstacle (0: shortest paths,
            the expert of data set version 1).
        comfort_tube_m: > 0: the clearance-priced search may only use cells within this distance (m)
            of the shortest path, so it keeps that path's route (through a gap stays through the gap)
            and only moves it off the obstacles; 0: it may choose another route.
    """

    drone_radius_m: float = 0.15
    clearance_m: float = 0.15
    d_star: float = 2.5
    d_min: float = 2.0
    d_max: float = 3.0
    distance_weight: float = 2.0
    min_path_m: float = 0.5
    max_path_m: float = 12.0
    los_margin_m: float = 0.1
    comfort_m: float = 0.8
    comfort_weight: float = 0.0
    comfort_tube_m: float = 0.0

    def __post_init__(self) -> None:
        if not 0 < self.d_min <= self.d_star <= self.d_max:
            raise ValueError(f"need 0 < d_min <= d_star <= d_max, got {self.d_min}, {self.d_star}, {self.d_max}")
        if self.drone_radius_m < 0 or self.clearance_m < 0:
            raise ValueError(f"drone_radius_m/clearance_m must be >= 0, got {self.drone_radius_m}, {self.clearance_m}")
        if not self.comfort_m > 0 or self.comfort_weight < 0 or self.comfort_tube_m < 0:
            raise ValueError(f"need comfort_m > 0, comfort_weight >= 0 and comfort_tube_m >= 0, got "
                             f"{self.comfort_m}, {self.comfort_weight}, {self.comfort_tube_m}")

    def step_cost(self, distance_m: np.ndarray) -> np.ndarray | None:
        """(rows, cols) metres to the nearest obstacle (``OccupancyGrid.distance_m``) -> the comfort
        term's move-length multipliers >= 1, or None when it is off."""
        if self.comfort_weight == 0:
            return None
        d = np.asarray(distance_m, dtype=np.float64)
        return 1.0 + self.comfort_weight * np.clip(1.0 - d / self.comfort_m, 0.0, 1.0)


@dataclass(frozen=True)
class ExpertPath:
    """points_world: (N, 2) world metres from the tracker's position to the goal (string-pulled);
    goal_distance: metres from the goal to the target; length_m: path length."""

    points_world: np.ndarray
    goal_distance: float
    length_m: float

    def waypoints_body(self, pose: np.ndarray, horizon: int) -> np.ndarray:
        """The planner's training target: (horizon, 2) float64 body-frame metres of ``pose``
        (x, y, yaw), equally spaced in arc length, start (0, 0) implied (``resample_polyline``)."""
        return resample_polyline(world_to_body(self.points_world, pose), horizon)


def segments_free(occupied: np.ndarray, grid: OccupancyGrid, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Vectorised line-of-sight: (K, 2) starts, (2,) or (K, 2) ends (world m) -> (K,) bool free.

    Samples every half cell; a sample outside the grid counts as blocked.
    """
    a = np.asarray(a, float).reshape(-1, 2)
    b = np.broadcast_to(np.asarray(b, float), a.shape)
    n = int(math.ceil(float(np.max(np.linalg.norm(b - a, axis=1), initial=0.0)) / (grid.resolution * 0.5))) + 2
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    pts = a[:, None, :] + t * (b - a)[:, None, :]
    col = np.floor((pts[..., 0] - grid.origin[0]) / grid.resolution + 0.5).astype(np.int64)
    row = np.floor((pts[..., 1] - grid.origin[1]) / grid.resolution + 0.5).astype(np.int64)
    inside = (row >= 0) & (row < occupied.shape[0]) & (col >= 0) & (col < occupied.shape[1])
    hit = np.ones(row.shape, dtype=bool)
    hit[inside] = occupied[row[inside], col[inside]]
    return ~hit.any(axis=1)


def astar_to_goal_set(occupied: np.ndarray, start: Cell, goal_cost: dict[Cell, float], centre: Cell,
                      radius_cells: float, step_cost: np.ndarray | None = None) -> list[Cell] | None:
    """8-connected A* (no corner cutting) from ``start`` to the cheapest of several goals.

    Cost = path length in cells + ``goal_cost[goal]``. Every goal lies within ``radius_cells`` of
    ``centre``, so ``max(0, |cell - centre| - radius_cells)`` is an admissible heuristic.
    ``step_cost``: optional move-length multipliers (see ``sim.astar.astar_to_goals``).
    Returns the cell list start..goal or None.
    """
    def h(c: Cell) -> float:
        return max(0.0, math.hypot(c[0] - centre[0], c[1] - centre[1]) - radius_cells)

    return astar_to_goals(occupied, start, goal_cost, h, step_cost)


def viewpoint_goals(raw: OccupancyGrid, inflated: OccupancyGrid, target_xy: np.ndarray, cfg: ExpertConfig
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Goal cells (K, 2) [row, col] and their distances (K,) m: free on ``inflated``, in the distance
    annulus, with a line of sight to the target on ``raw`` inflated by ``los_margin_m``."""
    rows, cols = inflated.shape
    rr, cc = np.nonzero(~inflated.occupied)
    xy = np.stack([inflated.origin[0] + cc * inflated.resolution, inflated.origin[1] + rr * inflated.resolution], axis=1)
    d = np.linalg.norm(xy - np.asarray(target_xy)[None], axis=1)
    keep = (d >= cfg.d_min) & (d <= cfg.d_max)
    rr, cc, xy, d = rr[keep], cc[keep], xy[keep], d[keep]
    if len(d) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    clear = raw.inflate(cfg.los_margin_m)
    los = segments_free(clear.occupied, clear, xy, np.asarray(target_xy, float))
    return np.stack([rr[los], cc[los]], axis=1), d[los]


def plan_expert(raw: OccupancyGrid, start_xy: np.ndarray, target_xy: np.ndarray, cfg: ExpertConfig | None = None
                ) -> ExpertPath | None:
    """Expert path from ``start_xy`` to the best viewpoint of ``target_xy`` (world metres), or None.

    ``raw`` is the obstacle grid (not inflated). The returned polyline is collision-free on the grid
    inflated by ``drone_radius_m + clearance_m`` (every cell of every segment is free).
    """
    cfg = cfg or ExpertConfig()
    inflated = raw.inflate(cfg.drone_radius_m + cfg.clearance_m)
    start = inflated.world_to_cell(float(start_xy[0]), float(start_xy[1]))
    if not inflated.in_bounds(*start) or inflated.occupied[start]:
        return None
    cells, dist = viewpoint_goals(raw, inflated, target_xy, cfg)
    if len(cells) == 0:
        return None
    w = cfg.distance_weight / raw.resolution
    goal_cost = {(int(r), int(c)): w * abs(float(d) - cfg.d_star) for (r, c), d in zip(cells, dist)}
    centre = raw.world_to_cell(float(target_xy[0]), float(target_xy[1]))
    clearance = raw.distance_m() if cfg.comfort_weight > 0 else None
    step_cost = None if clearance is None else cfg.step_cost(clearance)
    radius = cfg.d_max / raw.resolution + 1.0
    path = astar_to_goal_set(inflated.occupied, start, goal_cost, centre, radius,
                             None if cfg.comfort_tube_m > 0 else step_cost)
    if path is None:
        return None
    if step_cost is not None and cfg.comfort_tube_m > 0:
        # keep the shortest path's route (which side of which obstacle), buy clearance within a tube round it
        on_path = np.zeros(inflated.shape, dtype=bool)
        on_path[tuple(np.asarray(path).T)] = True
        tube = obstacle_distance(on_path, raw.resolution, outside_occupied=False) > cfg.comfort_tube_m
        path = astar_to_goal_set(inflated.occupied | tube, start, goal_cost, centre, radius, step_cost) or path
    path = simplify(inflated.occupied, path, clearance, cfg.comfort_m)
    pts = np.array([inflated.cell_to_world(r, c) for r, c in path], dtype=np.float64)
    pts[0] = np.asarray(start_xy, float)  # exact start (within half a cell of its cell centre)
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if len(pts) > 1 else 0.0
    if not cfg.min_path_m <= length <= cfg.max_path_m:
        return None
    goal_d = float(np.linalg.norm(pts[-1] - np.asarray(target_xy, float)))
    return ExpertPath(pts, goal_d, length)
