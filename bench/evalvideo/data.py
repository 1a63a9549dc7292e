"""Sequence loaders for `oavat eval-video`: VOT, DTB70, UAVDT (SOT) folders and plain video files.

A :class:`Sequence` is a name, a frame source (lazy: frames are decoded one at a time), the
ground truth as an (N, 4) float64 array of **[cx, cy, w, h] px** (docs/CONVENTIONS.md) and a
boolean ``valid`` (N,) mask. Ground-truth files are read with :func:`parse_gt_file`:

* one line per frame, numbers separated by commas, whitespace, tabs or semicolons;
* 4 numbers: ``x, y, w, h`` (top-left corner, width, height; taken as 0-based pixels, as the
  authors' evaluation script does: a 1 px shift at most for 1-based files);
* 6 or more (an even count; VOT: 8): a polygon ``x1, y1, x2, y2, ...`` -> its axis-aligned
  bounding box (min/max of the vertices, the authors' and the usual VOT-to-box conversion);
* an empty line, ``nan`` values, or w/h <= 0 (VOT marks occluded / out-of-view frames with
  ``0,0,0,0`` or NaN): the frame is *invalid*: the pipeline still sees it, the metrics skip it
  (but for the authors' NaN policy, which counts the empty / NaN ones, the ``absent`` frames:
  `bench.eval_video`'s ``quadrant_nan_policy``);
* a UTF-8 byte-order mark (files written on Windows) is ignored;
* a VOT2020+ mask line (starts with ``m``) or any other count: :class:`SequenceError` naming the
  file and line.

Layouts (``detect_layout`` picks one when ``--layout auto``):

* ``vot``: ``SEQ/groundtruth.txt`` + frames ``SEQ/*.jpg|png`` or ``SEQ/color/*.jpg`` (VOT2020+).
* ``dtb70``: ``SEQ/groundtruth_rect.txt`` + ``SEQ/img/*.jpg`` (also the OTB-100 layout).
* ``uavdt``: UAVDT single-object benchmark (UAV-benchmark-S): frames ``SEQ/img*.jpg``; ground truth
  ``SEQ_gt.txt`` looked for in ``SEQ/``, next to ``SEQ/`` and in ``anno/`` next to or above it
  (``UAV-benchmark-SOT_v1.0/anno/S0101_gt.txt``), or given with ``--gt``. The multi-object
  files (``*_gt_whole.txt``, ``frame,id,x,y,w,h,...``) are not supported.
* ``video``: an .mp4/.avi/.mov/.mkv file read with OpenCV, ground truth from ``--gt FILE``.

The number of ground-truth lines must equal the number of frames (SequenceError with both numbers).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

__all__ = ["SequenceError", "Sequence", "parse_gt_file", "parse_gt_line", "detect_layout", "load_sequence",
           "expand_inputs", "LAYOUTS", "VIDEO_EXT", "IMAGE_EXT"]

LAYOUTS = ("auto", "vot", "dtb70", "uavdt", "video")
VIDEO_EXT = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
IMAGE_EXT = (".jpg", ".jpeg", ".png", ".bmp")
_SEP = re.compile(r"[,\s;]+")


class SequenceError(ValueError):
    """A sequence cannot be evaluated (missing folder/file, bad ground truth, unreadable frame)."""


def _natural_key(p: Path) -> list:
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", p.name)]


def parse_gt_line(line: str, where: str = "ground truth") -> np.ndarray | None:
    """One ground-truth line -> [cx, cy, w, h] float64, or None for an invalid (occluded/NaN/zero) frame."""
    s = line.strip()
    if not s:
        return None
    if s[0] in "mM":
        raise SequenceError(f"{where}: VOT mask annotations ('m...' lines) are not supported, got {s[:40]!r}")
    try:
        vals = [float(v) for v in _SEP.split(s) if v]
    except ValueError as exc:
        raise SequenceError(f"{where}: cannot parse numbers from {s[:60]!r}") from exc
    if len(vals) == 4:
        x, y, w, h = vals
    elif len(vals) >= 6 and len(vals) % 2 == 0:
        xs, ys = vals[0::2], vals[1::2]
        if not all(math.isfinite(v) for v in vals):
            return None
        x, y = min(xs), min(ys)
        w, h = max(xs) - x, max(ys) - y
    else:
        raise SequenceError(f"{where}: expected 4 numbers (x,y,w,h) or an even count >= 6 (polygon), "
                            f"got {len(vals)}: {s[:60]!r}")
    if not all(math.isfinite(v) for v in (x, y, w, h)) or w <= 0 or h <= 0:
        return None
    return np.array([x + w / 2.0, y + h / 2.0, w, h], dtype=np.float64)


def is_absent_line(line: str) -> bool:
    """Whether a ground-truth line says the target is absent (empty, or a NaN value: VOT-LT's mark),
    as opposed to a zero-size box (also invalid, but skipped by the authors' NaN policy too)."""
    s = line.strip()
    return not s or "nan" in s.lower()


def parse_gt_file(path: str | Path, absent: list[bool] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a ground-truth file -> (boxes (N, 4) [cx, cy, w, h] with NaN rows for invalid frames, valid (N,) bool).

    Trailing empty lines are dropped; an empty line inside the file is an invalid frame. ``absent``
    (a list, filled in place): per frame, `is_absent_line`.
    """
    p = Path(path)
    if not p.is_file():
        raise SequenceError(f"ground-truth file not found: {p}")
    lines = p.read_text(encoding="utf-8-sig", errors="replace").splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise SequenceError(f"ground-truth file is empty: {p}")
    boxes = np.full((len(lines), 4), np.nan)
    valid = np.zeros(len(lines), dtype=bool)
    for i, line in enumerate(lines):
        b = parse_gt_line(line, f"{p}:{i + 1}")
        if b is not None:
            boxes[i], valid[i] = b, True
    if absent is not None:
        absent[:] = [not v and is_absent_line(line) for v, line in zip(valid, lines)]
    return boxes, valid


def _images_in(folder: Path, prefix: str = "") -> list[Path]:
    return sorted((p for p in folder.iterdir()
                   if p.is_file() and p.suffix.lower() in IMAGE_EXT and p.name.startswith(prefix)),
                  key=_natural_key)


@dataclass
class Sequence:
    """One evaluation sequence. ``frames()`` yields RGB uint8 (H, W, 3), blocking file/decoder I/O."""

    name: str
    layout: str
    gt: np.ndarray          # (N, 4) [cx, cy, w, h] px, NaN rows where invalid
    valid: np.ndarray       # (N,) bool
    fps: float
    image_paths: list[Path] | None = None
    video_path: Path | None = None
    gt_path: Path | None = None
    absent: np.ndarray | None = None   # (N,) bool: invalid because empty / NaN (None: no such frame)

    def __len__(self) -> int:
        return int(self.gt.shape[0])

    def frames(self) -> Iterator[np.ndarray]:
        if self.image_paths is not None:
            for i, p in enumerate(self.image_paths):
                bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if bgr is None:
                    raise SequenceError(f"{self.name}: unreadable frame {i} ({p})")
                yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            return
        cap = cv2.VideoCapture(str(self.video_path))
        if not cap.isOpened():
            raise SequenceError(f"{self.name}: cannot open video {self.video_path}")
        try:
            i = 0
            while True:
                ok, bgr = cap.read()
                if not ok:
                    break
                if bgr is None or bgr.ndim != 3:
                    raise SequenceError(f"{self.name}: unreadable frame {i} in {self.video_path}")
                yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                i += 1
        finally:
            cap.release()


def count_video_frames(path: Path) -> tuple[int, float]:
    """Decode-count the frames of a video (the container's frame count is not trusted) and read its fps."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise SequenceError(f"cannot open video {path} (not a video OpenCV can decode?)")
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        n = 0
        while cap.grab():
            n += 1
    finally:
        cap.release()
    if n == 0:
        raise SequenceError(f"video {path} has no decodable frame")
    return n, fps


def _find_uavdt_gt(seq: Path) -> Path | None:
    name = f"{seq.name}_gt.txt"
    for c in (seq / name, seq.parent / name, seq.parent / "anno" / name, seq.parent.parent / "anno" / name):
        if c.is_file():
            return c
    for c in sorted(seq.parent.parent.glob(f"*/anno/{name}")):
        return c
    return None


def detect_layout(path: Path) -> str | None:
    """Guess the layout of ``path`` (None: not a sequence; maybe a folder of sequences)."""
    if path.is_file():
        return "video" if path.suffix.lower() in VIDEO_EXT else None
    if not path.is_dir():
        return None
    if (path / "groundtruth.txt").is_file():
        return "vot"
    if (path / "groundtruth_rect.txt").is_file() and (path / "img").is_dir():
        return "dtb70"
    if _images_in(path, "img") and _find_uavdt_gt(path) is not None:
        return "uavdt"
    return None


def expand_inputs(paths: list[str], layout: str) -> list[tuple[Path, str]]:
    """Each input is a sequence (folder or video) or a folder whose sub-folders are sequences."""
    out: list[tuple[Path, str]] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise SequenceError(f"input not found: {p}")
        if layout != "auto":
            if layout == "video" and not p.is_file():
                raise SequenceError(f"--layout video needs a video file, got the folder {p}")
            if layout != "video" and p.is_dir() and detect_layout(p) is None:
                subs = [d for d in sorted(p.iterdir(), key=_natural_key) if d.is_dir() and detect_layout(d) == layout]
                if subs:
                    out += [(d, layout) for d in subs]
                    continue
            out.append((p, layout))
            continue
        lay = detect_layout(p)
        if lay is not None:
            out.append((p, lay))
            continue
        if p.is_dir():
            subs = [(d, detect_layout(d)) for d in sorted(p.iterdir(), key=_natural_key) if d.is_dir()]
            subs = [(d, s) for d, s in subs if s is not None]
            if subs:
                out += subs
                continue
        raise SequenceError(
            f"cannot recognise {p}: expected a video file ({'/'.join(VIDEO_EXT)}), a VOT folder (groundtruth.txt), "
            f"a DTB70 folder (img/ + groundtruth_rect.txt), a UAVDT folder (img*.jpg + <name>_gt.txt), "
            f"or a folder of such sequences; or pass --layout")
    return out


def load_sequence(path: Path, layout: str, gt_file: str | Path | None = None, fps: float | None = None) -> Sequence:
    """Build a :class:`Sequence`; checks that frames and ground-truth lines agree in number."""
    name = path.stem if path.is_file() else path.name
    if layout == "video":
        if not path.is_file():
            raise SequenceError(f"video file not found: {path}")
        if gt_file is None:
            raise SequenceError(f"{name}: a video needs --gt FILE (one x,y,w,h line per frame)")
        gt_path = Path(gt_file)
        absent: list[bool] = []
        gt, valid = parse_gt_file(gt_path, absent)
        n, vfps = count_video_frames(path)
        seq = Sequence(name, layout, gt, valid, fps or vfps or 30.0, video_path=path, gt_path=gt_path,
                       absent=np.array(absent, dtype=bool))
        _check_counts(seq, n)
        return seq
    if not path.is_dir():
        raise SequenceError(f"sequence folder not found: {path}")
    if layout == "vot":
        gt_path = Path(gt_file) if gt_file else path / "groundtruth.txt"
        img_dir = path / "color" if (path / "color").is_dir() else path
        images = _images_in(img_dir)
    elif layout == "dtb70":
        gt_path = Path(gt_file) if gt_file else path / "groundtruth_rect.txt"
        img_dir = path / "img"
        if not img_dir.is_dir():
            raise SequenceError(f"{name}: DTB70 layout needs the frame folder {img_dir}")
        images = _images_in(img_dir)
    elif layout == "uavdt":
        found = Path(gt_file) if gt_file else _find_uavdt_gt(path)
        if found is None:
            raise SequenceError(f"{name}: UAVDT ground truth {name}_gt.txt not found in {path}, {path.parent} "
                                f"or an anno/ folder; pass --gt")
        gt_path, img_dir = found, path
        images = _images_in(path, "img") or _images_in(path)
    else:
        raise SequenceError(f"unknown layout {layout!r}; one of {', '.join(LAYOUTS[1:])}")
    if not images:
        raise SequenceError(f"{name}: no frames ({'/'.join(IMAGE_EXT)}) in {img_dir}")
    absent = []
    gt, valid = parse_gt_file(gt_path, absent)
    seq = Sequence(name, layout, gt, valid, fps or 30.0, image_paths=images, gt_path=gt_path,
                   absent=np.array(absent, dtype=bool))
    _check_counts(seq, len(images))
    return seq


def _check_counts(seq: Sequence, n_frames: int) -> None:
    if n_frames != len(seq):
        raise SequenceError(f"{seq.name}: {n_frames} frames but {len(seq)} ground-truth lines in {seq.gt_path}")
    if not seq.valid.any():
        raise SequenceError(f"{seq.name}: no valid ground-truth box (all lines are NaN/zero) in {seq.gt_path}")
