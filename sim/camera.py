"""Pinhole camera of the drone: intrinsics from a diagonal FOV, poses, world -> pixel projection.

Pixel coordinates are continuous: pixel (col i, row j) covers [i, i+1) x [j, j+1), row 0 at the top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Image size (px), diagonal FOV (deg) and clip planes (m); derived FOVs and focal lengths."""

    width: int
    height: int
    fov_diag_deg: float
    near: float = 0.05
    far: float = 40.0

    @property
    def _tan_half_diag(self) -> float:
        return math.tan(math.radians(self.fov_diag_deg) / 2)

    @property
    def hfov(self) -> float:
        """Horizontal FOV, rad: tan(h/2) = tan(d/2) * W / sqrt(W^2 + H^2)."""
        return 2 * math.atan(self._tan_half_diag * self.width / math.hypot(self.width, self.height))

    @property
    def vfov(self) -> float:
        """Vertical FOV, rad: tan(v/2) = tan(d/2) * H / sqrt(W^2 + H^2)."""
        return 2 * math.atan(self._tan_half_diag * self.height / math.hypot(self.width, self.height))

    @property
    def fx(self) -> float:
        """Horizontal focal length, px."""
        return (self.width / 2) / math.tan(self.hfov / 2)

    @property
    def fy(self) -> float:
        """Vertical focal length, px (equals fx: square pixels)."""
        return (self.height / 2) / math.tan(self.vfov / 2)


@dataclass(frozen=True)
class CameraPose:
    """Camera at position (x, y, z) m, yaw rad (CCW from +x), pitch rad (+ = looking up), no roll."""

    x: float
    y: float
    z: float
    yaw: float
    pitch: float = 0.0

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z])

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(forward, right, up) unit vectors in the world frame."""
        cy, sy, cp, sp = math.cos(self.yaw), math.sin(self.yaw), math.cos(self.pitch), math.sin(self.pitch)
        forward = np.array([cp * cy, cp * sy, sp])
        right = np.array([sy, -cy, 0.0])
        up = np.cross(right, forward)
        return forward, right, up


def to_camera(pose: CameraPose, points: np.ndarray) -> np.ndarray:
    """World points (N, 3) m -> camera coordinates (N, 3): (right, up, forward depth) m."""
    f, r, u = pose.axes()
    d = np.asarray(points, dtype=np.float64) - pose.position
    return np.stack([d @ r, d @ u, d @ f], axis=-1)


def project_camera(intr: Intrinsics, pc: np.ndarray) -> np.ndarray:
    """Camera coordinates (N, 3) with depth > 0 -> pixel coordinates (N, 2) (u right, v down)."""
    z = pc[:, 2]
    u = intr.width / 2 + intr.fx * pc[:, 0] / z
    v = intr.height / 2 - intr.fy * pc[:, 1] / z
    return np.stack([u, v], axis=-1)


def clip_hull_points(pc_corners: np.ndarray, edges: np.ndarray, near: float) -> np.ndarray:
    """Vertices of a convex polytope clipped to depth >= near, camera coordinates (M, 3).

    pc_corners: (K, 3) camera coordinates of the corners; edges: (E, 2) corner index pairs.
    Returns the corners in front plus the edge / near-plane intersections (their convex hull is
    the clipped polytope). Empty (0, 3) when it lies wholly behind the plane.
    """
    z = pc_corners[:, 2]
    front = z >= near
    if front.all():
        return pc_corners
    if not front.any():
        return np.zeros((0, 3))
    a, b = pc_corners[edges[:, 0]], pc_corners[edges[:, 1]]
    za, zb = a[:, 2], b[:, 2]
    cross = (za >= near) != (zb >= near)
    t = (near - za[cross]) / (zb[cross] - za[cross])
    inter = a[cross] + t[:, None] * (b[cross] - a[cross])
    return np.concatenate([pc_corners[front], inter], axis=0)


def bearing_and_range(cam_x: float, cam_y: float, cam_yaw: float, tx: float, ty: float) -> tuple[float, float]:
    """(rho m, theta rad) of a target seen from a camera: planar distance and bearing relative to the
    camera yaw, + = target to the right, wrapped to (-pi, pi]."""
    dx, dy = tx - cam_x, ty - cam_y
    rho = math.hypot(dx, dy)
    theta = wrap_angle(cam_yaw - math.atan2(dy, dx))
    return rho, theta


def wrap_angle(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi
