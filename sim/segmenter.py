"""Category-level segmenter: a simulator sensor that sees every person, never which one is the target.

From the renderer's per-pixel body handles it returns one mask per visible instance of the
category (target and distractors alike), ordered by box left edge, then top edge, then area, then
the mask's first pixel in raster order: an order that depends on the image only, not on identity.
The same order numbers the compact label image (uint8 H x W, 0 = background, 1..K = instances),
which is small enough to travel over a network next to the frame.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

Instance = tuple[np.ndarray, np.ndarray]  # (mask bool (H, W), box float64 [cx, cy, w, h] px)

MAX_INSTANCES = 255


def mask_box(mask: np.ndarray) -> np.ndarray:
    """[cx, cy, w, h] px of the pixels of a non-empty bool mask (pixel i covers [i, i+1))."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    x0, x1, y0, y1 = cols[0], cols[-1] + 1, rows[0], rows[-1] + 1
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0], dtype=np.float64)


class CategorySegmenter:
    """Masks of all bodies of one category. min_pixels: smaller instances are dropped."""

    def __init__(self, min_pixels: int = 4) -> None:
        if min_pixels < 1:
            raise ValueError(f"min_pixels must be >= 1, got {min_pixels!r}")
        self.min_pixels = min_pixels

    def segment(self, seg: np.ndarray, category_handles: Iterable[int]) -> tuple[list[Instance], np.ndarray]:
        """seg: (H, W) int body handles (-1 background); category_handles: the bodies of the category,
        any order. Returns (instances in image order, uint8 (H, W) label image)."""
        handles = np.unique(np.fromiter(category_handles, dtype=np.int64))
        h, w = seg.shape
        labels = np.zeros((h, w), dtype=np.uint8)
        if handles.size == 0:
            return [], labels
        flat = seg.reshape(-1)
        idx = np.searchsorted(handles, flat)
        idx_c = np.minimum(idx, handles.size - 1)
        member = handles[idx_c] == flat
        if not member.any():
            return [], labels
        counts = np.bincount(idx_c[member], minlength=handles.size)
        found = []
        for k in np.flatnonzero(counts >= self.min_pixels):
            mask = (member & (idx_c == k)).reshape(h, w)
            box = mask_box(mask)
            first = int(np.flatnonzero(mask.reshape(-1))[0])
            found.append((box[0] - box[2] / 2, box[1] - box[3] / 2, -int(counts[k]), first, mask, box))
        found.sort(key=lambda t: t[:4])
        found = found[:MAX_INSTANCES]
        out: list[Instance] = []
        for i, (*_, mask, box) in enumerate(found, start=1):
            labels[mask] = i
            out.append((mask, box))
        return out, labels
