"""Planner latency: DDIM steps against wall time per plan, the torch modules side by side with the
fast CPU copy (``algorithms.planning.cpu_inference``) that the planner uses by default.

    oavat bench planner-latency [--steps 2,4,8,16] [--samples 5] [--no-critic] [--repeats 30] [--json]

Inputs are freshly collected planning samples (``bench.planner.collect.make_sample``, held-out
indices, ~0.1 s each), one per plan in turn; both variants plan the same inputs with the same
seeds, interleaved so that a change in the machine's load hits both alike. Each row reports the
median and 95th percentile of ``DiffusionPlanner.plan`` (one image; ``--samples`` draws in one
batch, the critic's selection and refinement included) after 3 warm-up plans, and the largest
waypoint difference between the two variants' paths (float rounding, metres). One torch thread by
default: the planner worker's setting. Blocking, CPU bound: ~2 x repeats x (sum of both
variants' latencies) per row.

``--json`` prints one object on the last line: ``{"threads", "samples", "critic", "checkpoint",
"rows": [{"ddim_steps", "torch_ms", "torch_p95_ms", "fast_ms", "fast_p95_ms", "speedup",
"max_path_diff_m"}, ...]}``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

WEIGHTS = Path(__file__).resolve().parents[2] / "algorithms" / "planning" / "weights"
# test-split samples of the shipped checkpoints' data set (split rule mod20: index % 20 == 1, held
# out from their training; default look, which costs a plan the same time as a randomized one)
FIRST_INDEX = 19_001


def make_inputs(n: int, first_index: int = FIRST_INDEX) -> list[tuple[np.ndarray, np.ndarray]]:
    """n (image (120, 160, 3) uint8, box (4,) normalized) planning inputs from the collector: the
    samples ``first_index``, ``first_index + 20``, ... (every 20th index is in the same split)."""
    from bench.planner.collect import CollectConfig, make_sample

    cfg = CollectConfig()
    out = []
    for i in range(n):
        s = make_sample(first_index + 20 * i, cfg)
        out.append((s["image"], s["box"].astype(np.float64)))
    return out


def _timed(planner: Any, image: np.ndarray, box: np.ndarray, seed: int) -> tuple[float, np.ndarray]:
    t0 = time.perf_counter()
    path = planner.plan(image, box, seed=seed)
    return (time.perf_counter() - t0) * 1e3, path.waypoints


def run(steps: Sequence[int] = (2, 4, 8, 16), samples: int = 5, critic: bool = True, repeats: int = 30,
        threads: int = 1, checkpoint: str | Path = WEIGHTS / "planner.pt", n_inputs: int = 8,
        progress=None) -> dict[str, Any]:
    """Measure every row (see module doc); ``progress(str)`` gets one line per row."""
    import torch

    from algorithms.planning.planner import DiffusionPlanner

    if repeats < 1 or samples < 1 or threads < 1 or n_inputs < 1 or not steps:
        raise ValueError("repeats, samples, threads and n_inputs must be >= 1 and steps non-empty")
    torch.set_num_threads(threads)
    crit = WEIGHTS / "freespace.pt" if critic and samples > 1 else None
    planners = {k: {name: DiffusionPlanner.load(checkpoint, num_steps=k, samples=samples, critic=crit, fast_cpu=fast)
                    for name, fast in (("torch", False), ("fast", True))} for k in steps}  # fails fast
    inputs = make_inputs(n_inputs)
    rows = []
    for k, variants in planners.items():
        for pl in variants.values():  # warm-up (the fast copy traces its U-Net here)
            for i in range(3):
                pl.plan(*inputs[i % len(inputs)], seed=i)
        times: dict[str, list[float]] = {name: [] for name in variants}
        diff = 0.0
        for r in range(repeats):
            image, box = inputs[r % len(inputs)]
            paths = {}
            for name, pl in variants.items():
                ms, paths[name] = _timed(pl, image, box, seed=r)
                times[name].append(ms)
            diff = max(diff, float(np.abs(paths["torch"] - paths["fast"]).max()))
        row = {"ddim_steps": int(k)}
        for name, ts in times.items():
            row[f"{name}_ms"] = round(float(np.median(ts)), 2)
            row[f"{name}_p95_ms"] = round(float(np.percentile(ts, 95)), 2)
        row["speedup"] = round(row["torch_ms"] / row["fast_ms"], 2)
        row["max_path_diff_m"] = diff
        rows.append(row)
        if progress:
            progress(f"{k:>3} DDIM steps: torch {row['torch_ms']:7.1f} ms (p95 {row['torch_p95_ms']:.1f})  "
                     f"fast {row['fast_ms']:7.1f} ms (p95 {row['fast_p95_ms']:.1f})  x{row['speedup']:.2f}")
    return {"threads": threads, "samples": samples, "critic": crit is not None,
            "checkpoint": str(Path(checkpoint).name), "rows": rows}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="oavat bench planner-latency", description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", default="2,4,8,16", help="comma-separated DDIM step counts")
    p.add_argument("--samples", type=int, default=5, help="draws per plan (the planner worker's default: 5)")
    p.add_argument("--no-critic", action="store_true", help="plain medoid, no free-space critic")
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--checkpoint", default=str(WEIGHTS / "planner.pt"))
    p.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    args = p.parse_args(argv)
    from algorithms.planning.checkpoint import CheckpointError

    try:
        steps = [int(s) for s in args.steps.split(",") if s.strip()]
    except ValueError:
        p.error(f"--steps must be comma-separated integers, got {args.steps!r}")
    try:
        res = run(steps, args.samples, not args.no_critic, args.repeats, args.threads, args.checkpoint,
                  progress=lambda s: print(s, file=sys.stderr, flush=True))
    except CheckpointError as exc:
        print(f"oavat bench planner-latency: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        p.error(str(exc))
    except Exception as exc:  # anything else: one clear line, not a trace
        print(f"oavat bench planner-latency: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(res))
    else:
        for r in res["rows"]:
            print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
