"""Planar rigid transforms between the world (odometry) frame and the drone body frame.

Frames (docs/CONVENTIONS.md): world x east, y north, yaw CCW from +x (rad);
body x forward, y left. A planar pose is ``(x, y, yaw)`` in metres/radians.
All functions are pure numpy and never block.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BodyGrid:
    """A regular grid of square cells over a body-frame rectangle (m: x forward, y left).

    Subclasses set their own default extent and add fields; rows run along x, columns along y.
    """

    x_min: float = -0.5
    x_max: float = 5.5
    y_min: float = -3.0
    y_max: float = 3.0
    cell_m: float = 0.2

    def __post_init__(self) -> None:
        if not (self.x_max > self.x_min and self.y_max > self.y_min and self.cell_m > 0):
            raise ValueError(f"bad grid extent/cell: {self}")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows along x, columns along y)."""
        return (int(round((self.x_max - self.x_min) / self.cell_m)), int(round((self.y_max - self.y_min) / self.cell_m)))

    def cell_centres(self) -> np.ndarray:
        """(rows, cols, 2) body-frame (x, y) metres of every cell centre."""
        nx, ny = self.shape
        xs = self.x_min + (np.arange(nx) + 0.5) * self.cell_m
        ys = self.y_min + (np.arange(ny) + 0.5) * self.cell_m
        return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (rad) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _pose(pose: np.ndarray | tuple[float, float, float]) -> tuple[float, float, float]:
    p = np.asarray(pose, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"pose must be finite (x, y, yaw), got {pose!r}")
    return float(p[0]), float(p[1]), float(p[2])


def world_to_body(points_world: np.ndarray, pose: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """Express world points in the body frame of ``pose``.

    Args:
        points_world: (N, 2) world metres.
        pose: (x, y, yaw) of the body in the world.
    Returns:
        (N, 2) float64 body-frame metres (x forward, y left).
    """
    x, y, yaw = _pose(pose)
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 2)
    c, s = np.cos(yaw), np.sin(yaw)
    d = pts - np.array([x, y])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def body_to_world(points_body: np.ndarray, pose: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """Inverse of :func:`world_to_body`: (N, 2) body metres -> (N, 2) world metres."""
    x, y, yaw = _pose(pose)
    pts = np.asarray(points_body, dtype=np.float64).reshape(-1, 2)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([x + c * pts[:, 0] - s * pts[:, 1], y + s * pts[:, 0] + c * pts[:, 1]], axis=1)


def polyline_length(points: np.ndarray) -> float:
    """Total length (m) of an (N, 2) polyline."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def resample_polyline(points: np.ndarray, n: int, include_start: bool = False) -> np.ndarray:
    """Resample a polyline at ``n`` points equally spaced in arc length.

    Args:
        points: (N, 2), N >= 1, metres.
        n: number of output points, >= 1.
        include_start: if False (the planner's convention) the samples are at arc-length
            fractions k/n, k = 1..n, so the start point is dropped and the last sample is the end;
            if True they are at k/(n-1), k = 0..n-1.
    Returns:
        (n, 2) float64.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        raise ValueError("points must hold at least one point")
    if len(pts) > 1:  # drop repeated points so the arc-length table is strictly increasing
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12])
        pts = pts[keep]
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1) if len(pts) > 1 else np.zeros(0)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    if total <= 1e-12:
        return np.repeat(pts[-1:], n, axis=0)
    if include_start:
        s = np.linspace(0.0, total, n) if n > 1 else np.array([total])
    else:
        s = total * np.arange(1, n + 1) / n
    x = np.interp(s, cum, pts[:, 0])
    y = np.interp(s, cum, pts[:, 1])
    return np.stack([x, y], axis=1)
