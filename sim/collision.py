"""Circle-vs-box collision for the drone: move, push out of obstacle footprints, slide along them.

Obstacles are axis-aligned boxes standing on the floor, given as an (N, 5) float array
[cx, cy, hx, hy, top] (m). The drone is a vertical cylinder of radius r around its centre; a box
blocks it while the drone's altitude is below top + r.
"""

from __future__ import annotations

import math

import numpy as np

from sim.maps import Obstacle


def obstacle_array(obstacles: list[Obstacle] | tuple[Obstacle, ...]) -> np.ndarray:
    """(N, 5) [cx, cy, hx, hy, top] of the obstacles."""
    return np.array([[o.cx, o.cy, o.hx, o.hy, o.height] for o in obstacles], dtype=np.float64).reshape(-1, 5)


def _push_out(x: float, y: float, r: float, boxes: np.ndarray) -> tuple[float, float, bool]:
    """Push the circle (x, y, r) out of every box footprint it overlaps; returns (x, y, hit)."""
    hit = False
    for _ in range(4):  # corners between two boxes can need a couple of passes
        dx = x - boxes[:, 0]
        dy = y - boxes[:, 1]
        qx = np.clip(dx, -boxes[:, 2], boxes[:, 2])
        qy = np.clip(dy, -boxes[:, 3], boxes[:, 3])
        ex, ey = dx - qx, dy - qy
        d2 = ex * ex + ey * ey
        idx = np.nonzero(d2 < r * r - 1e-12)[0]
        if len(idx) == 0:
            return x, y, hit
        hit = True
        for i in idx:
            cx, cy, hx, hy = boxes[i, :4]
            ddx, ddy = x - cx, y - cy
            px = ddx - min(max(ddx, -hx), hx)
            py = ddy - min(max(ddy, -hy), hy)
            d = math.hypot(px, py)
            if d > 1e-9:  # centre outside the box: push along the closest-point normal
                x += px / d * (r - d)
                y += py / d * (r - d)
            else:  # centre inside: leave through the nearest side
                pen = ((hx - ddx, 1, 0), (hx + ddx, -1, 0), (hy - ddy, 0, 1), (hy + ddy, 0, -1))
                depth, sx, sy = min(pen)
                x += sx * (depth + r)
                y += sy * (depth + r)
    return x, y, hit


def move_circle(x: float, y: float, z: float, dx: float, dy: float, r: float,
                boxes: np.ndarray) -> tuple[float, float, bool]:
    """Move the drone at altitude z by (dx, dy) m in substeps of at most r / 2, resolving contacts
    against the boxes taller than z - r. Returns the new (x, y) and whether any contact happened."""
    active = boxes[boxes[:, 4] + r > z]
    n = max(1, int(math.ceil(math.hypot(dx, dy) / (0.5 * r))))
    hit = False
    for _ in range(n):
        x += dx / n
        y += dy / n
        if len(active):
            x, y, h = _push_out(x, y, r, active)
            hit = hit or h
    return x, y, hit


def limit_descent(x: float, y: float, z_old: float, z_new: float, r: float, boxes: np.ndarray) -> tuple[float, bool]:
    """Stop a descent on top of a box the drone hovers over; returns (z, hit)."""
    if z_new >= z_old or len(boxes) == 0:
        return z_new, False
    over = (np.abs(x - boxes[:, 0]) < boxes[:, 2] + r) & (np.abs(y - boxes[:, 1]) < boxes[:, 3] + r)
    floors = boxes[over, 4] + r
    floors = floors[floors <= z_old + 1e-9]
    if len(floors) and z_new < floors.max():
        return float(floors.max()), True
    return z_new, False
