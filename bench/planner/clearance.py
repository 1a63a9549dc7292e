"""Obstacle clearance of predicted paths: a training-time penalty for the diffusion planner.

The expert keeps ``drone_radius_m + clearance_m`` (0.3 m) from every obstacle, but the epsilon-MSE
alone does not tell the network that a path a few centimetres nearer an obstacle than the expert is
worse than one a few centimetres further away. ``clearance_penalty`` does: it reads, along each path
(start at the body-frame origin, then the waypoints, as straight segments), a body-frame field of
the distance to the nearest obstacle, and charges ``relu(margin - distance)`` in metres.

``ClearanceField`` fixes the field's extent and cells; ``distance_field`` builds one sample's field
from its world occupancy grid (blocking, ~1 ms with OpenCV's exact Euclidean distance transform).
Everything outside the data set's grid counts as an obstacle, as in the collision metric.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch.nn import functional as F

from algorithms.planning.geometry import BodyGrid, body_to_world
from sim.occupancy import obstacle_distance


@dataclass(frozen=True)
class ClearanceField(BodyGrid):
    """Body-frame extent (m, x forward, y left) and cell size (m) of the distance field.

    ``y_min == -y_max`` so that mirroring a sample (y -> -y) mirrors its field's columns.
    """

    x_min: float = -1.0
    x_max: float = 7.0
    y_min: float = -4.0
    y_max: float = 4.0
    cell_m: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        if abs(self.y_min + self.y_max) > 1e-9:
            raise ValueError(f"the field must be symmetric in y (y_min == -y_max), got {self.y_min}, {self.y_max}")


def distance_field(raw: np.ndarray, origin: tuple[float, float], resolution: float, pose: np.ndarray,
                   field: ClearanceField) -> np.ndarray:
    """One sample's body-frame distance field: (rows, cols) float32 metres.

    raw: (G, G) bool world grid (row = y, col = x, cell (0, 0) centred at ``origin``, world m);
    pose: the tracker's world (x, y, yaw). Bilinear in the world distance map; 0 outside the grid.
    """
    dist = obstacle_distance(raw, resolution)
    world = body_to_world(field.cell_centres().reshape(-1, 2), pose)
    # cv2.remap wants float32 maps in pixel units (x = column, y = row).
    map_x = ((world[:, 0] - origin[0]) / resolution).astype(np.float32).reshape(field.shape)
    map_y = ((world[:, 1] - origin[1]) / resolution).astype(np.float32).reshape(field.shape)
    return cv2.remap(dist, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)


def distance_fields(arrays: dict[str, np.ndarray], resolution: float, field: ClearanceField) -> np.ndarray:
    """(N, rows, cols) float16 fields of every sample of a loaded split (``grid``, ``grid_origin``,
    ``tracker_pose`` fields). Blocking, about 1 ms a sample."""
    n = len(arrays["grid"])
    out = np.zeros((n, *field.shape), dtype=np.float16)
    for k in range(n):
        origin = (float(arrays["grid_origin"][k][0]), float(arrays["grid_origin"][k][1]))
        out[k] = distance_field(arrays["grid"][k], origin, resolution, arrays["tracker_pose"][k].astype(np.float64),
                                field)
    return out


def path_points(paths_m: torch.Tensor, per_segment: int = 4) -> torch.Tensor:
    """(B, T, 2) body-frame waypoints -> (B, T * per_segment, 2) points along the polyline that
    starts at the origin (the drone), ``per_segment`` evenly spaced per segment, ends included."""
    if paths_m.ndim != 3 or paths_m.shape[-1] != 2:
        raise ValueError(f"paths_m must be (B, T, 2), got {tuple(paths_m.shape)}")
    if per_segment < 1:
        raise ValueError(f"per_segment must be >= 1, got {per_segment}")
    start = torch.cat([torch.zeros_like(paths_m[:, :1]), paths_m[:, :-1]], dim=1)       # (B, T, 2)
    frac = torch.arange(1, per_segment + 1, dtype=paths_m.dtype, device=paths_m.device) / per_segment
    pts = start[:, :, None] + frac[None, None, :, None] * (paths_m - start)[:, :, None]  # (B, T, S, 2)
    return pts.reshape(paths_m.shape[0], -1, 2)


def sample_distance(fields: torch.Tensor, points_m: torch.Tensor, field: ClearanceField) -> torch.Tensor:
    """Bilinear read of (B, rows, cols) fields at (B, P, 2) body-frame points -> (B, P) metres
    (differentiable in the points; beyond the field the nearest edge value)."""
    if fields.ndim != 3 or fields.shape[1:] != field.shape:
        raise ValueError(f"fields must be (B, {field.shape[0]}, {field.shape[1]}), got {tuple(fields.shape)}")
    nx, ny = field.shape
    # grid_sample, align_corners=False: -1 / +1 are the outer edges of the first / last cell.
    u = 2.0 * (points_m[..., 1] - field.y_min) / (field.y_max - field.y_min) - 1.0    # columns (y)
    v = 2.0 * (points_m[..., 0] - field.x_min) / (field.x_max - field.x_min) - 1.0    # rows (x)
    grid = torch.stack([u, v], dim=-1)[:, :, None, :]                                 # (B, P, 1, 2)
    out = F.grid_sample(fields[:, None].float(), grid.float(), mode="bilinear", padding_mode="border",
                        align_corners=False)
    return out[:, 0, :, 0]


def clearance_penalty(paths_m: torch.Tensor, fields: torch.Tensor, field: ClearanceField, margin_m: float,
                      per_segment: int = 4) -> torch.Tensor:
    """(B,) mean over the path's points of ``relu(margin_m - distance to the nearest obstacle)`` (m)."""
    d = sample_distance(fields, path_points(paths_m, per_segment), field)
    return F.relu(margin_m - d).mean(dim=1)
