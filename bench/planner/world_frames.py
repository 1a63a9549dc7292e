"""Free-space critic frames rendered by the tracking world itself, in random arenas.

Why: the critic (`algorithms.planning.freespace`) was trained on the Planning-20k-style scenes of
`bench.planner.collect` (boxes in an empty room, their own renderer set-up), and on frames of the
benchmark maps it is close to blind: IoU of occupied cells in the camera's view 0.09-0.20 there
against 0.72 on its own test split (``eval --maps``, session 29; retrained with these frames
0.30-0.76, which did not help the closed loop: algorithms/README.md, twenty-ninth round). These come from
`sim.TrackingWorld` (its tiling, textures, lighting, people) in arenas drawn by
`sim.layouts.random_map`, never the benchmark's layouts, with the oracle flying and a random
yaw wander so that the views are not all centred on a person.

On-disk format (``--out DIR``): ``manifest.json`` (``format``, ``version``, the collect config)
and one ``arena_NNNNN.npz`` per arena with ``image`` (N, H, W, 3) uint8, ``label`` (N, rows, cols)
bool (the arena's occupancy inflated by the drone radius, in the drone's body frame at that frame;
`FreeSpaceConfig`'s grid) and ``pose`` (N, 3) world x, y, yaw. Split by arena: ``arena % 10 == 0``
-> "val", the rest "train". Blocking, CPU bound (~2-3 s per arena of 300 steps on one core).

CLI (also ``oavat planner world-frames ...``): ``python -m bench.planner.world_frames collect --out
DIR [--arenas N] [--jobs J]`` and ``python -m bench.planner.world_frames eval --critic FILE
[--frames DIR] [--planning DIR] [--maps [--plots DIR]] [--json]`` (``--json``: one JSON object on the last line).
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

FORMAT, VERSION = "oavat-world-frames", 1
BENCHMARK_MAPS = ("parking_lot", "urban_city", "complex_room", "occlusion_single", "occlusion_double",
                  "occlusion_corridor")


@dataclass(frozen=True)
class FramesConfig:
    """arenas: random arenas (one episode each); steps: at most this many steps per episode;
    stride: keep every stride-th frame; yaw_wander: std (rad/s) of the random yaw rate added to
    the oracle's (an Ornstein-Uhlenbeck process with time constant 1 s); drone_radius_m: label
    inflation (the planning data set's expert radius)."""

    arenas: int = 250
    seed: int = 0
    steps: int = 300
    stride: int = 5
    yaw_wander: float = 0.6
    drone_radius_m: float = 0.15

    def __post_init__(self) -> None:
        if self.arenas < 1 or self.steps < 1 or self.stride < 1:
            raise ValueError(f"arenas, steps and stride must be >= 1, got {self}")
        if not (self.yaw_wander >= 0 and self.drone_radius_m >= 0):
            raise ValueError(f"yaw_wander and drone_radius_m must be >= 0, got {self}")


def split_of_arena(arena: int) -> str:
    return "val" if arena % 10 == 0 else "train"


def episode_frames(world: Any, seed: int, cfg: FramesConfig, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Fly one episode in ``world`` (a `sim.TrackingWorld`) with the oracle plus a yaw wander and
    return the kept frames: image (N, H, W, 3) uint8, label (N, rows, cols) bool, pose (N, 3)."""
    from algorithms.planning.freespace import FreeSpaceConfig, body_frame_labels
    from sim import OraclePolicy

    grid_cfg = FreeSpaceConfig()
    policy = OraclePolicy()
    obs, info = world.reset(seed)
    grid = world.occupancy_grid().inflate(cfg.drone_radius_m)
    wander, dt = 0.0, world.config.dt
    images, labels, poses = [], [], []
    for step in range(cfg.steps):
        if step % cfg.stride == 0:
            d = world.state.drone
            pose = np.array([d.x, d.y, d.yaw])
            images.append(obs.rgb.copy())
            labels.append(body_frame_labels(grid.occupied, grid.origin, grid.resolution, pose, grid_cfg))
            poses.append(pose)
        wander += -wander * dt + cfg.yaw_wander * math.sqrt(2 * dt) * float(rng.standard_normal())
        action = np.asarray(policy.act(obs, info), dtype=np.float64).copy()
        action[3] += wander
        obs, _, terminated, truncated, info = world.step(action)
        if terminated or truncated:
            break
    return {"image": np.stack(images), "label": np.stack(labels), "pose": np.stack(poses)}


def run_in_arena(base_seed: int, arena: int, steps: int, fly: Callable[[Any, int, np.random.Generator], Any]) -> Any:
    """``fly(world, seed, rng)`` in random arena ``arena`` (`sim.layouts.random_map` drawn from
    ``default_rng([base_seed, arena])``, which then also drives ``fly``): its result, or None when the
    arena is too crowded for a start pose with a clear view of the target. Blocking."""
    from sim import TrackingWorld, WorldConfig
    from sim.layouts import random_map

    rng = np.random.default_rng([base_seed, arena])
    spec = random_map(rng, name=f"random-{arena}")
    seed = int(rng.integers(2 ** 31))
    try:
        with TrackingWorld(WorldConfig(seed=seed, max_steps=steps), spec=spec) as world:
            return fly(world, seed, rng)
    except RuntimeError as e:
        if "no start pose" not in str(e):
            raise
        return None


def claim_folder(root: Path, manifest: dict[str, Any], what: str) -> None:
    """Write ``root/manifest.json``, refusing (ValueError) a folder collected with another one."""
    old = root / "manifest.json"
    if old.is_file() and json.loads(old.read_text()) != manifest:
        raise ValueError(f"{what} {str(root)!r} were collected with another config ({old}); use a new folder")
    old.write_text(json.dumps(manifest, indent=1))


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` through a temporary file, so a reader never sees half of it."""
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def _collect_arena(job: tuple[str, int, FramesConfig]) -> tuple[int, int]:
    out, arena, cfg = job
    frames = run_in_arena(cfg.seed, arena, cfg.steps, lambda world, seed, rng: episode_frames(world, seed, cfg, rng))
    if frames is None:
        return arena, 0   # a crowded arena, skipped
    save_npz(Path(out) / f"arena_{arena:05d}.npz", frames)
    return arena, len(frames["image"])


def collect(out: str, cfg: FramesConfig, jobs: int = 1, progress: Callable[[str], None] = print) -> dict:
    """Render ``cfg.arenas`` arenas into ``out`` (resumable: arenas already written are kept)."""
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    claim_folder(root, {"format": FORMAT, "version": VERSION, "config": asdict(cfg)}, "world frames")
    todo = [(out, k, cfg) for k in range(cfg.arenas) if not (root / f"arena_{k:05d}.npz").is_file()]
    t0, frames, done = time.monotonic(), 0, cfg.arenas - len(todo)
    with mp.get_context("fork").Pool(max(1, jobs)) as pool:
        for _, n in pool.imap_unordered(_collect_arena, todo):
            done, frames = done + 1, frames + n
            if done % 10 == 0 or done == cfg.arenas:
                progress(f"world frames: {done}/{cfg.arenas} arenas, {frames} new frames, "
                         f"{time.monotonic() - t0:.0f} s")
    return {"arenas": cfg.arenas, "new_frames": frames}


def load_frames(root: str, split: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(images (N, H, W, 3) uint8, labels (N, rows, cols) bool) of one split (None: all)."""
    man_path = Path(root) / "manifest.json"
    if not man_path.is_file():
        raise FileNotFoundError(f"world frames {root!r}: manifest.json not found")
    man = json.loads(man_path.read_text())
    if man.get("format") != FORMAT or man.get("version") != VERSION:
        raise ValueError(f"world frames {root!r}: format {man.get('format')!r} v{man.get('version')!r}, "
                         f"expected {FORMAT!r} v{VERSION}")
    images, labels = [], []
    for f in sorted(Path(root).glob("arena_*.npz")):
        if f.name.endswith(".tmp.npz"):
            continue
        arena = int(f.stem.split("_")[1])
        if split is None or split_of_arena(arena) == split:
            with np.load(f) as z:
                images.append(z["image"])
                labels.append(z["label"])
    if not images:
        raise ValueError(f"world frames {root!r}: no arena of split {split!r}")
    return np.concatenate(images), np.concatenate(labels)


def map_frames(map_name: str, seeds: Sequence[int] = (5000, 5001), steps: int = 300,
               cfg: FramesConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frames of one benchmark map (evaluation only: never train on them), flown as `collect` flies."""
    from sim import TrackingWorld, WorldConfig

    cfg = cfg or FramesConfig(steps=steps)
    images, labels = [], []
    for seed in seeds:
        with TrackingWorld(WorldConfig(map_name=map_name, seed=seed, max_steps=cfg.steps)) as world:
            f = episode_frames(world, seed, cfg, np.random.default_rng([cfg.seed, seed]))
        images.append(f["image"])
        labels.append(f["label"])
    return np.concatenate(images), np.concatenate(labels)


def occupancy_scores(pred: np.ndarray, labels: np.ndarray, max_range_m: float = 4.0,
                     hfov_deg: float = 70.0) -> dict[str, float]:
    """IoU / recall / precision of occupied cells (pred > 0.5) over every cell ("all") and over
    the cells in the camera's horizontal FOV 0.5-``max_range_m`` m ahead ("fov"), where the
    image can show them. pred (N, rows, cols) probabilities, labels the same shape, bool."""
    from algorithms.planning.freespace import FreeSpaceConfig

    centres = FreeSpaceConfig().cell_centres()
    bearing = np.arctan2(centres[..., 1], centres[..., 0])
    fov = (np.abs(bearing) < math.radians(hfov_deg) / 2) & (centres[..., 0] > 0.5) & (centres[..., 0] < max_range_m)
    out: dict[str, float] = {"frames": int(len(pred))}
    for name, region in (("all", np.ones_like(fov)), ("fov", fov)):
        p, t = pred[:, region] > 0.5, labels[:, region].astype(bool)
        inter, union = int((p & t).sum()), int((p | t).sum())
        out[f"{name}_iou"] = inter / max(union, 1)
        out[f"{name}_recall"] = inter / max(int(t.sum()), 1)
        out[f"{name}_precision"] = inter / max(int(p.sum()), 1)
    return out


def predict(critic: Any, images: np.ndarray, batch: int = 64) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, rows, cols) occupancy probabilities. Blocking."""
    import torch

    return np.concatenate([critic.occupancy(torch.from_numpy(np.ascontiguousarray(images[s:s + batch])))
                           for s in range(0, len(images), batch)])


def plot_examples(path: str | Path, examples: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]) -> Path:
    """One row per (title, image (H, W, 3), predicted (rows, cols), label (rows, cols)): the frame,
    the predicted occupancy and the true one, seen from above (far at the top, left on the left).
    Blocking (matplotlib, ~0.5 s)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(examples), 3, figsize=(7.5, 2.3 * len(examples)), squeeze=False)
    for row, (title, image, pred, label) in zip(axes, examples):
        row[0].imshow(image)
        row[0].set_title(title, fontsize=8)
        # rows run along body x (forward), columns along y (left): flip both to look from above
        for ax, grid, name in ((row[1], pred, "predicted occupancy"), (row[2], label, "true occupancy")):
            ax.imshow(np.asarray(grid, dtype=float)[::-1, ::-1], vmin=0, vmax=1, cmap="viridis")
            ax.set_title(name, fontsize=8)
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def evaluate(critic_path: str, frames: str | None = None, maps: bool = False, planning: str | None = None,
             progress: Callable[[str], None] = print, plots: str | None = None) -> dict[str, Any]:
    """Scores of one critic checkpoint on the planning data set's test split (``planning``), the
    world frames' validation split (``frames``) and the benchmark maps' frames (``maps``);
    ``plots``: a folder for ``critic-maps.png`` (one frame of each benchmark map, with ``maps``)."""
    from algorithms.planning.freespace import FreeSpaceCritic

    critic = FreeSpaceCritic.load(critic_path)
    res: dict[str, Any] = {"critic": critic_path}
    if planning:
        from bench.planner.dataset import load_arrays, read_manifest
        from bench.planner.freespace_train import make_labels
        man = read_manifest(planning)
        arr = load_arrays(planning, "test", ("image", "grid", "grid_origin", "tracker_pose", "index"))
        lab = make_labels(arr, float(man["grid"]["resolution"]), float(man["config"]["expert"]["drone_radius_m"]),
                          critic.config)
        res["planning_test"] = occupancy_scores(predict(critic, arr["image"]), lab)
        progress(f"planning test: {res['planning_test']}")
    if frames:
        img, lab = load_frames(frames, "val")
        res["frames_val"] = occupancy_scores(predict(critic, img), lab)
        progress(f"world frames val: {res['frames_val']}")
    if maps:
        examples = []
        for m in BENCHMARK_MAPS:
            img, lab = map_frames(m)
            pred = predict(critic, img)
            res[m] = occupancy_scores(pred, lab)
            progress(f"{m}: {res[m]}")
            k = len(img) // 2
            examples.append((f"{m}, frame {k} (FOV IoU {res[m]['fov_iou']:.2f})", img[k], pred[k], lab[k]))
        if plots:
            res["plot"] = str(plot_examples(Path(plots) / "critic-maps.png", examples))
    return res


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="oavat planner world-frames", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="render random arenas into a frames folder")
    c.add_argument("--out", required=True)
    c.add_argument("--arenas", type=int, default=FramesConfig.arenas)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--steps", type=int, default=FramesConfig.steps)
    c.add_argument("--stride", type=int, default=FramesConfig.stride)
    c.add_argument("--jobs", type=int, default=1)
    e = sub.add_parser("eval", help="score a critic checkpoint")
    e.add_argument("--critic", default="algorithms/planning/weights/freespace.pt")
    e.add_argument("--frames", default=None, help="a world frames folder (its val split)")
    e.add_argument("--planning", default=None, help="a planning data set folder (its test split)")
    e.add_argument("--maps", action="store_true", help="also the benchmark maps' frames (seeds 5000-5001)")
    e.add_argument("--plots", default=None, help="with --maps: a folder for critic-maps.png")
    e.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.cmd == "collect":
        collect(args.out, FramesConfig(arenas=args.arenas, seed=args.seed, steps=args.steps, stride=args.stride),
                jobs=args.jobs)
        return 0
    res = evaluate(args.critic, args.frames, args.maps, args.planning, plots=args.plots)
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
