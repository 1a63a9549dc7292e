"""Planning-20k-style data collection: occluded-target scenes, images, boxes, expert A* paths.

For every sample index ``i`` (its own RNG ``default_rng([seed, i])``, so results do not depend on
the number of workers): draw an occlusion structure (``i % 3``: single, double, corridor) in an empty
room with clutter, render the tracker's view (``i % 5 >= 2``: randomized textures and lighting,
else default look), keep it only when the target is in front of the camera, mostly hidden
(visible fraction <= ``max_visible_fraction`` of its unoccluded pixels) and a viewpoint at ~2.5 m
is reachable by A* on the inflated grid; otherwise redraw.

On-disk format (``out_dir``)::

    manifest.json             format/version, config, field table, shard list, rejection stats
    shard_00000.npz ...       np.savez_compressed, no pickle; per sample (N = shard count):
      image        uint8   (N, H, W, 3)   RGB tracker view
      box          float32 (N, 4)         target amodal box [cx, cy, w, h] / (W, H, W, H) (unclipped)
      traj         float32 (N, T, 2)      expert waypoints, tracker body frame at capture, m
                                          (arc-length samples k/T, k = 1..T; start (0, 0) implied)
      grid         bool    (N, G, G)      raw occupancy, row = y, col = x, padded with True
      grid_origin  float32 (N, 2)         world (x, y) m of the centre of cell (0, 0)
      tracker_pose float32 (N, 3)         world (x, y, yaw) m, rad
      target_xy    float32 (N, 2)         world m
      visible_fraction float32 (N,), goal_distance float32 (N,) m, expert_length float32 (N,) m
      room         float32 (N, 4)         [x_min, x_max, y_min, y_max] m
      obstacles    float32 (N, 8, 6)      [cx, cy, hx, hy, height, kind] m, NaN rows unused
      person       float32 (N, 15)        target colours (4 x rgb), height scale, yaw, gait phase
      structure    int8    (N,)           0 single, 1 double, 2 corridor
      textured     bool    (N,)
      near         bool    (N,)           tracker ``near_distance_m`` from the target
      long_wall    bool    (N,)           single/double built of long thin walls (``long_wall_fraction``)
      index        int64   (N,)           global sample index

CLI: ``python -m bench.planner.collect --out data/planning20k [--samples N] [--workers K] [--seed S]
[--comfort-weight W --comfort-m M --comfort-tube-m D]`` (the expert's clearance term, ``expert.ExpertConfig``).
Blocking; CPU bound (~60 ms per kept sample on one core).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import multiprocessing as mp
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path as FsPath
from typing import Any, Callable, Sequence

import numpy as np

from bench.planner.expert import ExpertConfig, plan_expert
from bench.planner.scene import (STRUCTURES, SceneConfig, layout_to_arrays, occupancy, padded_grid, render_layout,
                                 sample_layout)

log = logging.getLogger(__name__)

# how readers split a data set by sample index (bench.planner.dataset.split_of), recorded per data set
SPLIT_RULES = ("rotating20", "mod20")
LEGACY_SPLIT_RULE = "mod20"   # the rule of a data set whose manifest names none (collected before session 41)
FORMAT = "oavat-planning"
VERSION = 3   # 2: the "near" field (CollectConfig.near_fraction); 3: "long_wall"
FIELDS: dict[str, str] = {
    "image": "uint8 (N, H, W, 3) RGB tracker view",
    "box": "float32 (N, 4) amodal target box [cx, cy, w, h] / (W, H, W, H), unclipped",
    "traj": "float32 (N, T, 2) expert waypoints in the tracker body frame at capture (x fwd, y left), m",
    "grid": "bool (N, G, G) raw occupancy (row = y, col = x), padded with True",
    "grid_origin": "float32 (N, 2) world (x, y) of the centre of cell (0, 0), m",
    "tracker_pose": "float32 (N, 3) world (x, y, yaw), m / rad",
    "target_xy": "float32 (N, 2) world target position, m",
    "visible_fraction": "float32 (N,) visible / unoccluded target pixels",
    "goal_distance": "float32 (N,) expert goal to target distance, m",
    "expert_length": "float32 (N,) expert path length, m",
    "room": "float32 (N, 4) room bounds [x_min, x_max, y_min, y_max], m",
    "obstacles": "float32 (N, 8, 6) [cx, cy, hx, hy, height, kind 0 occluder / 1 clutter], m; NaN rows unused",
    "person": "float32 (N, 15) target shirt/trousers/skin/hair rgb, height scale, yaw rad, gait phase rad",
    "structure": "int8 (N,) 0 single, 1 double, 2 corridor",
    "textured": "bool (N,) randomized textures and lighting",
    "near": "bool (N,) tracker placed near_distance_m from the target (CollectConfig.near_fraction)",
    "long_wall": "bool (N,) single/double structure of long thin walls (CollectConfig.long_wall_fraction)",
    "index": "int64 (N,) global sample index",
}


@dataclass(frozen=True)
class CollectConfig:
    """Collector settings.

    Attributes:
        samples: number of samples; seed: base seed; workers: processes; shard_size: samples per file.
        horizon: T_p waypoints per expert trajectory.
        max_visible_fraction: keep only samples whose target shows at most this fraction of its pixels.
        min_silhouette_px: the unoccluded target must cover at least this many pixels of the image.
        max_attempts: redraws per sample before giving up (RuntimeError).
        near_fraction: share of samples (drawn per index from ``default_rng([seed, index, 1])``, so
            the others are exactly those of ``near_fraction`` 0) whose tracker stands
            ``near_distance_m`` (min, max) from the target, as a follower at its viewing distance
            does when the target goes behind something (closed-loop plan ticks: predicted box
            heights 0.52-0.74 of the image, i.e. 2.2-3.1 m, against 0.28-0.59 for the far layouts).
            0 (the shipped data set): tried at 0.5 in session 17, the planners trained on it planned
            worse on closed-loop states (``bench.planner.replay``; algorithms/README.md).
        long_wall_fraction: share of single and double samples (drawn per index from
            ``default_rng([seed, index, 2])``; the others are exactly those of fraction 0) built of
            long thin walls like the occlusion maps' (``scene._canonical``) instead of 0.6-3 m boxes.
        split_rule: how the readers split the samples by index (``bench.planner.dataset.split_of``):
            "rotating20" (default since session 41: every split holds the structures and looks in
            the data set's proportions) or "mod20" (the rule before; its val and test splits hold only
            default-look samples; the shipped checkpoints' Planning-20k was collected with it).
    """

    samples: int = 20000
    seed: int = 0
    workers: int = 2
    shard_size: int = 250
    horizon: int = 8
    max_visible_fraction: float = 0.35
    min_silhouette_px: int = 60
    max_attempts: int = 500
    near_fraction: float = 0.0
    near_distance_m: tuple[float, float] = (1.8, 3.2)
    long_wall_fraction: float = 0.0
    split_rule: str = "rotating20"
    scene: SceneConfig = field(default_factory=SceneConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)

    def __post_init__(self) -> None:
        for name in ("samples", "workers", "shard_size", "horizon", "min_silhouette_px", "max_attempts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"CollectConfig.{name} must be a positive integer, got {v!r}")
        for name in ("near_fraction", "long_wall_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"CollectConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        lo, hi = self.near_distance_m
        if not 0.0 < lo < hi:
            raise ValueError(f"CollectConfig.near_distance_m must be (min, max) with 0 < min < max, got {self.near_distance_m}")
        if not 0.0 <= self.max_visible_fraction < 1.0:
            raise ValueError(f"CollectConfig.max_visible_fraction must be in [0, 1), got {self.max_visible_fraction}")
        if self.split_rule not in SPLIT_RULES:
            raise ValueError(f"CollectConfig.split_rule must be one of {SPLIT_RULES}, got {self.split_rule!r}")


def is_textured(index: int) -> bool:
    """Samples with index % 5 in {2, 3, 4} (60 %: 12k of 20k) use randomized textures/lighting."""
    return index % 5 >= 2


def structure_of(index: int) -> str:
    return STRUCTURES[index % len(STRUCTURES)]


def _drawn(index: int, cfg: CollectConfig, stream: int, fraction: float) -> bool:
    """A per-index coin with probability ``fraction`` from an RNG stream of its own (1: near,
    2: long walls), so a sample's other draws do not depend on that option's fraction."""
    return bool(np.random.default_rng([cfg.seed, index, stream]).random() < fraction)


def is_near(index: int, cfg: CollectConfig) -> bool:
    """Whether sample ``index`` places the tracker ``cfg.near_distance_m`` from the target."""
    return _drawn(index, cfg, 1, cfg.near_fraction)


def is_long_wall(index: int, cfg: CollectConfig) -> bool:
    """Whether sample ``index`` (single or double only) is built of long walls."""
    return structure_of(index) != "corridor" and _drawn(index, cfg, 2, cfg.long_wall_fraction)


def make_sample(index: int, cfg: CollectConfig, stats: dict[str, int] | None = None) -> dict[str, np.ndarray]:
    """Draw until one valid sample for ``index``; returns one row of every field (see module doc)."""
    rng = np.random.default_rng([cfg.seed, index])
    structure, textured = structure_of(index), is_textured(index)
    near, long_wall = is_near(index, cfg), is_long_wall(index, cfg)
    sc = cfg.scene
    stats = stats if stats is not None else {}
    for _ in range(cfg.max_attempts):
        stats["attempts"] = stats.get("attempts", 0) + 1
        layout = sample_layout(rng, structure, sc, long_wall)
        if layout is None:
            stats["rejected_layout"] = stats.get("rejected_layout", 0) + 1
            continue
        if near and not cfg.near_distance_m[0] <= math.dist(layout.tracker[:2], layout.target[:2]) <= cfg.near_distance_m[1]:
            stats["rejected_not_near"] = stats.get("rejected_not_near", 0) + 1
            continue
        obs = render_layout(layout, sc, textured, rng)
        b = obs.box_px
        if (b is None or obs.silhouette_px < cfg.min_silhouette_px
                or not (0.0 <= b[0] <= sc.image_width and 0.0 <= b[1] <= sc.image_height)):
            stats["rejected_not_in_view"] = stats.get("rejected_not_in_view", 0) + 1
            continue
        if obs.visible_fraction > cfg.max_visible_fraction:
            stats["rejected_visible"] = stats.get("rejected_visible", 0) + 1
            continue
        grid = occupancy(layout)
        tracker = np.asarray(layout.tracker, dtype=np.float64)
        target = np.asarray(layout.target[:2], dtype=np.float64)
        expert = plan_expert(grid, tracker[:2], target, cfg.expert)
        if expert is None:
            stats["rejected_expert"] = stats.get("rejected_expert", 0) + 1
            continue
        traj = expert.waypoints_body(tracker, cfg.horizon)
        stats["kept"] = stats.get("kept", 0) + 1
        return {
            "image": obs.rgb,
            "box": (b / np.array([sc.image_width, sc.image_height] * 2)).astype(np.float32),
            "traj": traj.astype(np.float32),
            "grid": padded_grid(grid, sc.grid_cells),
            "grid_origin": np.asarray(grid.origin, dtype=np.float32),
            "tracker_pose": tracker.astype(np.float32),
            "target_xy": target.astype(np.float32),
            "visible_fraction": np.float32(obs.visible_fraction),
            "goal_distance": np.float32(expert.goal_distance),
            "expert_length": np.float32(expert.length_m),
            **layout_to_arrays(layout),
            "structure": np.int8(STRUCTURES.index(structure)),
            "textured": np.bool_(textured),
            "near": np.bool_(near),
            "long_wall": np.bool_(long_wall),
            "index": np.int64(index),
        }
    raise RuntimeError(f"sample {index}: no valid scene in {cfg.max_attempts} attempts (stats {stats})")


def _shard_name(k: int) -> str:
    return f"shard_{k:05d}.npz"


def _write_shard(args: tuple[int, int, int, CollectConfig, str]) -> tuple[int, int, dict[str, int], float]:
    """Worker: build samples [start, start + count) and write shard k. Returns (k, count, stats, seconds)."""
    k, start, count, cfg, out_dir = args
    t0 = time.monotonic()
    stats: dict[str, int] = {}
    rows = [make_sample(i, cfg, stats) for i in range(start, start + count)]
    arrays = {name: np.stack([r[name] for r in rows]) for name in FIELDS}
    path = os.path.join(out_dir, _shard_name(k))
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)
    return k, count, stats, time.monotonic() - t0


def _shard_ok(path: str, start: int, count: int) -> bool:
    """The shard holds exactly the samples start .. start + count - 1 (else it is rebuilt)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            index = z["index"]
            return int(index.shape[0]) == count and int(index[0]) == start and int(index[-1]) == start + count - 1
    except Exception:  # unreadable or partial: rebuild
        return False


CLAIM = "collect-config.json"


def _claim(out: FsPath, cfg: "CollectConfig") -> None:
    """Record the configuration before the first shard is written; a folder begun with another
    one is refused (ValueError): its shards would be kept under a manifest that misdescribes them.
    The number of samples (each is a function of its index and the seed), of workers and the
    shard layout may change: shards are checked one by one."""
    free = ("workers", "shard_size", "samples")
    mine = {k: v for k, v in json.loads(json.dumps(asdict(cfg))).items() if k not in free}
    claim, manifest = out / CLAIM, out / "manifest.json"
    if claim.is_file():
        theirs = json.loads(claim.read_text()).get("config", {})
    elif manifest.is_file():  # a folder finished before the claim existed
        theirs = {k: v for k, v in json.loads(manifest.read_text()).get("config", {}).items() if k not in free}
    elif any(out.glob("shard_*.npz")):
        raise ValueError(f"{out} holds shards but neither {CLAIM} nor manifest.json: use a new --out")
    else:
        theirs = mine
    theirs.setdefault("split_rule", LEGACY_SPLIT_RULE)   # folders begun before the rule was recorded
    if theirs != mine:
        changed = sorted(k for k in set(theirs) | set(mine) if theirs.get(k) != mine.get(k))
        raise ValueError(f"{out} was collected with another configuration (differs in {', '.join(changed)}): "
                         "use a new --out, or the same options to resume")
    claim.write_text(json.dumps({"format": FORMAT, "version": VERSION, "config": mine}, indent=1))


def _bar(done: int, total: int, width: int = 30) -> str:
    n = int(width * done / max(total, 1))
    return "[" + "#" * n + "." * (width - n) + "]"


def write_manifest(out_dir: str | os.PathLike[str], manifest: dict[str, Any]) -> None:
    """Write ``out_dir/manifest.json`` atomically (a reader never sees half of it)."""
    tmp = FsPath(out_dir) / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, FsPath(out_dir) / "manifest.json")


def collect(cfg: CollectConfig, out_dir: str | os.PathLike[str], progress: Callable[[str], None] = print) -> dict[str, Any]:
    """Collect ``cfg.samples`` samples into ``out_dir`` (existing complete shards are kept: resumable).

    Returns the manifest (also written to ``out_dir/manifest.json``). Blocking.
    """
    out = FsPath(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    shard_size = min(cfg.shard_size, max(1, math.ceil(cfg.samples / cfg.workers)))
    _claim(out, cfg)
    jobs, shards = [], []
    for k, start in enumerate(range(0, cfg.samples, shard_size)):
        count = min(shard_size, cfg.samples - start)
        shards.append({"file": _shard_name(k), "start": start, "count": count})
        if not _shard_ok(str(out / _shard_name(k)), start, count):
            jobs.append((k, start, count, cfg, str(out)))
    total_stats: dict[str, int] = {}
    done = cfg.samples - sum(j[2] for j in jobs)
    t0 = time.monotonic()
    progress(f"collect: {cfg.samples} samples in {len(shards)} shards, {len(jobs)} to build, {cfg.workers} workers -> {out}")
    if jobs:
        if cfg.workers == 1:
            results = map(_write_shard, jobs)
            pool = None
        else:
            pool = mp.get_context("spawn").Pool(cfg.workers)
            results = pool.imap_unordered(_write_shard, jobs)
        try:
            built = 0
            for k, count, stats, secs in results:
                built += count
                done += count
                for key, v in stats.items():
                    total_stats[key] = total_stats.get(key, 0) + v
                rate = built / max(time.monotonic() - t0, 1e-9)
                eta = (cfg.samples - done) / max(rate, 1e-9)
                progress(f"{_bar(done, cfg.samples)} {done}/{cfg.samples} samples  {rate:.1f}/s  ETA {eta / 60:.1f} min"
                         f"  (shard {k}: {secs:.1f} s)")
        except BaseException:  # Ctrl-C or a failed sample: stop the workers now, keep finished shards
            if pool is not None:
                pool.terminate()
                pool.join()
            raise
        if pool is not None:
            pool.close()
            pool.join()
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "samples": cfg.samples,
        "seed": cfg.seed,
        "horizon": cfg.horizon,
        "image_size": [cfg.scene.image_width, cfg.scene.image_height],
        "grid": {"resolution": cfg.scene.resolution, "cells": cfg.scene.grid_cells,
                 "origin": "world (x, y) of the centre of cell (0, 0); row = y, col = x; padding is occupied"},
        "structures": list(STRUCTURES),
        "config": {k: v for k, v in asdict(cfg).items() if k != "workers"},
        "fields": FIELDS,
        "shards": shards,
        "stats_this_run": total_stats,
        "created_unix": time.time(),
    }
    write_manifest(out, manifest)
    progress(f"collect: done in {time.monotonic() - t0:.1f} s; stats {total_stats}")
    return manifest


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="oavat planner collect", description="Collect a Planning-20k-style data set.")
    ap.add_argument("--out", required=True, help="output folder (shards + manifest.json)")
    ap.add_argument("--samples", type=int, default=20000, help="number of samples (default 20000)")
    ap.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    ap.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    ap.add_argument("--shard-size", type=int, default=250, help="samples per shard file (default 250)")
    ap.add_argument("--horizon", type=int, default=8, help="waypoints per trajectory T_p (default 8)")
    ap.add_argument("--max-visible-fraction", type=float, default=0.35)
    ap.add_argument("--near-fraction", type=float, default=CollectConfig.near_fraction,
                    help="share of samples whose tracker stands 1.8-3.2 m from the target (default 0: the shipped data set)")
    ap.add_argument("--long-wall-fraction", type=float, default=CollectConfig.long_wall_fraction,
                    help="share of single/double samples built of long thin walls like the occlusion maps' (default 0)")
    ap.add_argument("--split-rule", choices=SPLIT_RULES, default=CollectConfig.split_rule,
                    help="how the readers split the samples into train / val / test by index (default rotating20: "
                         "each split with the whole mix of looks; mod20: the shipped checkpoints' data set, whose "
                         "val and test samples all have the default look)")
    ap.add_argument("--comfort-weight", type=float, default=ExpertConfig.comfort_weight,
                    help="expert: extra cost per metre of a move right at an obstacle (default 0: shortest paths)")
    ap.add_argument("--comfort-m", type=float, default=ExpertConfig.comfort_m,
                    help="expert: distance from obstacles (m) beyond which a move costs only its length")
    ap.add_argument("--comfort-tube-m", type=float, default=ExpertConfig.comfort_tube_m,
                    help="expert: the clearance-priced search stays within this distance (m) of the shortest path")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry (the lead wires ``oavat planner collect``). Returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        cfg = CollectConfig(samples=args.samples, seed=args.seed, workers=args.workers, shard_size=args.shard_size,
                            horizon=args.horizon, max_visible_fraction=args.max_visible_fraction,
                            near_fraction=args.near_fraction, long_wall_fraction=args.long_wall_fraction,
                            split_rule=args.split_rule, expert=ExpertConfig(comfort_weight=args.comfort_weight, comfort_m=args.comfort_m,
                                                comfort_tube_m=args.comfort_tube_m))
    except ValueError as exc:
        print(f"oavat planner collect: {exc}", file=sys.stderr)
        return 2
    try:
        collect(cfg, args.out)
    except ValueError as exc:  # a folder collected with another configuration
        print(f"oavat planner collect: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
