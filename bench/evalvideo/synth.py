"""Real-footage sequences with exact ground truth for the eval-video tests.

OpenCV's ``vtest.avi`` (Debian package ``opencv-doc``: real pedestrians, 768x576) has no ground
truth, so :func:`make_sequence` builds a *semi-synthetic* one: real background frames from the
second half of the clip (real walkers included, as distractors), onto which one real person crop
(frame 0, the walker at ~(514, 197) px) is alpha-blended along a known path. The pasted box is the
ground truth, exact by construction. Frames keep the native 768x576 (the detector needs the walkers' native ~15-30 px width).
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

VTEST = Path("/usr/share/doc/opencv-doc/examples/data/vtest.avi")
_CROP_NATIVE = (500, 160, 29, 73)     # x, y, w, h of the walker in frame 0 (native px), from SSDLite + a look
SCALE = 1.0
PATCH_ZOOM = 1.0


def have_vtest() -> bool:
    return VTEST.is_file()




def _read_frames(start: int, n: int) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(VTEST))
    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    out = []
    for _ in range(n):
        ok, bgr = cap.read()
        if not ok:
            break
        out.append(cv2.resize(bgr, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA))
    cap.release()
    if len(out) < n:
        raise RuntimeError(f"vtest.avi gave {len(out)} of {n} frames from {start}")
    return out


def _patch() -> tuple[np.ndarray, np.ndarray]:
    first = _read_frames(0, 1)[0]
    x, y, w, h = (int(round(v * SCALE)) for v in _CROP_NATIVE)
    crop = first[y:y + h, x:x + w]
    crop = cv2.resize(crop, None, fx=PATCH_ZOOM, fy=PATCH_ZOOM, interpolation=cv2.INTER_CUBIC)
    ph, pw = crop.shape[:2]
    alpha = np.zeros((ph, pw), np.float32)
    cv2.ellipse(alpha, (pw // 2, ph // 2), (int(pw * 0.48), int(ph * 0.5)), 0, 0, 360, 1.0, -1)
    alpha = cv2.GaussianBlur(alpha, (0, 0), 1.5)[..., None]
    return crop, alpha


def path_centre(t: int, size: tuple[int, int], period: float = 150.0) -> tuple[float, float]:
    """Known target path: a horizontal sweep between 20 % and 80 % of the width, gentle vertical motion on the road."""
    w, h = size
    cx = w / 2 + 0.3 * w * math.sin(2 * math.pi * t / period)
    cy = 0.45 * h + 0.06 * h * math.sin(2 * math.pi * t / (1.7 * period) + 0.5)
    return cx, cy


def make_sequence(n: int, bg_start: int = 420, period: float = 150.0, phase0: int = 0):
    """-> (frames BGR list, gt (n, 4) x,y,w,h top-left px)."""
    bgs = _read_frames(bg_start, n)
    crop, alpha = _patch()
    ph, pw = crop.shape[:2]
    frames, gt = [], []
    for t, bg in enumerate(bgs):
        hh, ww = bg.shape[:2]
        cx, cy = path_centre(t + phase0, (ww, hh), period)
        x0, y0 = int(round(cx - pw / 2)), int(round(cy - ph / 2))
        x0, y0 = min(max(x0, 0), ww - pw), min(max(y0, 0), hh - ph)
        roi = bg[y0:y0 + ph, x0:x0 + pw].astype(np.float32)
        bg[y0:y0 + ph, x0:x0 + pw] = (alpha * crop + (1 - alpha) * roi).astype(np.uint8)
        frames.append(bg)
        gt.append((float(x0), float(y0), float(pw), float(ph)))
    return frames, np.array(gt)


def write_gt(path: Path, gt: np.ndarray, sep: str = ",", polygon: bool = False) -> None:
    lines = []
    for x, y, w, h in gt:
        if not np.isfinite([x, y, w, h]).all() or w <= 0:
            lines.append("nan,nan,nan,nan" if not polygon else ",".join(["nan"] * 8))
        elif polygon:
            lines.append(sep.join(f"{v:.2f}" for v in (x, y, x + w, y, x + w, y + h, x, y + h)))
        else:
            lines.append(sep.join(f"{v:.2f}" for v in (x, y, w, h)))
    path.write_text("\n".join(lines) + "\n")


def write_images(folder: Path, frames: list[np.ndarray], pattern: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / pattern.format(i + 1)), f)


def write_video(path: Path, frames: list[np.ndarray], fps: float = 25.0) -> None:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    if not vw.isOpened():
        raise RuntimeError("cv2.VideoWriter(MJPG) unavailable")
    for f in frames:
        vw.write(f)
    vw.release()


SEQUENCES = (("vt_s300_p150", 300, 150.0, 0), ("vt_s420_p150", 420, 150.0, 0), ("vt_s540_p100_left", 540, 100.0, 50))


def main(argv: "list[str] | None" = None) -> int:
    """`python -m bench.evalvideo.synth OUT`: the three semi-synthetic DTB70-layout sequences used
    for the eval-video figures (real vtest.avi backgrounds and walkers, one pasted person with
    exact ground truth). Needs Debian's opencv-doc (vtest.avi)."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m bench.evalvideo.synth")
    p.add_argument("out", type=Path)
    p.add_argument("--frames", type=int, default=250)
    args = p.parse_args(argv)
    if not have_vtest():
        print("vtest.avi not found: apt-get install opencv-doc", file=sys.stderr)
        return 2
    cap = cv2.VideoCapture(str(VTEST))
    available = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    longest = available - max(start for _, start, _, _ in SEQUENCES)
    if not 1 <= args.frames <= longest:
        print(f"--frames must be in [1, {longest}]: the last sequence starts at frame "
              f"{max(start for _, start, _, _ in SEQUENCES)} of vtest.avi's {available}", file=sys.stderr)
        return 2
    for name, start, period, phase in SEQUENCES:
        frames, gt = make_sequence(args.frames, bg_start=start, period=period, phase0=phase)
        write_images(args.out / name / "img", frames, "{:05d}.jpg")
        write_gt(args.out / name / "groundtruth_rect.txt", gt)
        print(f"wrote {args.out / name} ({len(frames)} frames)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
