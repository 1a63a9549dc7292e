"""Matplotlib (Agg) figures for the planner benchmark: paths over the occupancy grid, loss curves."""
from __future__ import annotations

import os
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from algorithms.planning.geometry import body_to_world  # noqa: E402

COLOURS = {"expert": "tab:green", "full": "tab:blue", "nobox": "tab:orange", "straight": "tab:red", "world": "tab:purple"}


def draw_paths(ax: "plt.Axes", grid: np.ndarray, origin: np.ndarray, resolution: float, tracker_pose: np.ndarray,
               target_xy: np.ndarray, paths_body: Mapping[str, np.ndarray], image: np.ndarray | None = None) -> None:
    """Draw the occupancy grid (world frame), tracker (with heading), target and body-frame paths."""
    rows, cols = grid.shape
    ext = [origin[0] - resolution / 2, origin[0] + (cols - 0.5) * resolution,
           origin[1] - resolution / 2, origin[1] + (rows - 0.5) * resolution]
    ax.imshow(grid, origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=1.5, interpolation="nearest")
    x, y, yaw = (float(v) for v in tracker_pose)
    ax.plot([x], [y], "k^", ms=7)
    ax.arrow(x, y, 0.6 * np.cos(yaw), 0.6 * np.sin(yaw), head_width=0.15, color="k")
    ax.plot([target_xy[0]], [target_xy[1]], "m*", ms=11)
    for name, wp in paths_body.items():
        w = body_to_world(np.vstack([np.zeros((1, 2)), np.asarray(wp)]), tracker_pose)
        ax.plot(w[:, 0], w[:, 1], "-o", ms=3, color=COLOURS.get(name, None), label=name)
    pts = np.vstack([np.array([[x, y]]), np.asarray(target_xy).reshape(1, 2)])
    lo, hi = pts.min(axis=0) - 3.5, pts.max(axis=0) + 3.5
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def save_path_figure(path: str | os.PathLike[str], samples: Sequence[dict], ncols: int = 4) -> None:
    """One panel pair (image above, map below) per sample dict with keys image, grid, grid_origin,
    resolution, tracker_pose, target_xy, paths (name -> (T, 2) body waypoints), title."""
    n = len(samples)
    ncols = min(ncols, max(n, 1))
    nrows = int(np.ceil(n / ncols))
    fig, axes = plt.subplots(2 * nrows, ncols, figsize=(3.2 * ncols, 5.6 * nrows), squeeze=False)
    for i, s in enumerate(samples):
        r, c = 2 * (i // ncols), i % ncols
        axes[r, c].imshow(s["image"])
        if "box" in s:
            cx, cy, w, h = np.asarray(s["box"]) * np.array([s["image"].shape[1], s["image"].shape[0]] * 2)
            axes[r, c].add_patch(plt.Rectangle((cx - w / 2, cy - h / 2), w, h, fill=False, color="m", lw=1))
        axes[r, c].set_title(s.get("title", ""), fontsize=7)
        axes[r, c].axis("off")
        draw_paths(axes[r + 1, c], s["grid"], s["grid_origin"], s["resolution"], s["tracker_pose"], s["target_xy"], s["paths"])
        if i == 0:
            axes[r + 1, c].legend(fontsize=6, loc="best")
    for j in range(n, nrows * ncols):
        axes[2 * (j // ncols), j % ncols].axis("off")
        axes[2 * (j // ncols) + 1, j % ncols].axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save_loss_figure(path: str | os.PathLike[str], steps: Sequence[int], train_loss: Sequence[float],
                     val_steps: Sequence[int] = (), val_loss: Sequence[float] = ()) -> None:
    """Training (and validation) loss vs optimizer step, log scale."""
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, train_loss, label="train (smoothed)", lw=1)
    if len(val_steps):
        ax.plot(val_steps, val_loss, "o-", label="val", ms=3)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("epsilon MSE")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
