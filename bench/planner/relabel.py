"""Re-plan the expert paths of a collected data set with another expert, keeping its scenes.

Rendering is most of the collector's time; the expert is a function of a sample's layout alone
(room, obstacles, tracker pose, target position: all stored). ``relabel`` rebuilds each sample's
occupancy from those fields exactly as the collector did (``scene.layout_from_arrays`` +
``scene.occupancy``), runs ``plan_expert`` with the new ``ExpertConfig`` and writes a new data set
(same format and version; ``traj``, ``goal_distance`` and ``expert_length`` replaced, every other field
copied). A sample whose expert fails under the new config is dropped and counted
(``stats_this_run.dropped_expert``); there ``collect`` with the same config would instead have
redrawn that index's scene, which is the only difference between the two routes. With the
collector's own expert config it reproduces the stored paths to float32 rounding (the stored pose
is float32; test).

CLI: ``oavat planner relabel`` = ``python -m bench.planner.relabel --data SRC --out DST [--comfort-weight W] [--comfort-m M]
[--comfort-tube-m D] [--workers K]``. Blocking; ~10 ms per sample on one core (20k samples: ~2 min on 2 cores).
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path as FsPath
from typing import Any, Callable, Sequence

import numpy as np

from bench.planner.collect import FIELDS, write_manifest
from bench.planner.dataset import DatasetError, read_manifest
from bench.planner.expert import ExpertConfig, plan_expert
from bench.planner.scene import layout_from_arrays, occupancy


def relabel_arrays(z: dict[str, np.ndarray], structures: Sequence[str], resolution: float, horizon: int,
                   expert: ExpertConfig) -> tuple[dict[str, np.ndarray], int]:
    """One shard's arrays -> (the arrays with new expert fields, number of samples dropped)."""
    keep, traj, goal_d, length = [], [], [], []
    for k in range(len(z["index"])):
        layout = layout_from_arrays(z["room"][k], z["obstacles"][k], z["person"][k], z["tracker_pose"][k],
                                    z["target_xy"][k], structures[int(z["structure"][k])], resolution)
        pose = np.asarray(z["tracker_pose"][k], dtype=np.float64)
        path = plan_expert(occupancy(layout), pose[:2], np.asarray(z["target_xy"][k], dtype=np.float64), expert)
        if path is None:
            continue
        keep.append(k)
        traj.append(path.waypoints_body(pose, horizon))
        goal_d.append(path.goal_distance)
        length.append(path.length_m)
    sel = np.asarray(keep, dtype=np.int64)
    out = {name: z[name][sel] for name in FIELDS}
    out["traj"] = np.asarray(traj, dtype=np.float32).reshape(len(sel), horizon, 2)
    out["goal_distance"] = np.asarray(goal_d, dtype=np.float32)
    out["expert_length"] = np.asarray(length, dtype=np.float32)
    return out, len(z["index"]) - len(sel)


def _relabel_shard(args: tuple[str, str, list[str], float, int, ExpertConfig]) -> tuple[str, int, int]:
    """Worker: relabel one shard file; returns (file name, samples kept, samples dropped)."""
    src, dst, structures, resolution, horizon, expert = args
    with np.load(src, allow_pickle=False) as f:
        z = {name: f[name] for name in FIELDS}
    out, dropped = relabel_arrays(z, structures, resolution, horizon, expert)
    tmp = dst + ".tmp.npz"
    np.savez_compressed(tmp, **out)
    os.replace(tmp, dst)
    return os.path.basename(dst), len(out["index"]), dropped


def relabel(data: str | os.PathLike[str], out_dir: str | os.PathLike[str], expert: ExpertConfig, workers: int = 2,
            progress: Callable[[str], None] = print) -> dict[str, Any]:
    """Write ``out_dir`` (shards + manifest) from ``data`` with ``expert``; returns the new manifest. Blocking."""
    src, out = FsPath(data), FsPath(out_dir)
    if src.resolve() == out.resolve():
        raise ValueError("relabel writes a new data set: --out must differ from --data")
    man = read_manifest(src)
    for shard in man["shards"]:
        if not (src / shard["file"]).is_file():
            raise DatasetError(src, f"shard {shard['file']} missing (collection incomplete?)")
    out.mkdir(parents=True, exist_ok=True)
    res, horizon = float(man["grid"]["resolution"]), int(man["horizon"])
    jobs = [(str(src / s["file"]), str(out / s["file"]), list(man["structures"]), res, horizon, expert)
            for s in man["shards"]]
    t0 = time.monotonic()
    progress(f"relabel: {man['samples']} samples in {len(jobs)} shards, {workers} workers -> {out}")
    counts: dict[str, tuple[int, int]] = {}
    with mp.get_context("spawn").Pool(max(1, workers)) as pool:
        for name, kept, dropped in pool.imap_unordered(_relabel_shard, jobs):
            counts[name] = (kept, dropped)
            done = sum(c[0] + c[1] for c in counts.values())
            progress(f"relabel: {len(counts)}/{len(jobs)} shards, {done} samples, {done / max(time.monotonic() - t0, 1e-9):.0f}/s")
    shards, start = [], 0
    for s in man["shards"]:
        kept = counts[s["file"]][0]
        shards.append({"file": s["file"], "start": start, "count": kept})
        start += kept
    dropped = sum(c[1] for c in counts.values())
    new = dict(man)
    new["samples"] = start
    new["config"] = dict(man["config"], expert=asdict(expert), samples=start)
    new["shards"] = shards
    new["stats_this_run"] = {"relabelled_from": str(src), "kept": start, "dropped_expert": dropped}
    new["created_unix"] = time.time()
    write_manifest(out, new)
    progress(f"relabel: done in {time.monotonic() - t0:.1f} s; kept {start}, dropped {dropped}")
    return new


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="oavat planner relabel",
                                 description="Re-plan a data set's expert paths with another expert config.")
    ap.add_argument("--data", required=True, help="source data set folder")
    ap.add_argument("--out", required=True, help="new data set folder")
    ap.add_argument("--comfort-weight", type=float, default=None, help="ExpertConfig.comfort_weight (default: the source's)")
    ap.add_argument("--comfort-m", type=float, default=None, help="ExpertConfig.comfort_m (default: the source's)")
    ap.add_argument("--comfort-tube-m", type=float, default=None, help="ExpertConfig.comfort_tube_m (default: the source's)")
    ap.add_argument("--workers", type=int, default=2)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        man = read_manifest(args.data)
        expert = ExpertConfig(**man["config"]["expert"])
        changes = {k: v for k, v in (("comfort_weight", args.comfort_weight), ("comfort_m", args.comfort_m),
                                     ("comfort_tube_m", args.comfort_tube_m)) if v is not None}
        relabel(args.data, args.out, replace(expert, **changes), args.workers)
    except (ValueError, OSError) as exc:
        print(f"relabel: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
