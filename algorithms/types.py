"""Shared value types and box helpers for the pure algorithm code.

Boxes follow docs/CONVENTIONS.md: ``numpy.ndarray`` shape (4,), float64,
``[cx, cy, w, h]`` in pixels of the image they refer to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Candidate",
    "validate_box",
    "validate_action",
    "validate_image",
    "xywh_to_xyxy",
    "xyxy_to_xywh",
    "iou",
    "iou_matrix",
    "clip_box",
    "box_from_mask",
    "normalize_box",
    "denormalize_box",
    "scale_ok",
    "cut_top_or_bottom",
    "max_overlap_either",
    "max_cover",
]


def validate_box(box: object, name: str = "box") -> np.ndarray:
    """Return ``box`` as a float64 (4,) array; raise ValueError if malformed.

    Raises ValueError naming ``name`` and the value when the shape is not (4,),
    any element is NaN/inf, or the width/height are not strictly positive.
    """
    arr = np.asarray(box, dtype=np.float64)
    if arr.shape != (4,):
        raise ValueError(f"{name} must have shape (4,) [cx, cy, w, h], got shape {arr.shape}: {box!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    if arr[2] <= 0.0 or arr[3] <= 0.0:
        raise ValueError(f"{name} width and height must be > 0, got w={arr[2]}, h={arr[3]}")
    return arr.copy()


def validate_action(action: object, name: str = "action") -> np.ndarray:
    """Return ``action`` as a float64 (4,) array [v_forward, v_lateral, v_vertical m/s,
    yaw_rate rad/s]; raise ValueError naming ``name`` unless it is 4 finite values."""
    arr = np.asarray(action, dtype=np.float64).reshape(-1)
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 4 finite values, got {action!r}")
    return arr.copy()


def validate_image(image: object, name: str = "image_rgb") -> np.ndarray:
    """Check an RGB frame: ndarray (H, W, 3) uint8 with H, W >= 1. Returns it unchanged."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy.ndarray, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"{name} must have shape (H, W, 3), got {image.shape}")
    if image.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8, got {image.dtype}")
    return image


def xywh_to_xyxy(box: np.ndarray) -> np.ndarray:
    """[cx, cy, w, h] -> [x1, y1, x2, y2] (float64, pixels). Works on (4,) or (N, 4)."""
    b = np.asarray(box, dtype=np.float64)
    out = np.empty_like(b)
    out[..., 0] = b[..., 0] - b[..., 2] / 2.0
    out[..., 1] = b[..., 1] - b[..., 3] / 2.0
    out[..., 2] = b[..., 0] + b[..., 2] / 2.0
    out[..., 3] = b[..., 1] + b[..., 3] / 2.0
    return out


def xyxy_to_xywh(box: np.ndarray) -> np.ndarray:
    """[x1, y1, x2, y2] -> [cx, cy, w, h] (float64, pixels). Works on (4,) or (N, 4)."""
    b = np.asarray(box, dtype=np.float64)
    out = np.empty_like(b)
    out[..., 0] = (b[..., 0] + b[..., 2]) / 2.0
    out[..., 1] = (b[..., 1] + b[..., 3]) / 2.0
    out[..., 2] = b[..., 2] - b[..., 0]
    out[..., 3] = b[..., 3] - b[..., 1]
    return out


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of boxes ``a`` (N, 4) and ``b`` (M, 4), both [cx, cy, w, h]. Returns (N, M)."""
    a = np.atleast_2d(np.asarray(a, dtype=np.float64))
    b = np.atleast_2d(np.asarray(b, dtype=np.float64))
    ax, bx = xywh_to_xyxy(a), xywh_to_xyxy(b)
    x1 = np.maximum(ax[:, None, 0], bx[None, :, 0])
    y1 = np.maximum(ax[:, None, 1], bx[None, :, 1])
    x2 = np.minimum(ax[:, None, 2], bx[None, :, 2])
    y2 = np.minimum(ax[:, None, 3], bx[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = a[:, 2] * a[:, 3]
    area_b = b[:, 2] * b[:, 3]
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(union > 0, inter / union, 0.0)
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two [cx, cy, w, h] boxes, in [0, 1]."""
    return float(iou_matrix(a, b)[0, 0])


def clip_box(box: np.ndarray, width: int, height: int, min_size: float = 1.0) -> np.ndarray:
    """Clip a [cx, cy, w, h] box to the image ``width`` x ``height`` (pixels).

    The result keeps at least ``min_size`` pixels per side, so a box fully outside
    the image collapses onto the nearest border instead of becoming empty.
    """
    x1, y1, x2, y2 = xywh_to_xyxy(np.asarray(box, dtype=np.float64))
    x1 = float(np.clip(x1, 0.0, width - min_size))
    y1 = float(np.clip(y1, 0.0, height - min_size))
    x2 = float(np.clip(x2, x1 + min_size, width))
    y2 = float(np.clip(y2, y1 + min_size, height))
    return xyxy_to_xywh(np.array([x1, y1, x2, y2]))


def box_from_mask(mask: np.ndarray) -> np.ndarray:
    """Tight [cx, cy, w, h] box (pixel edges) of a boolean mask; ValueError if the mask is empty."""
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D (H, W), got shape {m.shape}")
    ys, xs = np.nonzero(m)
    if xs.size == 0:
        raise ValueError("mask has zero area (no True pixel)")
    x1, x2 = float(xs.min()), float(xs.max()) + 1.0
    y1, y2 = float(ys.min()), float(ys.max()) + 1.0
    return xyxy_to_xywh(np.array([x1, y1, x2, y2]))


def normalize_box(box: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel [cx, cy, w, h] -> normalized by (W, H, W, H)."""
    return np.asarray(box, dtype=np.float64) / np.array([width, height, width, height], dtype=np.float64)


def scale_box_size(box: np.ndarray, factor: float) -> np.ndarray:
    """[cx, cy, w, h] (pixels or normalized) with w and h times ``factor``, centre kept."""
    return np.asarray(box, dtype=np.float64) * np.array([1.0, 1.0, factor, factor])


def denormalize_box(box: np.ndarray, width: int, height: int) -> np.ndarray:
    """Normalized [cx, cy, w, h] -> pixels."""
    return np.asarray(box, dtype=np.float64) * np.array([width, height, width, height], dtype=np.float64)


@dataclass
class Candidate:
    """One category-level detection.

    box: (4,) float64 [cx, cy, w, h] px. mask: bool (H, W) of the full frame, or None.
    score: detector confidence in [0, 1] (category level, says nothing about identity).
    """

    box: np.ndarray
    mask: np.ndarray | None = None
    score: float = 1.0
    label: int = -1
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.box = validate_box(self.box, "Candidate.box")
        if self.mask is not None:
            m = np.asarray(self.mask)
            if m.ndim != 2:
                raise ValueError(f"Candidate.mask must be 2-D (H, W), got shape {m.shape}")
            self.mask = m.astype(bool, copy=False)
        s = float(self.score)
        if not np.isfinite(s):
            raise ValueError(f"Candidate.score must be finite, got {self.score}")
        self.score = s


def scale_ok(box: np.ndarray, ref: np.ndarray, max_scale: float, larger_ok: bool = False) -> bool:
    """Height of ``box`` within a factor ``max_scale`` of ``ref``'s (inf: always); ``larger_ok``:
    only the lower bound (a larger box is judged elsewhere, e.g. by the reach gate)."""
    if not math.isfinite(max_scale):
        return True
    r = float(box[3]) / max(float(ref[3]), 1e-6)
    return 1.0 / max_scale <= r and (larger_ok or r <= max_scale)


def cut_top_or_bottom(box: np.ndarray, image_height: int) -> bool:
    """Whether the [cx, cy, w, h] px box touches the image's top or bottom edge (its height is
    then only a lower bound)."""
    return box[1] - box[3] / 2 <= 1.0 or box[1] + box[3] / 2 >= image_height - 1.0


def _intersection_areas(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    """(M,) px^2: the intersection of the [cx, cy, w, h] ``box`` with each of ``others`` (M, 4)."""
    a = xywh_to_xyxy(box)
    o = xywh_to_xyxy(others)
    iw = np.clip(np.minimum(a[2], o[:, 2]) - np.maximum(a[0], o[:, 0]), 0, None)
    ih = np.clip(np.minimum(a[3], o[:, 3]) - np.maximum(a[1], o[:, 1]), 0, None)
    return iw * ih


def max_overlap_either(box: np.ndarray, others: np.ndarray) -> float:
    """Largest intersection of ``box`` with one of ``others`` (M, 4) over the smaller of the two
    areas: 1 when either lies inside the other (e.g. a person seen past the one in front)."""
    small = np.minimum(box[2] * box[3], others[:, 2] * others[:, 3])
    return float((_intersection_areas(box, others) / np.maximum(small, 1e-9)).max())


def max_cover(box: np.ndarray, others: np.ndarray) -> float:
    """Largest fraction of ``box``'s area covered by one of ``others`` (M, 4)."""
    return float(_intersection_areas(box, others).max() / (box[2] * box[3]))
