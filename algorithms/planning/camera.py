"""Pinhole model of the tracker's forward camera and box back-projection.

The camera sits ``height_m`` above the ground, looks along body +x tilted by ``pitch_deg``
(+ = up; the simulator flies at 1.6 m with -8 deg, see ``sim.config.WorldConfig``), no roll.
Image u grows right (= -body y), v grows down. Pure numpy, never blocks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """Ideal pinhole camera looking along body +x.

    Attributes:
        width, height: image size in pixels (default 160x120, the paper's observation).
        diag_fov_deg: diagonal field of view in degrees (Tello: 82.6).
        height_m: camera height above the ground plane in metres.
        pitch_deg: camera pitch in degrees, + = looking up.
    """

    width: int = 160
    height: int = 120
    diag_fov_deg: float = 82.6
    height_m: float = 1.6
    pitch_deg: float = -8.0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if not 1.0 < self.diag_fov_deg < 179.0:
            raise ValueError(f"diag_fov_deg must be in (1, 179), got {self.diag_fov_deg}")
        if not -89.0 < self.pitch_deg < 89.0:
            raise ValueError(f"pitch_deg must be in (-89, 89), got {self.pitch_deg}")
        if not self.height_m > 0.0:
            raise ValueError(f"height_m must be > 0, got {self.height_m}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (square pixels)."""
        half_diag = 0.5 * math.hypot(self.width, self.height)
        return half_diag / math.tan(math.radians(self.diag_fov_deg) / 2.0)

    @property
    def hfov_rad(self) -> float:
        """Horizontal field of view (rad)."""
        return 2.0 * math.atan(0.5 * self.width / self.focal_px)

    @property
    def vfov_rad(self) -> float:
        """Vertical field of view (rad)."""
        return 2.0 * math.atan(0.5 * self.height / self.focal_px)

    def project(self, points_body3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project body-frame 3-D points (z up from the ground under the drone).

        Args:
            points_body3: (N, 3) metres, body x forward, y left, z up from the ground.
        Returns:
            uv: (N, 2) pixel coordinates (may lie outside the image);
            depth: (N,) distance along the optical axis in metres (<= 0 means behind the camera).
        """
        p = np.asarray(points_body3, dtype=np.float64).reshape(-1, 3)
        pt = math.radians(self.pitch_deg)
        dx, dy, dz = p[:, 0], p[:, 1], p[:, 2] - self.height_m
        depth = math.cos(pt) * dx + math.sin(pt) * dz
        up = -math.sin(pt) * dx + math.cos(pt) * dz
        f = self.focal_px
        safe = np.where(depth > 1e-9, depth, np.nan)
        u = 0.5 * self.width - f * dy / safe
        v = 0.5 * self.height - f * up / safe
        return np.stack([u, v], axis=1), depth

    def normalize_box(self, box_px: np.ndarray) -> np.ndarray:
        """[cx, cy, w, h] pixels -> divided by (W, H, W, H)."""
        return np.asarray(box_px, dtype=np.float64) / np.array([self.width, self.height] * 2, dtype=np.float64)

    def box_to_ground_point(self, box_norm: np.ndarray, person_height_m: float = 1.7) -> np.ndarray:
        """Back-project a normalized person box to the person's ground position in the body frame.

        Distance comes from the box height with a nominal person height (robust when the feet
        are cut by the image border; the small pitch is neglected there); the bearing from the box
        centre column, both through the focal length implied by the FOV.

        Args:
            box_norm: (4,) [cx, cy, w, h] normalized by (W, H, W, H); h > 0.
            person_height_m: nominal person height in metres.
        Returns:
            (2,) body-frame metres (x forward, y left) of the person's axis.
        """
        b = np.asarray(box_norm, dtype=np.float64).reshape(-1)
        if b.shape != (4,) or not np.all(np.isfinite(b)):
            raise ValueError(f"box_norm must be 4 finite values, got {box_norm!r}")
        h_px = b[3] * self.height
        if h_px <= 1e-6:
            raise ValueError(f"box_norm height must be > 0, got {b[3]}")
        depth = self.focal_px * person_height_m / h_px
        u = b[0] * self.width
        lateral = -(u - 0.5 * self.width) * depth / self.focal_px
        return np.array([depth, lateral])
