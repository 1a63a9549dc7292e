"""Why a closed-loop episode failed: a class read from its trace, a strip of frames around the loss
and a top-down view of what the drone, the target and the pipeline's prediction did after it.

Used by ``oavat bench track --failures``. Functions over what `bench.track` records (trace rows in
``TRACE_COLUMNS`` order, world positions); no simulator, no pipeline.

The loss step is the last step on which the target counted as visible (the paper's rule) before
the final invisible streak (the one that ended the episode, or ran to its end). Classes, first
match wins:

- ``identity``: before the loss the box was not on the target (IoU with its ground-truth amodal
  box <= 0.1 on most of the ``window`` steps that have a box; a policy without a pipeline records
  none), or the target was never visible: the pipeline followed someone or something else.
- ``wrong_lock``: ``after`` steps past the loss the pipeline is in TRACK although the target is
  invisible: it took a look-alike or the background for the target.
- ``overshoot``: during the streak the drone came within ``near_m`` of the target: it flew past
  or into a target it could not see.
- ``out_of_view``: at the loss the target left the image (|bearing| > ``half_fov_deg``, the
  simulator camera's 70.2 deg horizontal FOV halved) or the range limit (> ``far_m``, the metric's).
- ``hidden``: otherwise: the target went behind something in view and coasting / re-detection /
  planning did not bring it back within the streak.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from bench.track import TRACE_COLUMNS

FAILURE_KINDS = ("identity", "wrong_lock", "overshoot", "out_of_view", "hidden")


@dataclass(frozen=True)
class FailureReport:
    kind: str                 # one of FAILURE_KINDS
    lost_step: int            # last visible step before the final streak (-1: never visible)
    rho_m: float              # range and bearing of the target one step after the loss
    theta_deg: float
    visible_fraction: float   # its visible fraction one step after the loss
    phase_after: str          # the pipeline's phase `after` steps past the loss ("-" without one)
    min_rho_m: float          # closest approach during the streak

    def as_dict(self) -> dict:
        return asdict(self)


def lost_step(rows: Sequence[Sequence]) -> int:
    """Index of the last visible row before the final invisible streak (-1 if none was visible)."""
    vis = TRACE_COLUMNS.index("visible")
    k = len(rows) - 1
    while k >= 0 and not int(rows[k][vis]):
        k -= 1
    return k


def classify(rows: Sequence[Sequence], window: int = 10, after: int = 15, near_m: float = 1.0,
             half_fov_deg: float = 35.1, far_m: float = 7.5) -> FailureReport:
    """Class of a failed episode from its trace rows (TRACE_COLUMNS order, one per step).

    Raises ValueError on an empty trace or rows of the wrong width."""
    if not rows:
        raise ValueError("classify: the trace is empty")
    if any(len(r) != len(TRACE_COLUMNS) for r in rows):
        raise ValueError(f"classify: every row needs {len(TRACE_COLUMNS)} values ({', '.join(TRACE_COLUMNS)})")
    col = {name: i for i, name in enumerate(TRACE_COLUMNS)}
    k = lost_step(rows)
    nxt = rows[min(k + 1, len(rows) - 1)]
    streak = rows[k + 1:] or rows[-1:]
    later = rows[min(k + after, len(rows) - 1)]
    min_rho = float(min(float(r[col["rho_m"]]) for r in streak))
    report = dict(lost_step=k, rho_m=float(nxt[col["rho_m"]]), theta_deg=float(nxt[col["theta_deg"]]),
                  visible_fraction=float(nxt[col["visible_fraction"]]), phase_after=str(later[col["phase"]]),
                  min_rho_m=min_rho)
    before = [float(r[col["iou"]]) for r in rows[max(0, k - window):k + 1]]
    boxed = [v for v in before if v >= 0.0]   # -1: no box recorded (a policy without a pipeline)
    on_target = np.mean([v > 0.1 for v in boxed]) if boxed else 1.0
    if k < 0 or on_target < 0.5:
        kind = "identity"
    elif str(later[col["phase"]]) == "track" and not int(later[col["visible"]]):
        kind = "wrong_lock"
    elif min_rho < near_m:
        kind = "overshoot"
    elif abs(report["theta_deg"]) > half_fov_deg or report["rho_m"] > far_m:
        kind = "out_of_view"
    else:
        kind = "hidden"
    return FailureReport(kind=kind, **report)


def draw_box(image: np.ndarray, box: np.ndarray | None, colour: tuple[int, int, int]) -> None:
    """Outline ``box`` [cx, cy, w, h] px on ``image`` (H, W, 3) uint8 in place (clipped)."""
    if box is None or not np.all(np.isfinite(box)):
        return
    import cv2
    cx, cy, w, h = (float(v) for v in box)
    cv2.rectangle(image, (int(round(cx - w / 2)), int(round(cy - h / 2))),
                  (int(round(cx + w / 2)), int(round(cy + h / 2))), colour, 1)


def montage(tiles: Sequence[np.ndarray], columns: int = 4) -> np.ndarray:
    """Tiles (H, W, 3) uint8, all the same size, in rows of ``columns`` (the last padded black)."""
    if not tiles:
        raise ValueError("montage: no tiles")
    shape = tiles[0].shape
    if any(t.shape != shape for t in tiles):
        raise ValueError("montage: tiles differ in size")
    pad = [np.zeros_like(tiles[0])] * ((-len(tiles)) % columns)
    ts = list(tiles) + pad
    return np.vstack([np.hstack(ts[i:i + columns]) for i in range(0, len(ts), columns)])


def topdown(obstacles: Sequence, drone: np.ndarray, target: np.ndarray, predicted: np.ndarray,
            lost: int, title: str = "", margin_m: float = 2.0) -> np.ndarray:
    """Top-down view (RGB uint8 image) of the steps from ``lost`` - 8 on: obstacle footprints
    (``sim.maps.Obstacle``-like: cx, cy, hx, hy), the target's path (red), the drone's (blue,
    triangle at its last position), the pipeline's world-frame prediction of the target (orange;
    NaN rows where it had none) and both positions at the loss (circles).

    drone, target, predicted: (T, 2) world metres per step. Blocking (matplotlib, ~50 ms)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d, g, q = (np.asarray(a, dtype=np.float64).reshape(-1, 2) for a in (drone, target, predicted))
    if not (len(d) == len(g) == len(q)) or len(d) == 0:
        raise ValueError(f"topdown: drone, target and predicted need the same number of steps > 0, "
                         f"got {len(d)}, {len(g)}, {len(q)}")
    lo = min(max(lost - 8, 0), len(d) - 1)
    k = min(max(lost, 0), len(d) - 1)
    d, g, q = d[lo:], g[lo:], q[lo:]
    pts = np.vstack([d, g, q[np.all(np.isfinite(q), axis=1)]])
    x0, y0 = pts.min(axis=0) - margin_m
    x1, y1 = pts.max(axis=0) + margin_m
    fig, ax = plt.subplots(figsize=(4.0, 4.0), dpi=100)
    for ob in obstacles:
        ax.add_patch(plt.Rectangle((ob.cx - ob.hx, ob.cy - ob.hy), 2 * ob.hx, 2 * ob.hy, color="0.7", zorder=0))
    ax.plot(g[:, 0], g[:, 1], color="tab:red", lw=1.2, label="target")
    ax.plot(d[:, 0], d[:, 1], color="tab:blue", lw=1.2, label="drone")
    ax.plot(q[:, 0], q[:, 1], color="tab:orange", lw=1.0, ls="--", label="predicted target")
    j = k - lo
    ax.scatter([g[j, 0]], [g[j, 1]], color="tab:red", s=25, zorder=3)
    ax.scatter([d[j, 0]], [d[j, 1]], color="tab:blue", s=25, zorder=3, label="at the loss")
    ax.scatter([d[-1, 0]], [d[-1, 1]], color="tab:blue", marker="^", s=30, zorder=3)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)
    ax.legend(fontsize=6, loc="best")
    ax.set_title(title, fontsize=7)
    fig.tight_layout()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
    plt.close(fig)
    return image
