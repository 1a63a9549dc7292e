"""`python -m bench.planner.export SRC DST [--log FILE]`: the checkpoint we ship.

Keeps only the inference (EMA) weights of a training checkpoint, stored as float16 (half the
size; loading casts them back to the model's float32), and records in its metadata where it
came from: the source's metadata (data set, seed, epochs, validation losses), the command that
trained it and the tail of the training log. No optimizer state, nothing to unpickle.

``--ddim-steps K`` also changes the number of DDIM steps the checkpoint plans with by default
(its config's ``num_inference_steps``; the weights are untouched) and records the change in the
metadata; exporting a shipped (already float16) checkpoint onto itself with it re-stamps it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Optional, Sequence

import torch

from algorithms.planning.checkpoint import FORMAT, VERSION, read_checkpoint
from algorithms.planning.model import PlannerModelConfig


def export(src: Path, dst: Path, command: str = "", log: Optional[Path] = None,
           ddim_steps: Optional[int] = None) -> dict:
    """Write the shipped form of ``src`` to ``dst`` (atomically; ``dst`` may be ``src``) and
    return its metadata. Raises CheckpointError (a ValueError) for a missing or corrupt
    ``src``, ValueError for ``ddim_steps`` outside [1, num_train_timesteps]."""
    blob = read_checkpoint(src)
    config_json = blob["config_json"]
    if ddim_steps is not None:
        config = blob["config"].to_dict()
        before = config["num_inference_steps"]
        config["num_inference_steps"] = int(ddim_steps)
        config_json = json.dumps(PlannerModelConfig.from_dict(config).to_dict())  # validates the count
    weights = {k: (v.half() if v.is_floating_point() else v) for k, v in blob["model"].items()}
    meta = dict(blob["meta"])
    meta["exported_from"] = str(src)
    if ddim_steps is not None:
        meta.setdefault("ddim_steps_changes", []).append({"from": before, "to": int(ddim_steps)})
    if command:
        meta["train_command"] = command
    if log is not None and log.is_file():
        meta["train_log_tail"] = log.read_text().splitlines()[-15:]
    out = {"format": FORMAT, "version": VERSION, "config_json": config_json, "model": weights,
           "train_state": None, "meta_json": json.dumps(meta)}
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    torch.save(out, tmp)
    os.replace(tmp, dst)
    return meta


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.planner.export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src", type=Path)
    p.add_argument("dst", type=Path)
    p.add_argument("--command", default="", help="the command that trained SRC (recorded)")
    p.add_argument("--log", type=Path, default=None, help="training log (its tail is recorded)")
    p.add_argument("--ddim-steps", type=int, default=None,
                   help="DDIM steps the checkpoint plans with by default (default: the source's)")
    a = p.parse_args(argv)
    try:
        export(a.src, a.dst, a.command, a.log, a.ddim_steps)
    except (ValueError, OSError) as exc:  # CheckpointError: missing, corrupt or not ours
        print(f"oavat planner export: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {a.dst} ({a.dst.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
