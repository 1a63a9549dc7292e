"""Synthetic tracking sequences for the algorithm tests (no files, deterministic).

A textured background larger than the view pans slowly (camera motion); person-
like figures (head, shirt, trousers, with texture and per-frame noise) are pasted
at known positions; an optional wall occludes them. Ground truth comes from the
paste positions; label images carry anonymous, per-frame shuffled instance ids.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


def background(w: int, h: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(60, 200, size=(h // 8, w // 8, 3)).astype(np.uint8)
    bg = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    fine = rng.integers(-25, 25, size=(h, w, 3))
    return np.clip(bg.astype(np.int32) + fine, 0, 255).astype(np.uint8)


def person(w: int, h: int, shirt: tuple[int, int, int], trousers: tuple[int, int, int],
           seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """RGB sprite (h, w, 3) and its bool mask."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.uint8)
    mask = np.zeros((h, w), np.uint8)
    head_h = int(0.18 * h)
    cv2.ellipse(img, (w // 2, head_h // 2 + 1), (w // 4, head_h // 2), 0, 0, 360, (220, 180, 150), -1)
    cv2.ellipse(mask, (w // 2, head_h // 2 + 1), (w // 4, head_h // 2), 0, 0, 360, 1, -1)
    torso = (head_h, int(0.55 * h))
    img[torso[0]:torso[1], 1:w - 1] = shirt
    mask[torso[0]:torso[1], 1:w - 1] = 1
    for y in range(torso[0], torso[1], 6):  # stripes give the correlation filter texture
        img[y:y + 2, 1:w - 1] = np.clip(np.array(shirt) * 0.6, 0, 255).astype(np.uint8)
    legs = (torso[1], h)
    img[legs[0]:legs[1], 2:w // 2 - 1] = trousers
    img[legs[0]:legs[1], w // 2 + 1:w - 2] = trousers
    mask[legs[0]:legs[1], 2:w // 2 - 1] = 1
    mask[legs[0]:legs[1], w // 2 + 1:w - 2] = 1
    noise = rng.integers(-12, 12, size=img.shape)
    img = np.clip(img.astype(np.int32) + noise, 0, 255).astype(np.uint8)
    return img, mask.astype(bool)


@dataclass
class Sequence:
    frames: list[np.ndarray] = field(default_factory=list)
    boxes: list[np.ndarray] = field(default_factory=list)        # target gt [cx, cy, w, h] (full extent)
    visible: list[float] = field(default_factory=list)           # visible fraction of the target
    labels: list[np.ndarray] = field(default_factory=list)       # anonymous instance label images
    distractor_boxes: list[np.ndarray] = field(default_factory=list)
    reference: np.ndarray | None = None                          # target alone on a background
    reference_labels: np.ndarray | None = None


def make_sequence(n: int = 80, size: tuple[int, int] = (320, 240), occlude: tuple[int, int] | None = None,
                  distractor: bool = False, seed: int = 0, speed: float = 1.6,
                  target_size: tuple[int, int] = (24, 64)) -> Sequence:
    """``n`` frames; target walks right (``speed`` px/frame) with a sinusoidal bob; camera pans.

    ``occlude=(f0, f1)``: a wall covers the target from frame f0 to f1 (exclusive).
    ``distractor``: a second figure with a green shirt walks the other way.
    """
    w, h = size
    rng = np.random.default_rng(seed)
    big = background(w + 200, h + 100, seed)
    tw, th = target_size
    t_img, t_mask = person(tw, th, (200, 40, 40), (40, 50, 160), seed + 1)
    d_img, d_mask = person(tw, th, (40, 170, 60), (90, 80, 60), seed + 2)
    seq = Sequence()
    wall_color = np.array([120, 110, 100], np.uint8)
    for i in range(n):
        ox, oy = int(50 + 0.8 * i), int(30 + 10 * np.sin(i / 15))
        frame = big[oy:oy + h, ox:ox + w].copy()
        frame = np.clip(frame.astype(np.int16) + rng.integers(-4, 5, frame.shape), 0, 255).astype(np.uint8)
        labels = np.zeros((h, w), np.uint8)
        ids = rng.permutation([1, 2])
        cx = 70 + speed * i
        cy = 120 + 8 * np.sin(i / 8)
        objs = [(cx, cy, t_img, t_mask, ids[0])]
        if distractor:
            objs.append((250 - 1.2 * i, 125 + 6 * np.cos(i / 9), d_img, d_mask, ids[1]))
        for ocx, ocy, im, mk, lab in objs:
            x0, y0 = int(round(ocx - tw / 2)), int(round(ocy - th / 2))
            xs0, ys0 = max(x0, 0), max(y0, 0)
            xs1, ys1 = min(x0 + tw, w), min(y0 + th, h)
            if xs1 <= xs0 or ys1 <= ys0:
                continue
            sub_m = mk[ys0 - y0:ys1 - y0, xs0 - x0:xs1 - x0]
            sub_i = im[ys0 - y0:ys1 - y0, xs0 - x0:xs1 - x0]
            region = frame[ys0:ys1, xs0:xs1]
            region[sub_m] = sub_i[sub_m]
            labels[ys0:ys1, xs0:xs1][sub_m] = lab
        full = int(t_mask.sum())
        if occlude is not None and occlude[0] <= i < occlude[1]:
            x_wall = int(round(cx - 30))
            frame[40:220, max(x_wall, 0):x_wall + 60] = wall_color
            labels[40:220, max(x_wall, 0):x_wall + 60] = 0
        seq.frames.append(frame)
        seq.labels.append(labels)
        seq.boxes.append(np.array([round(cx - tw / 2) + tw / 2, round(cy - th / 2) + th / 2, tw, th], float))
        seq.visible.append(float((labels == ids[0]).sum()) / full)
        if distractor:
            dcx, dcy = objs[1][0], objs[1][1]
            seq.distractor_boxes.append(np.array([round(dcx - tw / 2) + tw / 2, round(dcy - th / 2) + th / 2,
                                                  tw, th], float))
    ref = background(w, h, seed + 7)
    ref_labels = np.zeros((h, w), np.uint8)
    x0, y0 = w // 2 - tw, h // 2 - th  # reference: twice as large, centred
    big_t = cv2.resize(t_img, (2 * tw, 2 * th), interpolation=cv2.INTER_NEAREST)
    big_m = cv2.resize(t_mask.astype(np.uint8), (2 * tw, 2 * th), interpolation=cv2.INTER_NEAREST).astype(bool)
    ref[y0:y0 + 2 * th, x0:x0 + 2 * tw][big_m] = big_t[big_m]
    ref_labels[y0:y0 + 2 * th, x0:x0 + 2 * tw][big_m] = 1
    seq.reference, seq.reference_labels = ref, ref_labels
    return seq
