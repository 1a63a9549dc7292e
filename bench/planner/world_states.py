"""Hidden-target plan states rendered by the tracking world itself, in random arenas.

Why: the planners were trained on the Planning-20k-style scenes of `bench.planner.collect` (boxes
in an empty room), and the free-space critic trained there is close to blind on the benchmark
maps' frames (`bench.planner.world_frames`, twenty-ninth round); the planners' image encoders were
trained on the same scenes. These states come from `sim.TrackingWorld` (its tiling, textures,
lighting, people) in arenas drawn by `sim.layouts.random_map`, never the benchmark's layouts: the
oracle follows the target with a random yaw wander, and every ``stride``-th step at which the
target is in front of the camera but mostly hidden (visible fraction <= ``max_visible_fraction``)
and an obstacle of the arena's grid cuts the line of sight (a look-alike walking in front does
not count) is kept, with the target's ground-truth amodal box as the planner's box.

The states are written in the format of ``oavat planner replay record`` (one ``states-arena_NNNNN.npz``
per arena: image, box, truebox, pose, future, seed, success, grid, origin, resolution), under
``DIR/train`` and ``DIR/val`` (``arena % 10 == 0``), so that the replay tools apply unchanged::

    oavat planner world-states collect --out data/worldstates --arenas 400 --jobs 2
    oavat planner replay label data/worldstates/train --out data/worldstates/train-labels.npz
    oavat planner train ... --extra data/worldstates/train-labels.npz
    oavat planner replay score data/worldstates/val --json

Blocking, CPU bound (~3-5 s per arena of 500 steps on one core).
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from bench.planner.replay import FUTURE_STEPS
from bench.planner.world_frames import claim_folder, run_in_arena, save_npz

FORMAT, VERSION = "oavat-world-states", 1


@dataclass(frozen=True)
class StatesConfig:
    """arenas: random arenas (one episode each); steps: at most this many steps per episode;
    stride: at least this many steps between two kept states; max_visible_fraction: the target
    counts as hidden at or below this share of its unoccluded pixels (the collector's 0.35);
    yaw_wander: std (rad/s) of an Ornstein-Uhlenbeck yaw rate (time constant 1 s) added to the
    oracle's; warmup_steps: no state is kept before this step (the start pose sees the target)."""

    arenas: int = 400
    seed: int = 0
    steps: int = 500
    stride: int = 3
    max_visible_fraction: float = 0.35
    yaw_wander: float = 0.3
    warmup_steps: int = 10

    def __post_init__(self) -> None:
        if min(self.arenas, self.steps, self.stride) < 1 or self.warmup_steps < 0:
            raise ValueError(f"arenas, steps and stride must be >= 1 and warmup_steps >= 0, got {self}")
        if not 0.0 <= self.max_visible_fraction < 1.0 or self.yaw_wander < 0:
            raise ValueError(f"max_visible_fraction must be in [0, 1) and yaw_wander >= 0, got {self}")


def split_of_arena(arena: int) -> str:
    return "val" if arena % 10 == 0 else "train"


def is_hidden_in_front(info: dict, width: int, height: int, max_visible_fraction: float) -> bool:
    """The target's amodal box centre lies inside the image and it shows at most
    ``max_visible_fraction`` of its unoccluded pixels: the state a recovery plan starts from."""
    box = info.get("amodal_box")
    if box is None or not info.get("unoccluded_pixels"):
        return False
    cx, cy = float(box[0]), float(box[1])
    return 0.0 <= cx <= width and 0.0 <= cy <= height and info["visible_fraction"] <= max_visible_fraction


def episode_states(world: Any, seed: int, cfg: StatesConfig, rng: np.random.Generator) -> dict[str, np.ndarray] | None:
    """Fly one episode in ``world`` (a `sim.TrackingWorld`) with the oracle plus a yaw wander and
    return its hidden-target states in the replay format (None when there was none): image
    (N, H, W, 3) uint8, box = truebox (N, 4) amodal [cx, cy, w, h] / (W, H, W, H), pose (N, 3)
    world x, y, yaw, future (N, len(FUTURE_STEPS), 2) the target's world x, y that many steps on
    (the last position where the episode ended first), seed (N,), success (N,) bool, and the
    arena's raw grid with its origin and resolution."""
    from bench.planner.expert import segments_free
    from sim import OraclePolicy

    policy = OraclePolicy()
    obs, info = world.reset(seed)
    grid = world.occupancy_grid()
    w, h = world.config.image_width, world.config.image_height
    scale = np.array([w, h, w, h], dtype=np.float64)
    dt = world.config.dt
    wander, last_kept = 0.0, -cfg.stride
    targets: list[tuple[float, float]] = []
    kept: list[dict[str, Any]] = []
    for step in range(cfg.steps + 1):
        targets.append(tuple(info["target_pose"][:2]))
        if (step >= cfg.warmup_steps and step - last_kept >= cfg.stride
                and is_hidden_in_front(info, w, h, cfg.max_visible_fraction)
                and not segments_free(grid.occupied, grid, np.array(info["drone_pose"][:2]),
                                      np.array(info["target_pose"][:2]))[0]):
            d = info["drone_pose"]
            box = np.asarray(info["amodal_box"], dtype=np.float64) / scale
            kept.append({"image": obs.rgb.copy(), "box": box, "pose": np.array([d[0], d[1], d[3]]), "step": step})
            last_kept = step
        if step == cfg.steps:
            break
        wander += -wander * dt + cfg.yaw_wander * math.sqrt(2 * dt) * float(rng.standard_normal())
        action = np.asarray(policy.act(obs, info), dtype=np.float64).copy()
        action[3] += wander
        obs, _, terminated, truncated, info = world.step(action)
        if terminated or truncated:
            targets.append(tuple(info["target_pose"][:2]))
            break
    if not kept:
        return None
    path = np.asarray(targets, dtype=np.float64)
    success = bool(world.episode_stats.reached_max)
    out = {k: np.stack([r[k] for r in kept]) for k in ("image", "box", "pose")}
    out["truebox"] = out["box"].copy()
    out["future"] = np.stack([path[[min(r["step"] + j, len(path) - 1) for j in FUTURE_STEPS]] for r in kept])
    out.update(seed=np.full(len(kept), seed), success=np.full(len(kept), success), grid=grid.occupied,
               origin=np.asarray(grid.origin, float), resolution=np.float64(grid.resolution))
    return out


def _arena_file(root: Path, arena: int) -> Path:
    return root / split_of_arena(arena) / f"states-arena_{arena:05d}.npz"


def _empty_marker(root: Path, arena: int) -> Path:
    return root / "empty" / f"arena_{arena:05d}"


def _collect_arena(job: tuple[str, int, StatesConfig]) -> tuple[int, int]:
    out, arena, cfg = job
    path = _arena_file(Path(out), arena)
    states = run_in_arena(cfg.seed, arena, cfg.steps, lambda world, seed, rng: episode_states(world, seed, cfg, rng))
    if states is None:   # a crowded arena or no hidden state   # a marker outside the split folders, so that a resumed run skips the arena
        _empty_marker(Path(out), arena).touch()
        return arena, 0
    save_npz(path, states)
    return arena, len(states["box"])


def collect(out: str, cfg: StatesConfig, jobs: int = 1, progress: Callable[[str], None] = print) -> dict[str, Any]:
    """Render ``cfg.arenas`` arenas into ``out/{train,val}`` (resumable: arenas already written
    are kept; a folder collected with another config is refused). Returns {"arenas", "new_states"}."""
    root = Path(out)
    for split in ("train", "val", "empty"):
        (root / split).mkdir(parents=True, exist_ok=True)
    claim_folder(root, {"format": FORMAT, "version": VERSION, "config": asdict(cfg)}, "world states")
    todo = [(out, k, cfg) for k in range(cfg.arenas)
            if not (_arena_file(root, k).is_file() or _empty_marker(root, k).is_file())]
    t0, states, done = time.monotonic(), 0, cfg.arenas - len(todo)
    with mp.get_context("fork").Pool(max(1, jobs)) as pool:
        for _, n in pool.imap_unordered(_collect_arena, todo):
            done, states = done + 1, states + n
            if done % 10 == 0 or done == cfg.arenas:
                rate = (time.monotonic() - t0) / max(done - (cfg.arenas - len(todo)), 1)
                progress(f"world states: {done}/{cfg.arenas} arenas, {states} new states, "
                         f"{time.monotonic() - t0:.0f} s, ETA {rate * (cfg.arenas - done) / 60:.1f} min")
    return {"arenas": cfg.arenas, "new_states": states}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="oavat planner world-states", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="render random arenas into a states folder (train/ and val/)")
    c.add_argument("--out", required=True)
    c.add_argument("--arenas", type=int, default=StatesConfig.arenas)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--steps", type=int, default=StatesConfig.steps)
    c.add_argument("--stride", type=int, default=StatesConfig.stride)
    c.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args(argv)
    try:
        cfg = StatesConfig(arenas=args.arenas, seed=args.seed, steps=args.steps, stride=args.stride)
        res = collect(args.out, cfg, jobs=args.jobs, progress=lambda s: print(s, file=sys.stderr, flush=True))
    except ValueError as exc:
        print(f"oavat planner world-states: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
