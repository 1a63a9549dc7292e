"""The detection stage of the OA-VAT loop: Seg + Desc of a frame, prototype matching (Eq. 4)
and the gated online enhancement (Eq. 5), with the distractor memory that vetoes look-alikes.

:class:`DetectionStage` owns the online prototype; the lock-step pipeline
(:class:`algorithms.pipeline.OAVATPipeline`) and the service's detection worker
(``workers/detection.py``) each hold one. :class:`AppearanceScorer` is the tracker's
appearance term for a process that does not. Blocking where a model runs (``detect``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from algorithms.perception.descriptor import Descriptor
from algorithms.perception.distractors import DistractorConfig, DistractorMemory
from algorithms.perception.ema import EMAConfig, PrototypeUpdater, UpdateDecision
from algorithms.perception.matching import MatchResult, cosine_similarity, match_prototype
from algorithms.perception.prototype import Prototype
from algorithms.perception.segmenter import Segmenter
from algorithms.types import Candidate, iou_matrix, max_cover, max_overlap_either

__all__ = ["Detections", "DetectionStage", "AppearanceScorer", "whole_views"]

log = logging.getLogger(__name__)


@dataclass
class Detections:
    """Candidates of one frame and their features (N, D) float32 (unit rows)."""

    candidates: list[Candidate]
    features: np.ndarray

    def __len__(self) -> int:
        return len(self.candidates)

    @property
    def boxes(self) -> np.ndarray:
        return np.stack([c.box for c in self.candidates]) if self.candidates else np.zeros((0, 4))


class DetectionStage:
    """Seg + Desc + prototype matching + online enhancement. Owns the online prototype."""

    def __init__(self, segmenter: Segmenter, descriptor: Descriptor, prototype: Prototype,
                 eta_s: float = 0.5, ema: EMAConfig | None = None,
                 distractors: DistractorConfig | None = None) -> None:
        if prototype.descriptor_name != descriptor.name:
            raise ValueError(f"prototype was built with descriptor {prototype.descriptor_name!r}, "
                             f"not {descriptor.name!r}")
        if prototype.dim != descriptor.dim:
            raise ValueError(f"prototype dim {prototype.dim} != descriptor dim {descriptor.dim}")
        self.segmenter, self.descriptor, self.eta_s = segmenter, descriptor, eta_s
        self.updater = PrototypeUpdater(prototype.vector, ema)
        self.distractors = DistractorMemory(descriptor.dim, distractors)

    @property
    def prototype(self) -> np.ndarray:
        return self.updater.vector

    def detect(self, image: np.ndarray, aux: Any = None) -> Detections:
        """Segment and describe every candidate (blocking: the two model calls)."""
        cands = self.segmenter.segment(image, aux)
        valid: list[Candidate] = []
        feats = []
        for c in cands:
            try:
                feats.append(self.descriptor.describe(image, [c])[0])
                valid.append(c)
            except ValueError as exc:  # candidate fully outside / empty mask: skip, not fatal
                log.debug("dropping candidate %s: %s", c.box.tolist(), exc)
        f = np.stack(feats).astype(np.float32) if feats else np.zeros((0, self.descriptor.dim), np.float32)
        return Detections(valid, f)

    def match(self, det: Detections, near: np.ndarray | None = None, radius: float = 2.0,
              local_only: bool = False, allowed: np.ndarray | None = None) -> MatchResult:
        """Eq. 4 over ``det``; with ``near`` (a predicted box) candidates whose centre lies
        within ``radius`` box sizes are tried first, then (unless ``local_only``) the whole
        frame. ``allowed`` (N,) bool: candidates that may be chosen at all (e.g. size-gated);
        the others still count as runner-ups. ``margin``: best minus runner-up among the
        candidates considered."""
        if len(det) == 0:
            return MatchResult(None, np.zeros(0), float("nan"))
        res = match_prototype(self.prototype, det.features, self.eta_s)
        if allowed is not None and res.index is not None and not allowed[res.index]:
            ok = np.nonzero(allowed)[0]
            if ok.size == 0:
                return MatchResult(None, res.scores, float("nan"))
            j = int(ok[np.argmax(res.scores[ok])])
            others = np.delete(res.scores, j)
            margin = float(res.scores[j] - others.max()) if others.size else float("inf")
            res = MatchResult(j if res.scores[j] > self.eta_s else None, res.scores, margin)
        if near is not None and res.index is not None:
            size = math.sqrt(max(near[2] * near[3], 1.0))
            d = np.linalg.norm(det.boxes[:, :2] - near[:2], axis=1)
            local = np.nonzero((d <= radius * size) & (True if allowed is None else allowed))[0]
            if local.size:
                order = local[np.argsort(-res.scores[local])]
                j = int(order[0])
                if res.scores[j] > self.eta_s:
                    runner = float(res.scores[order[1]]) if order.size > 1 else -np.inf
                    return MatchResult(j, res.scores, float(res.scores[j] - runner))
            if local_only:
                return MatchResult(None, res.scores, float("nan"))
        return res

    def target_feature(self, image: np.ndarray, det: Detections | None, box: np.ndarray,
                       overlap_iou: float) -> tuple[np.ndarray, int | None]:
        """Feature of the tracked ``box``: the associated candidate's (masked) one when a
        candidate has IoU >= overlap_iou, else the descriptor of the raw box."""
        if det is not None and len(det):
            ious = iou_matrix(box, det.boxes)[0]
            j = int(np.argmax(ious))
            if ious[j] >= overlap_iou:
                return det.features[j], j
        return self.descriptor.describe(image, [Candidate(box)])[0], None

    def similarity(self, feature: np.ndarray) -> float:
        return float(cosine_similarity(self.prototype, feature[None])[0])

    def known_distractors(self, det: Detections | None, whole: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: candidates more like a remembered look-alike than like the prototype, among
        the ``whole`` ones ((N,) bool, default all; see :func:`whole_views`: a view cut by the
        image border or an occluder is compared with nothing reliably, so it is never vetoed)."""
        if det is None or not len(det):
            return np.zeros(0, dtype=bool)
        known = self.distractors.explains(det.features, cosine_similarity(self.prototype, det.features))
        return known if whole is None else known & whole

    def learn_distractors(self, det: Detections | None, target_index: int | None, stamp: float,
                          whole: np.ndarray | None = None) -> int:
        """Teach the distractor memory from a frame where candidate ``target_index`` is the
        confidently tracked target: every other ``whole`` candidate ((N,) bool, default all)
        that is a clean view (covered by nobody, over max_overlap) within ``floor_below_eta`` of
        eta_s, and that the target beats by ``min_gap`` in prototype similarity and in similarity
        to the offline anchor. Nothing when the target's own box overlaps someone (its rank could
        be a mix-up). Returns the number of new entries."""
        cfg = self.distractors.config
        if not cfg.enabled or det is None or target_index is None or len(det) < 2:
            return 0
        boxes, j = det.boxes, target_index
        if max_overlap_either(boxes[j], np.delete(boxes, j, axis=0)) > self.updater.config.max_overlap:
            return 0
        s = cosine_similarity(self.prototype, det.features)
        a = cosine_similarity(self.updater.anchor, det.features)
        teach = []
        for i in range(len(det)):
            if i == j or s[i] < self.eta_s - cfg.floor_below_eta or s[j] - s[i] < cfg.min_gap or a[i] >= a[j]:
                continue
            if whole is not None and not whole[i]:
                continue
            if max_cover(boxes[i], np.delete(boxes, i, axis=0)) > self.updater.config.max_overlap:
                continue
            teach.append(i)
        return self.distractors.teach(det.features[teach], stamp) if teach else 0

    def enhance(self, feature: np.ndarray, det: Detections | None, box: np.ndarray,
                target_index: int | None) -> UpdateDecision:
        """Gated Eq. 5 with the frame's other candidates as distractors / occluders; never from a
        feature that the distractor memory explains (gated mode)."""
        if self.updater.config.gated and self.updater.config.mode != "none":
            f = np.asarray(feature, dtype=np.float64).reshape(1, -1)
            if f.shape[1] == self.distractors.dim:
                sim = self.similarity(f[0])
                if self.distractors.explains(f, [sim])[0]:
                    self.updater.n_refused += 1
                    return UpdateDecision(False, "known_distractor", sim)
        distractor, overlap = None, 0.0
        if det is not None and len(det):
            others = [i for i in range(len(det)) if i != target_index]
            if others:
                s = cosine_similarity(self.prototype, det.features[others])
                distractor = float(s.max())
                overlap = max_cover(box, det.boxes[others])
        return self.updater.propose(feature, distractor, overlap)



def whole_views(boxes: np.ndarray, image_size: tuple[int, int], aspect: float | None = None,
                tolerance: float = DistractorConfig.aspect_tolerance) -> np.ndarray:
    """(N,) bool: boxes (N, 4) [cx, cy, w, h] px that show a whole person -- not cut by the border
    of the (W, H) image (1 px) and, given the person's learnt ``aspect`` (w / h), with an aspect
    within a factor ``tolerance`` of it (a box too wide for its height has lost its legs behind a
    car, a too narrow one half its body behind a wall). Pure, vectorised."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    x1, y1 = b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2
    x2, y2 = b[:, 0] + b[:, 2] / 2, b[:, 1] + b[:, 3] / 2
    ok = (x1 > 1) & (y1 > 1) & (x2 < image_size[0] - 1) & (y2 < image_size[1] - 1)
    if aspect is not None:
        r = b[:, 2] / np.maximum(b[:, 3], 1e-9)
        ok &= (r >= aspect / tolerance) & (r <= aspect * tolerance)
    return ok



class AppearanceScorer:
    """Tracker ``appearance`` callback for a tracking worker that does not own the
    DetectionStage: Eq. 4 similarity of the raw tracked box to the latest prototype
    (pushed with :meth:`set_prototype`, e.g. received from the detection worker).
    Returns None (PSR-only confidence) until a prototype is set."""

    def __init__(self, descriptor: Descriptor, prototype: np.ndarray | None = None) -> None:
        self.descriptor = descriptor
        self._proto = None if prototype is None else np.asarray(prototype, np.float32).reshape(-1)

    def set_prototype(self, vector: np.ndarray) -> None:
        v = np.asarray(vector, np.float32).reshape(-1)
        if v.shape != (self.descriptor.dim,):
            raise ValueError(f"prototype dim {v.shape} != descriptor dim {self.descriptor.dim}")
        self._proto = v

    def __call__(self, image: np.ndarray, box: np.ndarray) -> float | None:
        if self._proto is None:
            return None
        try:
            f = self.descriptor.describe(image, [Candidate(box)])[0]
        except ValueError:
            return 0.0  # box left the image: nothing of the target to see
        return float(cosine_similarity(self._proto, f[None])[0])

