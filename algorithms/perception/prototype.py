"""Instance-aware offline prototype (paper Sec. 3.1, Eqs. 2-3).

``build_prototype`` finds the target in the reference image (or takes an
explicit box), adds horizontal and vertical flips (and optional generated views
from ``extra_views`` together with their flips), describes every crop and
aggregates::

    f~ = normalize(f_ref + mean_i f_i)          (Eq. 3)

Flipped views reuse the reference mask, flipped with the image (the geometry is
known, no re-segmentation). Generated views are segmented and their dominant
candidate is used. Prototypes are saved as ``.npz`` without pickle.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from algorithms.perception.descriptor import Descriptor, l2_normalize
from algorithms.perception.segmenter import Segmenter
from algorithms.types import Candidate, iou_matrix, validate_box, validate_image

__all__ = [
    "Prototype", "NoTargetError", "AmbiguousTargetError", "aggregate_prototype", "flip_candidate",
    "select_target", "build_prototype",
]

log = logging.getLogger(__name__)

ExtraViews = Callable[[np.ndarray], Sequence["np.ndarray | tuple[np.ndarray, Any]"]]


class NoTargetError(ValueError):
    """The segmenter found no candidate in the reference image."""


class AmbiguousTargetError(ValueError):
    """Several reference candidates are about equally likely; name the target's box or crop the image."""

    def __init__(self, message: str, boxes: list[list[float]]) -> None:
        super().__init__(message)
        self.boxes = boxes


@dataclass
class Prototype:
    """Unit-norm prototype ``vector`` (D,) float32 of descriptor ``descriptor_name``."""

    vector: np.ndarray
    descriptor_name: str
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        v = np.asarray(self.vector, dtype=np.float64).reshape(-1)
        if v.size == 0 or not np.all(np.isfinite(v)):
            raise ValueError(f"Prototype.vector must be non-empty and finite, got shape {v.shape}")
        self.vector = l2_normalize(v).astype(np.float32)

    @property
    def dim(self) -> int:
        return int(self.vector.shape[0])

    def save(self, path: str | Path) -> None:
        """Write ``.npz`` (vector, descriptor_name, dim, metadata JSON). Blocking file I/O."""
        np.savez(Path(path), vector=self.vector, descriptor_name=np.array(self.descriptor_name),
                 dim=np.array(self.dim), metadata=np.array(json.dumps(self.metadata)))

    @classmethod
    def load(cls, path: str | Path, expect_descriptor: str | None = None) -> "Prototype":
        """Read a file written by :meth:`save` (``allow_pickle=False``).

        ValueError if the file is not one (empty, truncated, another format), keys are missing,
        ``dim`` disagrees with the vector, or the descriptor differs from ``expect_descriptor``;
        FileNotFoundError if there is none.
        """
        try:
            with np.load(Path(path), allow_pickle=False) as z:
                missing = [k for k in ("vector", "descriptor_name", "dim", "metadata") if k not in z]
                if not missing:
                    vec, name, dim = z["vector"], str(z["descriptor_name"]), int(z["dim"])
                    meta = json.loads(str(z["metadata"]))
        except FileNotFoundError:
            raise
        except Exception as exc:  # empty, truncated, not an npz, a non-scalar dim, bad JSON
            raise ValueError(f"prototype file {path} cannot be read: {type(exc).__name__}: {exc}") from exc
        if missing:
            raise ValueError(f"prototype file {path} lacks key {missing[0]!r}")
        if vec.shape != (dim,):
            raise ValueError(f"prototype file {path}: vector shape {vec.shape} != dim {dim}")
        if expect_descriptor is not None and name != expect_descriptor:
            raise ValueError(f"prototype descriptor {name!r} != expected {expect_descriptor!r}")
        return cls(vec, name, meta)


def aggregate_prototype(f_ref: np.ndarray, f_aug: np.ndarray | None) -> np.ndarray:
    """Eq. 3 on raw rows: ``(f_ref + mean(f_aug)) / ||.||``; with no augmented rows, ``f_ref/||f_ref||``."""
    ref = np.asarray(f_ref, dtype=np.float64).reshape(-1)
    if f_aug is None or len(f_aug) == 0:
        return l2_normalize(ref)
    aug = np.atleast_2d(np.asarray(f_aug, dtype=np.float64))
    if aug.shape[1] != ref.shape[0]:
        raise ValueError(f"augmented feature dim {aug.shape[1]} != reference dim {ref.shape[0]}")
    return l2_normalize(ref + aug.mean(axis=0))


def flip_candidate(image: np.ndarray, cand: Candidate, axis: str) -> tuple[np.ndarray, Candidate]:
    """Flip the image and the candidate's box/mask: ``axis`` 'h' (left-right) or 'v' (up-down)."""
    h, w = image.shape[:2]
    b = cand.box.copy()
    if axis == "h":
        img, b[0] = image[:, ::-1], w - b[0]
        mask = None if cand.mask is None else cand.mask[:, ::-1]
    elif axis == "v":
        img, b[1] = image[::-1, :], h - b[1]
        mask = None if cand.mask is None else cand.mask[::-1, :]
    else:
        raise ValueError(f"axis must be 'h' or 'v', got {axis!r}")
    return np.ascontiguousarray(img), Candidate(b, None if mask is None else np.ascontiguousarray(mask), cand.score)


def select_target(candidates: Sequence[Candidate], box: np.ndarray | None = None,
                  dominance: float = 1.5) -> Candidate:
    """Pick the target among reference-image candidates.

    With ``box``: the candidate overlapping it best (IoU >= 0.3, keeps its mask),
    otherwise the box itself without mask. Without: the candidate with the largest
    ``score * area`` if it beats the runner-up by ``dominance``; NoTargetError if
    there is none, AmbiguousTargetError if it does not dominate.
    """
    if box is not None:
        b = validate_box(box, "reference box")
        if candidates:
            ious = iou_matrix(b, np.stack([c.box for c in candidates]))[0]
            j = int(np.argmax(ious))
            if ious[j] >= 0.3:
                return candidates[j]
        return Candidate(b, None, 1.0)
    if not candidates:
        raise NoTargetError("no candidate of the target category in the reference image")
    weight = np.array([c.score * c.box[2] * c.box[3] for c in candidates])
    order = np.argsort(-weight)
    if len(candidates) > 1 and weight[order[0]] < dominance * weight[order[1]]:
        boxes = [candidates[i].box.round(1).tolist() for i in order]
        raise AmbiguousTargetError(
            f"{len(candidates)} candidates in the reference image and none dominates "
            f"(score*area {weight[order[0]]:.0f} vs {weight[order[1]]:.0f}); name the target's box "
            f"(cx, cy, w, h px) or crop the image to it; candidates: {boxes}", boxes)
    return candidates[int(order[0])]


def build_prototype(reference_rgb: np.ndarray, segmenter: Segmenter | None, descriptor: Descriptor, *,
                    box: np.ndarray | None = None, aux: Any = None, augment: bool = True,
                    extra_views: ExtraViews | None = None, views_required: bool = False) -> Prototype:
    """Offline prototype of the target in ``reference_rgb`` (H, W, 3) uint8.

    ``segmenter`` may be None only when ``box`` is given. ``augment`` adds the
    h/v flips (the ablation switch). ``extra_views(reference) -> [image | (image, aux)]``
    supplies generated views, each segmented and flipped like the reference; a view without
    one clear target is skipped (logged) unless ``views_required``, when its NoTargetError /
    AmbiguousTargetError is raised with ``view`` (its 0-based index among the views) set.
    Blocking (descriptor forward passes).
    """
    validate_image(reference_rgb, "reference_rgb")
    if segmenter is None and box is None:
        raise ValueError("build_prototype needs a segmenter or an explicit box")
    cands = segmenter.segment(reference_rgb, aux) if segmenter is not None else []
    target = select_target(cands, box)
    f_ref = descriptor.describe(reference_rgb, [target])[0]
    aug_feats: list[np.ndarray] = []
    if augment:
        for ax in ("h", "v"):
            img, c = flip_candidate(reference_rgb, target, ax)
            aug_feats.append(descriptor.describe(img, [c])[0])
    n_views = 0
    if extra_views is not None:
        for k, view in enumerate(extra_views(reference_rgb)):
            img, vaux = view if isinstance(view, tuple) else (view, None)
            validate_image(img, "extra view")
            if segmenter is None:
                raise ValueError("extra_views need a segmenter to find the target in generated views")
            try:
                c = select_target(segmenter.segment(img, vaux))
            except (NoTargetError, AmbiguousTargetError) as exc:
                if views_required:
                    exc.view = k
                    raise
                log.warning("skipping extra view %d: %s", k + 1, exc)
                continue
            n_views += 1
            aug_feats.append(descriptor.describe(img, [c])[0])
            if augment:
                for ax in ("h", "v"):
                    fi, fc = flip_candidate(img, c, ax)
                    aug_feats.append(descriptor.describe(fi, [fc])[0])
    vec = aggregate_prototype(f_ref, np.stack(aug_feats) if aug_feats else None)
    meta = {"augment": bool(augment), "n_aug": len(aug_feats), "n_generated_views": n_views,
            "ref_box": target.box.round(2).tolist(), "has_mask": target.mask is not None,
            "image_size": [int(reference_rgb.shape[1]), int(reference_rgb.shape[0])]}
    return Prototype(vec, descriptor.name, meta)
