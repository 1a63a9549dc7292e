"""The Follow-Anything-style baseline (``oavat bench track --tracker fan``): category-level
detection + PID, no instance identity. Blocking: one segmenter call per step.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from algorithms.control.follow import FollowConfig, FollowController
from algorithms.perception.segmenter import Segmenter
from algorithms.pipeline import StepResult
from algorithms.tracking.state_machine import Phase
from algorithms.types import Candidate, iou_matrix, validate_image

__all__ = ["FanPipeline"]


class FanPipeline:
    """Follow-Anything-style baseline: category detection + PID, no instance identity.

    Follows the candidate overlapping the previous target box best (IoU >= 0.3),
    otherwise the largest candidate (ties: the most central). Hovers when none.
    """

    def __init__(self, segmenter: Segmenter, follow: FollowConfig | None = None) -> None:
        self.segmenter = segmenter
        self.controller = FollowController(follow)
        self._prev: np.ndarray | None = None
        self._last_stamp: float | None = None

    def step(self, image_rgb: np.ndarray, stamp: float, aux: Any = None) -> StepResult:
        validate_image(image_rgb)
        stamp = float(stamp)
        dt = 0.0 if self._last_stamp is None else max(stamp - self._last_stamp, 0.0)
        self._last_stamp = stamp
        h, w = image_rgb.shape[:2]
        cands = self.segmenter.segment(image_rgb, aux)
        box = self.select(cands, self._prev, (w, h))
        self._prev = box
        phase = Phase.TRACK if box is not None else Phase.DETECT
        return StepResult(phase, box, 1.0 if box is not None else 0.0, self.controller.act(box, (w, h), dt), [],
                          box, None, None, len(cands))

    @staticmethod
    def select(cands: Sequence[Candidate], prev: np.ndarray | None, size: tuple[int, int]) -> np.ndarray | None:
        if not cands:
            return None
        boxes = np.stack([c.box for c in cands])
        if prev is not None:
            ious = iou_matrix(prev, boxes)[0]
            j = int(np.argmax(ious))
            if ious[j] >= 0.3:
                return boxes[j].copy()
        w, h = size
        area = boxes[:, 2] * boxes[:, 3]
        centrality = -np.hypot(boxes[:, 0] - w / 2, boxes[:, 1] - h / 2)
        j = int(np.lexsort((centrality, area))[-1])
        return boxes[j].copy()

