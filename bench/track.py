"""`oavat bench track`: closed-loop tracking benchmark in the simulator (lock-step, seeded).

    oavat bench track --tracker oracle,idle,fan,oavat-pid --maps simple_room,complex_room --episodes 10
    oavat bench track --list-maps | --list-trackers

Every (tracker, map, episode) runs in its own process from a pool (`--jobs`), lock-step: one
simulator step per tracker step, every step counted (re-detection and planning included), no
wall-clock dependence, so a seed gives the same episode for every tracker. Episode i of a map
uses seed `--seed + i`. Writes `results.md`, `results.csv`, top-down trajectory plots (target and
drone, target-invisible steps marked) and per-episode rewards to `--out`; `--trace` adds one CSV
per episode (`traces/`: phase, IoU with the ground truth, visibility, range, bearing, similarity,
confidence and action at every step, and a closing row for the state the last action led to, with
NaN actions), the first thing to read when an episode fails; `--failures`
classifies each failed episode (`bench/failures.py`) into `failures.md` and draws its frames around
the loss and a top-down view of target, drone and prediction into `failures/`. `--json` prints, last,
`{"results": {TRACKER: {MAP: {"AR", "EL", "SR"}, ..., "overall": {...}}}, "steps_per_s": ...}`.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing as mp
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from bench.trackers import TRACKERS, Unavailable, make_tracker


@dataclass
class EpisodeResult:
    tracker: str
    map_name: str
    episode: int
    seed: int
    reward_sum: float
    length: int
    success: bool
    collisions: int
    seconds: float
    drone: list = field(default_factory=list)
    target: list = field(default_factory=list)
    visible: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    trace: list = field(default_factory=list)   # per-step rows (TRACE_COLUMNS) with --trace / --failures
    failure: Optional[dict] = None              # --failures: bench.failures.FailureReport of a failed episode
    failure_frames: Optional[np.ndarray] = None # ... and its frames around the loss (montage, uint8)
    predicted: list = field(default_factory=list)  # --failures: the pipeline's world-frame target prediction


TRACE_COLUMNS = ("step", "phase", "iou", "visible", "visible_fraction", "rho_m", "theta_deg", "similarity",
                 "confidence", "v_forward", "v_lateral", "v_vertical", "yaw_rate")


def _trace_row(step: int, policy, info: dict, action: np.ndarray) -> tuple:
    """One step of a pipeline tracker: its phase and the IoU of its (or its predicted) box with
    the target's ground-truth amodal box (-1 without either), the target's visibility and pose
    relative to the camera, the prototype similarity, c_t and the action."""
    from algorithms.types import iou_matrix

    res = getattr(policy, "last", None)
    gt = info.get("amodal_box")
    phase, iou, sim, conf = "-", -1.0, float("nan"), float("nan")
    if res is not None:
        phase, conf = res.phase.value, float(res.confidence)
        sim = float("nan") if res.similarity is None else float(res.similarity)
        box = res.box if res.box is not None else res.predicted_box
        if box is not None and gt is not None:
            iou = float(iou_matrix(np.asarray(box, dtype=np.float64), np.asarray(gt, dtype=np.float64))[0, 0])
    return (step, phase, round(iou, 3), int(bool(info["visible"])), round(float(info["visible_fraction"]), 3),
            round(float(info["rho"]), 3), round(math.degrees(float(info["theta"])), 1), round(sim, 3),
            round(conf, 3), *[round(float(a), 3) for a in action])


FAILURE_FRAMES_BEFORE, FAILURE_FRAMES_AFTER, FAILURE_FRAME_STRIDE = 8, 22, 2


def _failure_tile(step: int, obs, policy, info: dict) -> np.ndarray:
    """The frame (H, W, 3) RGB with the target's ground-truth amodal box (green) and the
    pipeline's box or predicted box (red), labelled with step, phase and visible fraction."""
    import cv2

    from bench.failures import draw_box

    tile = np.ascontiguousarray(obs.rgb).copy()
    res = getattr(policy, "last", None)
    gt = info.get("amodal_box")
    draw_box(tile, None if gt is None else np.asarray(gt, dtype=np.float64), (0, 255, 0))
    phase = "-"
    if res is not None:
        phase = res.phase.value
        box = res.box if res.box is not None else res.predicted_box
        draw_box(tile, None if box is None else np.asarray(box, dtype=np.float64), (255, 0, 0))
    cv2.putText(tile, f"{step} {phase} {float(info['visible_fraction']):.2f}", (2, 10),
                cv2.FONT_HERSHEY_PLAIN, 0.7, (255, 255, 255), 1)
    return tile


def _predicted_world(policy, start: tuple) -> tuple[float, float]:
    """The pipeline's world-frame filter estimate of the target in world metres (NaN without one)."""
    ground = getattr(getattr(policy, "pipe", None), "ground", None)
    if ground is None or not ground.initialized:
        return (math.nan, math.nan)
    from algorithms.planning.geometry import body_to_world
    x, y = body_to_world(ground.position, (start[0], start[1], start[3]))[0]   # start: (x, y, z, yaw)
    return (round(float(x), 3), round(float(y), 3))


def run_episode(tracker: str, map_name: str, episode: int, seed: int, max_steps: int,
                trace: bool = False, failures: bool = False,
                on_step: Optional[Callable[[Any, dict, Any], None]] = None) -> EpisodeResult:
    """One lock-step episode (blocking; ~5-20 s on one core); ``trace`` records `TRACE_COLUMNS`;
    ``failures`` also classifies a failed episode (`bench.failures`) and keeps its frames around
    the loss (a ring buffer of the last frames: the loss lies at most ``lost_steps`` back);
    ``on_step(policy, info, obs)`` is called after every action, before the world steps (``obs``,
    ``info``: the frame the policy just saw and its ground truth)."""
    from collections import deque

    from sim import TrackingWorld, WorldConfig

    policy = make_tracker(tracker)
    trace = trace or failures
    t0 = time.perf_counter()
    with TrackingWorld(WorldConfig(map_name=map_name, seed=seed, max_steps=max_steps)) as world:
        obs, info = world.reset(seed)
        policy.reset(world, obs, info)
        res = EpisodeResult(tracker, map_name, episode, seed, 0.0, 0, False, 0, 0.0)
        keep = world.metrics_cfg.lost_steps + FAILURE_FRAMES_BEFORE + 2
        frames: deque = deque(maxlen=keep)
        start = info["drone_pose"]   # the pipeline's odometry frame is the drone's start pose
        while True:
            action = policy.act(obs, info)
            if on_step is not None:
                on_step(policy, info, obs)
            if trace:
                res.trace.append(_trace_row(info["step"], policy, info, action))
            if failures:
                frames.append((info["step"], _failure_tile(info["step"], obs, policy, info)))
                res.predicted.append(_predicted_world(policy, start))
            obs, reward, terminated, truncated, info = world.step(action)
            st = world.state
            res.drone.append((round(st.drone.x, 3), round(st.drone.y, 3)))
            res.target.append((round(st.target[0], 3), round(st.target[1], 3)))
            res.visible.append(bool(info["visible"]))
            res.rewards.append(float(reward))
            if terminated or truncated:
                break
        if trace:  # the state the last action led to: whether the episode ended with the target in view
            res.trace.append(_trace_row(info["step"], policy, info, np.full(4, np.nan)))
        stats = world.episode_stats
    res.reward_sum, res.length, res.success = stats.reward_sum, stats.length, stats.success
    res.collisions, res.seconds = stats.collisions, time.perf_counter() - t0
    if failures and not res.success and res.trace:
        _record_failure(res, frames)
    return res


def _record_failure(res: EpisodeResult, frames) -> None:
    """Classify the failed episode ``res`` and draw its frames from the loss - 8 to + 22 steps."""
    from bench.failures import classify, montage

    report = classify(res.trace)
    res.failure = report.as_dict()
    lo, hi = report.lost_step - FAILURE_FRAMES_BEFORE, report.lost_step + FAILURE_FRAMES_AFTER
    tiles = [tile for step, tile in frames if lo <= step <= hi and (step - lo) % FAILURE_FRAME_STRIDE == 0]
    if tiles:
        res.failure_frames = montage(tiles)


def _task(args: tuple) -> EpisodeResult:
    return run_episode(*args)


def _aggregate(results: list[EpisodeResult]) -> dict:
    n = len(results)
    if n == 0:
        return {"AR": math.nan, "EL": math.nan, "SR": math.nan, "episodes": 0}
    return {"AR": sum(r.reward_sum for r in results) / n, "EL": sum(r.length for r in results) / n,
            "SR": sum(r.success for r in results) / n, "episodes": n,
            "collisions": sum(r.collisions for r in results) / n}


def _plots(results: list[EpisodeResult], out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.maps import get_map

    written = []
    trackers = sorted({r.tracker for r in results}, key=list(TRACKERS).index)
    maps = sorted({r.map_name for r in results})
    fig, axes = plt.subplots(len(maps), len(trackers), figsize=(3.2 * len(trackers), 3.2 * len(maps)),
                             squeeze=False)
    for i, m in enumerate(maps):
        spec = get_map(m)
        for j, t in enumerate(trackers):
            ax = axes[i][j]
            for ob in spec.all_obstacles():
                ax.add_patch(plt.Rectangle((ob.cx - ob.hx, ob.cy - ob.hy), 2 * ob.hx, 2 * ob.hy,
                                           color="0.75", zorder=0))
            ep = next((r for r in results if r.tracker == t and r.map_name == m and r.episode == 0), None)
            if ep is None or not ep.drone:
                continue
            d, g, vis = np.asarray(ep.drone), np.asarray(ep.target), np.asarray(ep.visible)
            ax.plot(g[:, 0], g[:, 1], color="tab:red", lw=1, label="target")
            ax.plot(d[:, 0], d[:, 1], color="tab:blue", lw=1, label="drone")
            ax.scatter(g[~vis, 0], g[~vis, 1], s=3, color="black", label="not visible", zorder=3)
            ax.set_title(f"{t} / {m}\nR={ep.reward_sum:.0f} L={ep.length}", fontsize=8)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=6)
    axes[0][0].legend(fontsize=6, loc="best")
    fig.tight_layout()
    p = out / "trajectories.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    written.append(p)
    fig, ax = plt.subplots(figsize=(max(6, 0.5 * len(results)), 3.5))
    labels = [f"{r.tracker}\n{r.map_name}#{r.episode}" for r in results]
    ax.bar(range(len(results)), [r.reward_sum for r in results],
           color=["tab:green" if r.success else "tab:gray" for r in results])
    ax.set_xticks(range(len(results)), labels, rotation=90, fontsize=5)
    ax.set_ylabel("episode reward (AR)")
    ax.set_title("per-episode reward (green: success)")
    fig.tight_layout()
    p = out / "episode_rewards.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    written.append(p)
    return written


def _write_tables(table: dict, results: list[EpisodeResult], out: Path) -> None:
    maps = sorted({r.map_name for r in results})
    lines = ["| tracker | " + " | ".join(f"{m} AR / EL / SR" for m in maps) + " | overall AR / EL / SR |",
             "|---" * (len(maps) + 2) + "|"]
    for t, per_map in table.items():
        cells = [f"{per_map[m]['AR']:.1f} / {per_map[m]['EL']:.0f} / {per_map[m]['SR']:.2f}" for m in maps]
        o = per_map["overall"]
        lines.append(f"| {t} | " + " | ".join(cells) + f" | {o['AR']:.1f} / {o['EL']:.0f} / {o['SR']:.2f} |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["tracker", "map", "episode", "seed", "AR", "EL", "success", "collisions", "seconds"])
        for r in results:
            w.writerow([r.tracker, r.map_name, r.episode, r.seed, f"{r.reward_sum:.3f}", r.length,
                        int(r.success), r.collisions, f"{r.seconds:.2f}"])


def _write_traces(results: list[EpisodeResult], folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for r in results:
        with (folder / f"{r.tracker}-{r.map_name}-{r.seed}.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(TRACE_COLUMNS)
            w.writerows(r.trace)


def _write_failures(results: list[EpisodeResult], out: Path) -> str:
    """failures.md (one row per failed episode, then the count of each class per tracker),
    failures/TRACKER-MAP-SEED.png (the frames) and ...-topdown.png; returns the counts as text."""
    import cv2

    from bench.failures import FAILURE_KINDS, topdown
    from sim.maps import get_map

    folder = out / "failures"
    folder.mkdir(parents=True, exist_ok=True)
    failed = [r for r in results if r.failure is not None]
    lines = ["| tracker | map | seed | AR | class | lost at step | rho m | bearing deg | visible fraction "
             "| phase 15 steps later | closest m |", "|---" * 11 + "|"]
    for r in failed:
        f = r.failure
        lines.append(f"| {r.tracker} | {r.map_name} | {r.seed} | {r.reward_sum:.0f} | {f['kind']} | {f['lost_step']} "
                     f"| {f['rho_m']:.1f} | {f['theta_deg']:.0f} | {f['visible_fraction']:.2f} | {f['phase_after']} "
                     f"| {f['min_rho_m']:.1f} |")
        name = f"{r.tracker}-{r.map_name}-{r.seed}"
        if r.failure_frames is not None:
            cv2.imwrite(str(folder / f"{name}.png"), r.failure_frames[:, :, ::-1])
        if r.drone:
            # res.drone / res.target are recorded after each step, res.predicted before it: the
            # target and drone of step k are entries k - 1 (the start pose is not recorded)
            view = topdown(get_map(r.map_name).all_obstacles(), np.asarray([r.drone[0]] + r.drone[:-1]),
                           np.asarray([r.target[0]] + r.target[:-1]), np.asarray(r.predicted),
                           f["lost_step"], f"{name}: {f['kind']} (loss at step {f['lost_step']})")
            cv2.imwrite(str(folder / f"{name}-topdown.png"), view[:, :, ::-1])
    counts = ["", "| tracker | episodes | failed | " + " | ".join(FAILURE_KINDS) + " |",
              "|---" * (3 + len(FAILURE_KINDS)) + "|"]
    for t in sorted({r.tracker for r in results}, key=list(TRACKERS).index):
        mine = [r for r in failed if r.tracker == t]
        n = sum(r.tracker == t for r in results)
        counts.append(f"| {t} | {n} | {len(mine)} | "
                      + " | ".join(str(sum(r.failure["kind"] == k for r in mine)) for k in FAILURE_KINDS) + " |")
    text = "\n".join(counts[1:]) + "\n"
    (out / "failures.md").write_text("\n".join(lines + counts) + "\n")
    return text


def main(argv: Optional[list[str]] = None) -> int:
    from sim.maps import MAP_NAMES

    p = argparse.ArgumentParser(prog="oavat bench track", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tracker", default="oracle,idle")
    p.add_argument("--maps", default="simple_room")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--out", type=Path, default=Path("runs/bench-track"))
    p.add_argument("--json", action="store_true")
    p.add_argument("--trace", action="store_true",
                   help="write traces/TRACKER-MAP-SEED.csv per episode: phase, IoU with the ground truth, "
                        "visibility, range, bearing, similarity, confidence, action per step")
    p.add_argument("--failures", action="store_true",
                   help="classify every failed episode (bench/failures.py: identity, wrong_lock, overshoot, "
                        "out_of_view, hidden) into failures.md, draw its frames around the loss into "
                        "failures/TRACKER-MAP-SEED.png (green: ground truth, red: the pipeline's box) and a "
                        "top-down view of target, drone and the pipeline's prediction into ...-topdown.png")
    p.add_argument("--list-maps", action="store_true")
    p.add_argument("--list-trackers", action="store_true")
    args = p.parse_args(argv)
    if args.list_maps:
        print("\n".join(MAP_NAMES))
        return 0
    if args.list_trackers:
        print("\n".join(TRACKERS))
        return 0
    trackers = [t for t in args.tracker.split(",") if t]
    maps = [m for m in args.maps.split(",") if m]
    for t in trackers:
        if t not in TRACKERS:
            p.error(f"unknown tracker {t!r}; known: {', '.join(TRACKERS)}")
    for m in maps:
        if m not in MAP_NAMES:
            p.error(f"unknown map {m!r}; known: {', '.join(MAP_NAMES)}")
    if args.episodes < 1 or args.max_steps < 1 or args.jobs < 1:
        p.error("--episodes, --max-steps and --jobs must be >= 1")
    for t in trackers:  # refuse before running anything
        try:
            make_tracker(t)
        except Unavailable as exc:
            print(f"oavat bench track: tracker {t!r} is not available: {exc}", file=sys.stderr)
            return 2
    tasks = [(t, m, i, args.seed + i, args.max_steps, args.trace, args.failures)
             for t in trackers for m in maps for i in range(args.episodes)]
    print(f"running {len(tasks)} episodes ({len(trackers)} trackers x {len(maps)} maps x {args.episodes}) "
          f"on {args.jobs} processes", flush=True)
    t0 = time.perf_counter()
    results: list[EpisodeResult] = []
    ctx = mp.get_context("spawn")
    with ctx.Pool(args.jobs) as pool:
        for k, r in enumerate(pool.imap_unordered(_task, tasks), 1):
            results.append(r)
            print(f"[{k}/{len(tasks)}] {r.tracker:<16} {r.map_name:<20} ep {r.episode}: "
                  f"AR {r.reward_sum:7.1f}  EL {r.length:3d}  {'success' if r.success else 'fail':7} "
                  f"({r.length / r.seconds:.0f} steps/s)", flush=True)
    wall = time.perf_counter() - t0
    results.sort(key=lambda r: (list(TRACKERS).index(r.tracker), r.map_name, r.episode))
    table: dict = {}
    for t in trackers:
        per = {m: _aggregate([r for r in results if r.tracker == t and r.map_name == m]) for m in maps}
        per["overall"] = _aggregate([r for r in results if r.tracker == t])
        table[t] = per
    args.out.mkdir(parents=True, exist_ok=True)
    _write_tables(table, results, args.out)
    plots = _plots(results, args.out)
    if args.trace:
        _write_traces(results, args.out / "traces")
    if args.failures:
        print(_write_failures(results, args.out), end="")
    steps = sum(r.length for r in results)
    busy = sum(r.seconds for r in results)
    print((args.out / "results.md").read_text())
    print(f"{steps} steps in {wall:.1f} s wall ({steps / busy:.0f} steps/s per process, "
          f"{steps / wall:.0f} steps/s overall); wrote {args.out}/results.md, results.csv, "
          + ", ".join(p.name for p in plots))
    if args.json:
        print(json.dumps({"results": table, "steps_per_s": steps / busy if busy else 0.0,
                          "steps_per_s_wall": steps / wall if wall else 0.0, "jobs": args.jobs,
                          "max_steps": args.max_steps, "seed": args.seed}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
