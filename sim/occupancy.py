"""2-D occupancy grid of a map (what people plan on, what a planner may consume)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import cv2
import numpy as np

from sim.maps import MapSpec, Obstacle


@dataclass(frozen=True)
class OccupancyGrid:
    """Occupancy on a regular grid.

    occupied: bool [rows, cols]; row index grows with y (north), column index with x (east).
    resolution: m per cell. origin: world (x, y) of the centre of cell (0, 0), m.
    Everything outside the grid counts as occupied.
    """

    occupied: np.ndarray
    resolution: float
    origin: tuple[float, float]

    def __post_init__(self) -> None:
        if self.occupied.ndim != 2 or self.occupied.dtype != bool:
            raise ValueError(f"occupied must be a 2-D bool array, got {self.occupied.dtype} {self.occupied.shape}")
        if not self.resolution > 0:
            raise ValueError(f"resolution must be > 0, got {self.resolution!r}")

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape  # type: ignore[return-value]

    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell containing world point (x, y) m (may lie outside the grid)."""
        return (int(math.floor((y - self.origin[1]) / self.resolution + 0.5)),
                int(math.floor((x - self.origin[0]) / self.resolution + 0.5)))

    def cell_to_world(self, row: int, col: int) -> tuple[float, float]:
        """World (x, y) m of the centre of cell (row, col)."""
        return (self.origin[0] + col * self.resolution, self.origin[1] + row * self.resolution)

    def in_bounds(self, row: int, col: int) -> bool:
        return 0 <= row < self.occupied.shape[0] and 0 <= col < self.occupied.shape[1]

    def is_free(self, x: float, y: float) -> bool:
        """Whether world point (x, y) lies in a free cell."""
        r, c = self.world_to_cell(x, y)
        return self.in_bounds(r, c) and not bool(self.occupied[r, c])

    def inflate(self, radius_m: float) -> "OccupancyGrid":
        """A new grid with obstacles (and the outside) grown by radius_m metres: a cell is blocked
        when its centre lies within radius_m of an occupied cell's centre (disk kernel). Free cells
        then keep at least radius_m - resolution / 2 from an obstacle's edge."""
        if radius_m < 0:
            raise ValueError(f"radius_m must be >= 0, got {radius_m!r}")
        k = int(math.floor(radius_m / self.resolution + 1e-9))
        if k == 0:
            return OccupancyGrid(self.occupied.copy(), self.resolution, self.origin)
        yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
        kernel = ((xx**2 + yy**2) * self.resolution**2 <= radius_m**2 + 1e-9).astype(np.uint8)
        padded = np.pad(self.occupied.astype(np.uint8), k, constant_values=1)
        grown = cv2.dilate(padded, kernel)[k:-k, k:-k].astype(bool)
        return OccupancyGrid(grown, self.resolution, self.origin)

    def distance_m(self) -> np.ndarray:
        """(rows, cols) float32 metres from each cell centre to the nearest occupied cell centre
        (0 on obstacles; the outside of the grid counts as occupied). OpenCV's exact Euclidean
        distance transform, ~1 ms for 160 x 160 cells."""
        return obstacle_distance(self.occupied, self.resolution)

    def line_free(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """Whether the straight segment a -> b (world m) crosses only free cells (sampled at res/2)."""
        d = math.hypot(b[0] - a[0], b[1] - a[1])
        n = max(2, int(math.ceil(d / (self.resolution * 0.5))) + 1)
        for t in np.linspace(0.0, 1.0, n):
            if not self.is_free(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])):
                return False
        return True


def obstacle_distance(occupied: np.ndarray, resolution: float, outside_occupied: bool = True) -> np.ndarray:
    """(rows, cols) bool obstacle grid -> (rows, cols) float32 metres from each cell centre to the
    nearest obstacle cell centre (0 on obstacles); ``outside_occupied``: the border beyond the grid
    counts as an obstacle (else only the grid's own True cells do)."""
    occ = np.asarray(occupied, dtype=bool)
    if occ.ndim != 2:
        raise ValueError(f"occupied must be a 2-D bool grid, got shape {occ.shape}")
    free = np.pad(~occ, 1, constant_values=not outside_occupied).astype(np.uint8)
    dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    return dist.astype(np.float32) * np.float32(resolution)


def rasterize(spec: MapSpec, obstacles: Iterable[Obstacle] | None = None) -> OccupancyGrid:
    """Occupancy of a map: a cell is occupied when its square overlaps an obstacle footprint."""
    res = spec.resolution
    cols = int(round((spec.x_max - spec.x_min) / res))
    rows = int(round((spec.y_max - spec.y_min) / res))
    origin = (spec.x_min + res / 2, spec.y_min + res / 2)
    occ = np.zeros((rows, cols), dtype=bool)
    xs = origin[0] + np.arange(cols) * res
    ys = origin[1] + np.arange(rows) * res
    for ob in spec.obstacles if obstacles is None else obstacles:
        cx = np.abs(xs - ob.cx) < ob.hx + res / 2 - 1e-9
        cy = np.abs(ys - ob.cy) < ob.hy + res / 2 - 1e-9
        occ[np.ix_(cy, cx)] = True
    return OccupancyGrid(occ, res, origin)
