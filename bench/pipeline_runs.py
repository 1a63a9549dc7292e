"""Shared command line of the benchmarks that fly a pipeline configuration closed loop over maps
and seeds and read its insides (`oavat bench confidence`, `oavat bench coasting`)."""
from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Optional

from bench.trackers import require_pipeline_tracker


def add_arguments(p: argparse.ArgumentParser, *, episodes: int, seed: int, out: str) -> None:
    """--tracker, --maps, --episodes, --max-steps, --seed, --jobs, --out and --json."""
    p.add_argument("--tracker", default="oavat")
    p.add_argument("--maps", default="parking_lot,urban_city,complex_room")
    p.add_argument("--episodes", type=int, default=episodes)
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--seed", type=int, default=seed)
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--out", type=Path, default=Path(out))
    p.add_argument("--json", action="store_true")


def map_names(args: argparse.Namespace) -> list[str]:
    """The maps ``--maps`` names, in its order."""
    return [m for m in args.maps.split(",") if m]


def episode_tasks(p: argparse.ArgumentParser, args: argparse.Namespace) -> Optional[list[tuple]]:
    """(tracker, map, seed, max_steps) per episode, map by map; ``p.error`` (exit 2) on an unknown
    map or a count below 1; None (the reason on stderr) when the tracker's parts are unavailable."""
    from sim.maps import MAP_NAMES

    maps = map_names(args)
    for m in maps:
        if m not in MAP_NAMES:
            p.error(f"unknown map {m!r}; known: {', '.join(MAP_NAMES)}")
    if args.episodes < 1 or args.max_steps < 1 or args.jobs < 1:
        p.error("--episodes, --max-steps and --jobs must be >= 1")
    if not require_pipeline_tracker(p, args.tracker):
        return None
    return [(args.tracker, m, args.seed + i, args.max_steps) for m in maps for i in range(args.episodes)]
