"""`oavat bench coasting`: how far from the target is the world-frame prediction while it is unseen?

    oavat bench coasting --maps parking_lot,urban_city,complex_room --seed 3000 --episodes 5 --json

Flies the pipeline (`--tracker`, default ``oavat``) closed loop, lock-step, and records at every
step the target's true position and the pipeline's world-frame filter (position and velocity),
both in the pipeline's odometry frame (the truth is placed there from its true range and bearing
and the pipeline's own pose, so odometry drift does not count as prediction error). A *loss* is a
visible step (the paper's rule, `info["visible"]`) followed by an invisible one with the filter
running. Over each invisible streak the filter's state at the loss is extrapolated by every
predictor and compared with the truth:

- ``stay``: the target stopped where it was lost;
- ``tau_T``: constant velocity decaying with time constant T s (`GroundConfig.velocity_tau_s`,
  the shipped coasting, is 3 s), ``tau_inf`` without decay;
- ``pipeline``: what the pipeline's filter really held at that step (its coasting plus any
  re-detection it accepted, right or wrong);
- ``slide_map``: the shipped coasting (tau 3 s) turned along the simulator's true obstacles where
  it would run into them (`algorithms.tracking.obstacle_coast`), an oracle: what a map of the
  obstacles would be worth (the frame at the loss is placed in the world by the true drone pose).

The figure the thirty-fourth round (algorithms/README.md) used to show that no motion model
without the map follows a walker round the obstacle it went behind; a new predictor (e.g. along
obstacle edges) can be screened here offline, free of the closed loop's noise, before flying it.
Writes `coasting.png` (median error by time since the loss) and `coasting.json` to `--out`;
`--json` prints, last, ``{"losses", "bins_s", "predictors": {NAME: {BIN: {"n", "median_m",
"mean_m"}}}}`` (an empty bin has n 0 and null errors). Blocking, CPU: the cost of `oavat bench
track` for the same episodes.
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from algorithms.tracking.obstacle_coast import IsFree, slide_path
from bench import pipeline_runs, track
from bench.diagnoses import odometry_in_world, rotation

# frame_*: world = R(frame_yaw) @ odometry + (frame_x, frame_y) at that step (`odometry_in_world`)
COLUMNS = ("stamp", "visible", "truth_x", "truth_y", "x", "y", "vx", "vy", "frame_yaw", "frame_x", "frame_y")
BIN_EDGES_S = (0.0, 1.0, 2.0, 4.0, math.inf)
DEFAULT_TAUS_S = (0.5, 1.0, 2.0, 3.0, 5.0, math.inf)
SLIDE_TAU_S = 3.0   # the shipped coasting's (GroundConfig.velocity_tau_s)


def run_episode(tracker: str, map_name: str, seed: int, max_steps: int) -> np.ndarray:
    """(N, 11) rows of `COLUMNS`, one per step of a lock-step episode (blocking); the filter's
    columns are NaN while it is not running."""
    rows: list[tuple[float, ...]] = []

    def record(policy, info: dict, obs) -> None:
        ground, odom = policy.pipe.ground, policy.pipe.odometry
        rho, theta = float(info["rho"]), float(info["theta"])   # theta + = right; body y is left
        truth = odom.to_world(np.array([rho * math.cos(theta), -rho * math.sin(theta)]))
        state = ([math.nan] * 4 if ground is None or not ground.initialized
                 else [*map(float, ground.position), *map(float, ground.velocity)])
        yaw, offset = odometry_in_world(info["drone_pose"], odom)
        rows.append((float(obs.stamp), float(bool(info["visible"])), float(truth[0]), float(truth[1]), *state,
                     yaw, *map(float, offset)))

    track.run_episode(tracker, map_name, 0, seed, max_steps, on_step=record)
    return np.asarray(rows, dtype=np.float64).reshape(-1, len(COLUMNS))


def _task(args: tuple) -> np.ndarray:
    return run_episode(*args)


def map_is_free(map_name: str) -> IsFree:
    """World-frame ``is_free(x, y)`` of where the simulator's people can stand on ``map_name``."""
    from sim.maps import get_map
    from sim.occupancy import rasterize
    from sim.world import walkable_grid
    return walkable_grid(rasterize(get_map(map_name))).is_free


def predictor_name(tau_s: float) -> str:
    return "tau_inf" if math.isinf(tau_s) else f"tau_{tau_s:g}"


def bin_name(lo: float, hi: float) -> str:
    return f"{lo:g}+" if math.isinf(hi) else f"{lo:g}-{hi:g}"


def coast(p0: np.ndarray, v0: np.ndarray, t_s: float, tau_s: float) -> np.ndarray:
    """(2,) position ``t_s`` s after (p0, v0) with the velocity decaying at ``tau_s`` (inf: none)."""
    reach = t_s if math.isinf(tau_s) else tau_s * (1.0 - math.exp(-t_s / tau_s))
    return np.asarray(p0, dtype=np.float64) + np.asarray(v0, dtype=np.float64) * reach


def loss_errors(rows: np.ndarray, taus_s: Sequence[float] = DEFAULT_TAUS_S,
                is_free: Optional[IsFree] = None) -> tuple[int, dict[str, list]]:
    """(number of losses, {predictor: [(t since the loss s, error m), ...]}) over one episode's
    (N, 11) `COLUMNS` rows (module doc); ``is_free``: the map's world-frame free space, which adds
    the ``slide_map`` predictor. ValueError on rows of the wrong shape or taus <= 0."""
    rows = np.asarray(rows, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != len(COLUMNS):
        raise ValueError(f"rows must be (N, {len(COLUMNS)}) ({', '.join(COLUMNS)}), got {rows.shape}")
    if any(not t > 0 for t in taus_s):
        raise ValueError(f"every tau must be > 0 (inf: no decay), got {list(taus_s)!r}")
    names = ("stay", *map(predictor_name, taus_s), "pipeline", *(("slide_map",) if is_free is not None else ()))
    out: dict[str, list] = {name: [] for name in names}
    losses, k, n = 0, 0, len(rows)
    while k < n - 1:
        lost = rows[k, 1] > 0.5 and rows[k + 1, 1] < 0.5 and np.all(np.isfinite(rows[k, 4:8]))
        if not lost:
            k += 1
            continue
        losses += 1
        p0, v0 = rows[k, 4:6], rows[k, 6:8]
        j = k + 1
        while j < n and rows[j, 1] < 0.5:
            j += 1
        streak = range(k + 1, j)
        if is_free is not None and len(streak):
            r = rotation(rows[k, 8])   # the loss's state into the world, its slide back at each step
            slid = slide_path(r @ p0 + rows[k, 9:11], r @ v0, rows[k + 1:j, 0] - rows[k, 0], is_free, SLIDE_TAU_S)
            for i, q in zip(streak, slid):
                back = rotation(rows[i, 8]).T @ (q - rows[i, 9:11])
                out["slide_map"].append((float(rows[i, 0] - rows[k, 0]), float(np.linalg.norm(back - rows[i, 2:4]))))
        for j in streak:
            t, truth = float(rows[j, 0] - rows[k, 0]), rows[j, 2:4]
            out["stay"].append((t, float(np.linalg.norm(p0 - truth))))
            for tau in taus_s:
                out[predictor_name(tau)].append((t, float(np.linalg.norm(coast(p0, v0, t, tau) - truth))))
            if np.all(np.isfinite(rows[j, 4:6])):
                out["pipeline"].append((t, float(np.linalg.norm(rows[j, 4:6] - truth))))
        k = streak.stop
    return losses, out


def summarize(losses: int, errors: dict[str, list], edges_s: Sequence[float] = BIN_EDGES_S) -> dict:
    """The reported figures (module doc) from `loss_errors` results, pooled over episodes."""
    bins = [(edges_s[i], edges_s[i + 1]) for i in range(len(edges_s) - 1)]
    table: dict[str, dict] = {}
    for name, pairs in errors.items():
        v = np.asarray(pairs, dtype=np.float64).reshape(-1, 2)
        table[name] = {}
        for lo, hi in bins:
            e = v[(v[:, 0] > lo) & (v[:, 0] <= hi), 1]
            table[name][bin_name(lo, hi)] = {"n": int(len(e)),
                                             "median_m": round(float(np.median(e)), 3) if len(e) else None,
                                             "mean_m": round(float(np.mean(e)), 3) if len(e) else None}
    return {"losses": int(losses), "bins_s": [bin_name(lo, hi) for lo, hi in bins], "predictors": table}


def _plot(result: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    bins = result["bins_s"]
    for name, row in result["predictors"].items():
        y = [np.nan if row[b]["median_m"] is None else row[b]["median_m"] for b in bins]
        ax.plot(range(len(bins)), y, marker="o", lw=2.5 if name == "pipeline" else 1.2, label=name)
    ax.set_xticks(range(len(bins)), [f"{b} s" for b in bins])
    ax.set_xlabel("time since the target went out of sight")
    ax.set_ylabel("median distance to the target, m")
    ax.set_title(f"world-frame prediction while unseen ({result['losses']} losses)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _taus(text: str) -> list[float]:
    try:
        return [math.inf if t.strip() in ("inf", "none") else float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--taus wants comma-separated seconds or 'inf', got {text!r}") from None


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="oavat bench coasting", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    pipeline_runs.add_arguments(p, episodes=5, seed=3000, out="runs/bench-coasting")
    p.add_argument("--taus", type=_taus, default=list(DEFAULT_TAUS_S), help="velocity time constants, s (inf: none)")
    args = p.parse_args(argv)
    if not args.taus or any(not t > 0 for t in args.taus):
        p.error(f"--taus must be > 0 (inf: no decay), got {args.taus!r}")
    tasks = pipeline_runs.episode_tasks(p, args)
    if tasks is None:
        return 2
    maps = pipeline_runs.map_names(args)
    print(f"running {len(tasks)} episodes of {args.tracker} on {args.jobs} processes", flush=True)
    losses, errors = 0, {}
    free = {name: map_is_free(name) for name in maps}
    with mp.get_context("spawn").Pool(args.jobs) as pool:
        for k, rows in enumerate(pool.imap(_task, tasks), 1):
            n, e = loss_errors(rows, args.taus, free[tasks[k - 1][1]])
            losses += n
            for name, pairs in e.items():
                errors.setdefault(name, []).extend(pairs)
            print(f"[{k}/{len(tasks)}] {tasks[k - 1][1]} seed {tasks[k - 1][2]}: {n} losses", flush=True)
    result = summarize(losses, errors)
    args.out.mkdir(parents=True, exist_ok=True)
    _plot(result, args.out / "coasting.png")
    (args.out / "coasting.json").write_text(json.dumps({"result": result, "tracker": args.tracker, "maps": maps,
                                                        "seed": args.seed, "episodes": args.episodes}, indent=1))
    for name, row in result["predictors"].items():
        cells = ", ".join(f"{b} s {'-' if c['median_m'] is None else format(c['median_m'], '.2f')}"
                          for b, c in row.items())
        print(f"{name:>9}: median m {cells}")
    print(f"wrote {args.out / 'coasting.png'}, {args.out / 'coasting.json'}")
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
