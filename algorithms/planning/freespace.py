"""Free-space critic: which of the planner's sampled paths stay clear of obstacles.

The diffusion planner sees obstacles only through the image, and a single draw (or the medoid of
several) can clip a corner. ``FreeSpaceNet`` predicts, from the same 160x120 tracker image, a
body-frame occupancy map around the drone (obstacles inflated by the drone radius); the critic
scores each sampled path by the highest predicted occupancy along it, the planner keeps the
medoid of the draws predicted clear, and the critic then nudges that path's waypoints down the
gradient of the (blurred) predicted occupancy, anchored to where the planner put them
(``FreeSpaceCritic.refine``). Target-agnostic: it needs no box. Trained on the planning
data set's occupancy grids (``bench.planner.freespace_train``).

Body-frame grid (``FreeSpaceConfig``): x forward in [x_min, x_max), y left in [y_min, y_max),
square cells of ``cell_m``; row index = x, column index = y. CPU-bound, blocking; no I/O except
``save_freespace`` / ``load_freespace``.
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from algorithms.planning.checkpoint import CheckpointError, load_blob
from algorithms.planning.geometry import BodyGrid, body_to_world

FORMAT = "oavat-freespace"
VERSION = 1


@dataclass(frozen=True)
class FreeSpaceConfig(BodyGrid):
    """Grid extent (m), cell size (m) (``BodyGrid``), input image size (px) and CNN widths."""

    image_width: int = 160
    image_height: int = 120
    channels: tuple[int, ...] = (16, 32, 64, 64)
    hidden: int = 256

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))


class FreeSpaceNet(nn.Module):
    """(B, H, W, 3) uint8 RGB -> (B, rows, cols) occupancy logits in the body frame."""

    def __init__(self, config: FreeSpaceConfig | None = None) -> None:
        super().__init__()
        self.config = config or FreeSpaceConfig()
        c = self.config
        layers: list[nn.Module] = []
        c_in = 3
        for i, ch in enumerate(c.channels):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(c_in, ch, k, stride=2, padding=k // 2), nn.BatchNorm2d(ch), nn.ReLU(inplace=True)]
            c_in = ch
        self.features = nn.Sequential(*layers, nn.AdaptiveAvgPool2d((4, 5)))
        nx, ny = c.shape
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(c_in * 20, c.hidden), nn.ReLU(inplace=True),
                                  nn.Linear(c.hidden, nx * ny))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        c = self.config
        if images.ndim != 4 or tuple(images.shape[1:]) != (c.image_height, c.image_width, 3):
            raise ValueError(f"images must be (B, {c.image_height}, {c.image_width}, 3), got {tuple(images.shape)}")
        x = images.permute(0, 3, 1, 2).float().div(255.0).sub(0.5).div(0.25)
        return self.head(self.features(x)).view(-1, *c.shape)

    @torch.no_grad()
    def predict(self, images: torch.Tensor) -> np.ndarray:
        """Occupancy probabilities (B, rows, cols) float32 in [0, 1]."""
        self.eval()
        return torch.sigmoid(self(images)).cpu().numpy()


def path_points(paths: np.ndarray, spacing_m: float = 0.1) -> list[np.ndarray]:
    """(K, T, 2) body-frame waypoints (start (0, 0) implied) -> per path (N_k, 2) points every
    ``spacing_m`` along its straight segments, ends included."""
    out = []
    for p in np.asarray(paths, dtype=np.float64):
        pts = np.vstack([np.zeros((1, 2)), p])
        seg = []
        for a, b in zip(pts[:-1], pts[1:]):
            n = max(int(np.ceil(np.linalg.norm(b - a) / spacing_m)), 1)
            seg.append(a + (b - a) * (np.arange(n) / n)[:, None])
        seg.append(pts[-1:])
        out.append(np.vstack(seg))
    return out


def path_costs(occupancy: np.ndarray, paths: np.ndarray, config: FreeSpaceConfig,
               outside: float = 0.5, skip_start_m: float = 0.2) -> np.ndarray:
    """Highest predicted occupancy along each path.

    occupancy: (rows, cols) probabilities of one image; paths: (K, T, 2) metres. Points outside the
    grid count as ``outside`` (unknown); the first ``skip_start_m`` (the drone's own cell, which
    cannot be avoided) is ignored. Returns (K,) in [0, 1].
    """
    costs = np.zeros(len(paths))
    for k, pts in enumerate(path_points(paths)):
        pts = pts[np.linalg.norm(pts, axis=1) >= skip_start_m]
        if len(pts):
            costs[k] = float(_grid_values(occupancy, pts, config, outside).max())
    return costs


def _grid_values(occupancy: np.ndarray, pts: np.ndarray, config: FreeSpaceConfig, outside: float) -> np.ndarray:
    """Predicted occupancy at (N, 2) body-frame points (m); ``outside`` where off the grid."""
    nx, ny = config.shape
    i = np.floor((pts[:, 0] - config.x_min) / config.cell_m).astype(int)
    j = np.floor((pts[:, 1] - config.y_min) / config.cell_m).astype(int)
    inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    vals = np.full(len(pts), outside, dtype=np.float64)
    vals[inside] = occupancy[i[inside], j[inside]]
    return vals


def sight_costs(occupancy: np.ndarray, ends: np.ndarray, target: np.ndarray, config: FreeSpaceConfig,
                outside: float = 0.5, target_clear_m: float = 0.4, spacing_m: float = 0.1) -> np.ndarray:
    """Highest predicted occupancy on each sight line from an end point to the target.

    occupancy: (rows, cols) probabilities of one image; ends: (K, 2) body-frame path end points, m;
    target: (2,) body-frame point where the box puts the (hidden) target, m. The last
    ``target_clear_m`` of each line (the person's own footprint) is ignored; points off the grid
    count as ``outside``. Returns (K,) in [0, 1]: below the critic's threshold = predicted line of sight.
    """
    g = np.asarray(target, dtype=np.float64).reshape(2)
    costs = np.zeros(len(ends))
    for k, e in enumerate(np.asarray(ends, dtype=np.float64).reshape(-1, 2)):
        span = float(np.linalg.norm(g - e)) - target_clear_m
        if span <= 0:
            continue   # the end point stands on the target: nothing in between
        n = max(int(np.ceil(span / spacing_m)), 1)
        pts = e + (g - e) * (np.linspace(0.0, span, n + 1) / (span + target_clear_m))[:, None]
        costs[k] = float(_grid_values(occupancy, pts, config, outside).max())
    return costs


@dataclass(frozen=True)
class RefineConfig:
    """Waypoint refinement: ``iterations`` gradient steps of ``step_m2`` (m per unit of occupancy
    gradient, 1/m), each pulled back by ``anchor`` x (waypoint - planned waypoint); the occupancy
    map is blurred by ``blur_cells`` (Gaussian sigma, cells) first. ``iterations`` 0 = off.
    Chosen on 400 validation samples (collision 0.102 -> 0.007 for ADE +0.02 m)."""

    iterations: int = 20
    step_m2: float = 0.05
    anchor: float = 0.05
    blur_cells: float = 1.0

    def __post_init__(self) -> None:
        if self.iterations < 0 or not (self.step_m2 > 0 and 0 <= self.anchor < 1 and self.blur_cells >= 0):
            raise ValueError(f"bad RefineConfig: {self}")


class FreeSpaceCritic:
    """Keeps the draws predicted clear: ``select(occupancy, draws) -> indices`` of the draws whose
    cost is below ``threshold`` (all draws with the lowest cost when none is); ``refine(occupancy,
    path)`` moves a path off predicted obstacles. Blocking (~2-3 ms per image on one core)."""

    def __init__(self, net: FreeSpaceNet, threshold: float = 0.5, device: str = "cpu",
                 refine: RefineConfig | None = None) -> None:
        if not 0.0 < threshold <= 1.0:
            raise ValueError(f"threshold must be in (0, 1], got {threshold!r}")
        self.net, self.threshold, self.device = net.to(device).eval(), float(threshold), device
        self.refine_config = refine or RefineConfig()

    @classmethod
    def load(cls, path: str | os.PathLike[str], threshold: float = 0.5, device: str = "cpu",
             refine: RefineConfig | None = None) -> "FreeSpaceCritic":
        return cls(load_freespace(path, device=device)[0], threshold=threshold, device=device, refine=refine)

    @property
    def config(self) -> FreeSpaceConfig:
        return self.net.config

    def occupancy(self, images: torch.Tensor) -> np.ndarray:
        """(B, H, W, 3) uint8 tensor -> (B, rows, cols) probabilities."""
        return self.net.predict(images.to(self.device))

    def select(self, occupancy: np.ndarray, draws: np.ndarray, target: np.ndarray | None = None) -> np.ndarray:
        """occupancy (rows, cols) of one image, draws (K, T, 2) -> int indices of the kept draws.

        ``target`` (2,) body-frame m (where the box puts the hidden target; None: not used): of
        the draws kept, those whose end point the critic predicts to have a line of sight to it
        (``sight_costs``), when any has."""
        cost = path_costs(occupancy, draws, self.config)
        keep = np.flatnonzero(cost < self.threshold)
        if keep.size == 0:
            keep = np.flatnonzero(cost <= cost.min() + 1e-9)
        if target is not None and keep.size > 1:
            seeing = keep[sight_costs(occupancy, np.asarray(draws)[keep, -1], target, self.config) < self.threshold]
            if seeing.size:
                keep = seeing
        return keep

    def line_clear(self, occupancy: np.ndarray, goal: np.ndarray) -> bool:
        """Whether the straight segment from the drone to ``goal`` (2,) m (body frame), shrunk
        along itself into the grid (one cell of margin), stays under the threshold."""
        c = self.config
        g = np.asarray(goal, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(g)):
            raise ValueError(f"goal must be 2 finite values, got {goal!r}")
        scale = 1.0
        for v, lo, hi in ((g[0], c.x_min, c.x_max), (g[1], c.y_min, c.y_max)):
            lim = (hi - c.cell_m) if v > 0 else (lo + c.cell_m)
            if v != 0 and abs(v) > abs(lim):
                scale = min(scale, lim / v)
        return bool(path_costs(occupancy, (g * scale)[None, None], c)[0] < self.threshold)

    def refine(self, occupancy: np.ndarray, path: np.ndarray) -> np.ndarray:
        """(T, 2) body-frame waypoints (start (0, 0) implied) -> the same, moved down the gradient
        of the blurred predicted occupancy (waypoints and segment midpoints both push)."""
        rc = self.refine_config
        w0 = np.asarray(path, dtype=np.float64)
        if rc.iterations == 0:
            return w0.copy()
        field = self.gradient_field(occupancy)
        w = w0.copy()
        for _ in range(rc.iterations):
            w = w - rc.step_m2 * self.path_gradient(field, w[None])[0] - rc.anchor * (w - w0)
        return w

    def gradient_field(self, occupancy: np.ndarray) -> np.ndarray:
        """(rows, cols) occupancy -> (rows, cols, 2) gradient (per metre along body x, y) of the
        occupancy blurred by ``refine_config.blur_cells``."""
        f = np.asarray(occupancy, dtype=np.float64)
        if self.refine_config.blur_cells > 0:
            import cv2
            f = cv2.GaussianBlur(f, (0, 0), self.refine_config.blur_cells)
        return np.stack(np.gradient(f, self.config.cell_m), axis=-1)

    def path_gradient(self, field: np.ndarray, paths: np.ndarray) -> np.ndarray:
        """Occupancy gradient on (N, T, 2) waypoints (start (0, 0) implied) -> (N, T, 2): each
        waypoint's own, plus half of each adjacent segment midpoint's (a midpoint moves both its
        ends)."""
        n, t = paths.shape[:2]
        zero = np.zeros((n, 1, 2))
        mids = 0.5 * (np.concatenate([zero, paths[:, :-1]], axis=1) + paths)
        both = _sample_field(field, np.concatenate([paths, mids], axis=1).reshape(-1, 2), self.config).reshape(n, 2 * t, 2)
        g, gm = both[:, :t], both[:, t:]
        return g + (0.5 * gm + 0.5 * np.concatenate([gm[:, 1:], zero], axis=1))


def _sample_field(field: np.ndarray, pts: np.ndarray, config: FreeSpaceConfig) -> np.ndarray:
    """Bilinear samples of a (rows, cols, 2) gradient field at (N, 2) body-frame points (clamped
    to the grid) -> (N, 2)."""
    nx, ny = field.shape[:2]
    i = np.clip((pts[:, 0] - config.x_min) / config.cell_m - 0.5, 0.0, nx - 1.001)
    j = np.clip((pts[:, 1] - config.y_min) / config.cell_m - 0.5, 0.0, ny - 1.001)
    i0, j0 = np.floor(i).astype(int), np.floor(j).astype(int)
    di, dj = (i - i0)[:, None], (j - j0)[:, None]
    return (field[i0, j0] * (1 - di) * (1 - dj) + field[i0 + 1, j0] * di * (1 - dj)
            + field[i0, j0 + 1] * (1 - di) * dj + field[i0 + 1, j0 + 1] * di * dj)


# ----------------------------------------------------------------------------- labels and files
def body_frame_labels(grid: np.ndarray, origin: tuple[float, float], resolution: float, pose: np.ndarray,
                      config: FreeSpaceConfig, samples_per_cell: int = 2) -> np.ndarray:
    """Occupancy target of one sample: (rows, cols) bool, a cell occupied when any of its
    ``samples_per_cell``^2 sub-points falls on an occupied (already inflated) world cell.

    grid: (G, G) bool, row = y, col = x, cell (0, 0) centred at ``origin`` (world m), cells of
    ``resolution`` m; outside the grid counts as occupied. pose: world (x, y, yaw) of the tracker.
    """
    nx, ny = config.shape
    n = samples_per_cell
    off = (np.arange(n) + 0.5) / n - 0.5
    centres = config.cell_centres()  # (nx, ny, 2)
    sub = centres[:, :, None, None, :] + config.cell_m * np.stack(np.meshgrid(off, off, indexing="ij"), -1)[None, None]
    pts = sub.reshape(-1, 2)
    world = body_to_world(pts, pose)
    col = np.rint((world[:, 0] - origin[0]) / resolution).astype(int)
    row = np.rint((world[:, 1] - origin[1]) / resolution).astype(int)
    g = np.asarray(grid, dtype=bool)
    inside = (row >= 0) & (row < g.shape[0]) & (col >= 0) & (col < g.shape[1])
    occ = np.ones(len(pts), dtype=bool)
    occ[inside] = g[row[inside], col[inside]]
    return occ.reshape(nx, ny, n * n).any(axis=-1)


def save_freespace(path: str | os.PathLike[str], net: FreeSpaceNet, meta: dict[str, Any] | None = None,
                   half: bool = False) -> None:
    """Write ``{"format", "version", "config_json", "model", "meta_json"}`` atomically (torch.save)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: (v.detach().cpu().half() if half and v.is_floating_point() else v.detach().cpu())
             for k, v in net.state_dict().items()}
    blob = {"format": FORMAT, "version": VERSION, "config_json": json.dumps(asdict(net.config)),
            "model": state, "meta_json": json.dumps(meta or {})}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def load_freespace(path: str | os.PathLike[str], device: str = "cpu") -> tuple[FreeSpaceNet, dict[str, Any]]:
    """(net in eval mode, meta). Raises CheckpointError (missing, corrupt, wrong format, bad weights)."""
    p = Path(path)
    blob = load_blob(p, FORMAT, VERSION)
    try:
        cfg = FreeSpaceConfig(**json.loads(blob["config_json"]))
        meta = json.loads(blob.get("meta_json", "{}"))
        net = FreeSpaceNet(cfg)
        net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in blob["model"].items()})
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(p, f"bad config or weights: {type(exc).__name__}: {exc}") from exc
    return net.to(device).eval(), meta
