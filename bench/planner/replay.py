"""Closed-loop plan states, re-planned offline: how each planner does where the loop really plans.

The offline evaluation (``bench.planner.eval``) scores planners on the collector's scenes; the
closed loop asks them for plans in states the collector may not cover. ``record`` runs
``oavat bench track`` episodes (lock-step, the same code) and stores, at every plan tick, the
frame, the box the planner was conditioned on, the ground-truth amodal box, the drone's world
pose, the target's world position then and 1, 2, 3 s later, and the map's occupancy grid.
``score`` re-plans every stored state with each planner variant and measures, from the path's end
point, the line of sight (raw grid, within the simulator's 7.5 m) to the target at each of those
times, collisions (segments on the grid inflated by the drone radius) and path length; the
expert (A* to a viewpoint of the target 1 s on) gives the reachable share and its length.

    oavat planner replay record --tracker oavat --maps occlusion_single,occlusion_double --episodes 12 --seed 2000 --out states/
    oavat planner replay score states/ [--json]
    oavat planner replay label states/ --out loop-labels.npz

``label`` turns stored states into training samples for ``oavat planner train --extra``: the
frame and the box the loop planned on, and the collector's expert (``plan_expert``, default
``ExpertConfig``) from the drone's pose to a viewpoint of the target ``--future-s`` on, resampled
to the planner's horizon in the drone's body frame (states without a reachable viewpoint are
dropped and counted). The loop's own states, labelled by the expert: one round of DAgger.

Variants (``--variants``): ``full`` (shipped model, 5 draws, critic, sight selection),
``full-nosight``, ``full-truebox`` (conditioned on the ground-truth amodal box), ``nobox``,
``straight`` (straight-line baseline), ``stay`` (no motion). ``score --box-scale S`` multiplies the
width and height of the box the box-conditioned variants (``full*``) plan on by S about its centre,
as ``PipelineConfig.plan_box_scale`` does in the loop (states recorded with a scale store the scaled
box; ``straight`` keeps the stored one). Blocking and CPU bound; ``record``
takes one episode's time (~10-30 s) per episode, ``score`` ~0.1 s per state and variant.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

FUTURE_STEPS = (0, 10, 20, 30)   # the target's position this many simulator steps (0.1 s) after the plan tick
VARIANTS = ("full", "full-nosight", "full-truebox", "nobox", "straight", "stay")


class _RecordingPlanner:
    """Wraps a planner: every ``plan`` call's image and box are kept until ``take()``."""

    def __init__(self, inner: Any) -> None:
        self.inner, self._calls = inner, []

    def plan(self, image_rgb, box_norm, seed=None):
        self._calls.append((np.array(image_rgb), np.asarray(box_norm, dtype=np.float64).copy()))
        return self.inner.plan(image_rgb, box_norm, seed=seed)

    def take(self) -> list[tuple[np.ndarray, np.ndarray]]:
        calls, self._calls = self._calls, []
        return calls

    def __getattr__(self, name: str) -> Any:   # line_clear, uses_box, ...
        return getattr(self.inner, name)


def record_map(tracker: str, map_name: str, episodes: int, seed: int, max_steps: int = 500,
               progress=print) -> Optional[dict[str, np.ndarray]]:
    """Run ``episodes`` episodes of ``tracker`` on ``map_name`` (seeds ``seed + i``) and return the
    plan states as arrays (None when no plan tick happened): image (N, H, W, 3) uint8, box /
    truebox (N, 4) normalised (truebox NaN when the target is out of the camera's reach), pose (N, 3)
    world x, y, yaw, future (N, len(FUTURE_STEPS), 2) world m, seed (N,), success (N,) bool, and the
    map's grid (G, G) bool with its origin (2,) and resolution."""
    from algorithms.planning import recovery
    from bench.track import run_episode

    rows: list[dict[str, Any]] = []
    grid = None
    for ep in range(episodes):
        ep_rows: list[dict[str, Any]] = []

        def on_step(policy, info, obs):
            hook = getattr(policy, "hook", None)
            if not isinstance(hook, recovery.RecoveryController):
                raise ValueError(f"tracker {tracker!r} has no planner to record")
            if not isinstance(hook.planner, _RecordingPlanner):   # the episode's first frame: never a plan tick
                hook.planner = _RecordingPlanner(hook.planner)
            for image, box in hook.planner.take():
                h, w = image.shape[:2]
                tb = info.get("amodal_box")
                d = info["drone_pose"]
                ep_rows.append({"image": image, "box": box,
                                "truebox": np.full(4, np.nan) if tb is None else np.asarray(tb, float) / [w, h, w, h],
                                "pose": np.array([d[0], d[1], d[3]]), "step": int(info["step"])})
        res = run_episode(tracker, map_name, ep, seed + ep, max_steps, on_step=on_step)
        target = np.array(res.target)   # target[k]: its position after step k + 1
        for r in ep_rows:
            idx = [min(max(r["step"] - 1 + j, 0), len(target) - 1) for j in FUTURE_STEPS]
            r.update(future=target[idx], seed=seed + ep, success=res.success)
        rows += ep_rows
        if grid is None:
            from sim import TrackingWorld, WorldConfig
            with TrackingWorld(WorldConfig(map_name=map_name)) as world:
                grid = world.occupancy_grid()
        progress(f"replay record: {map_name} seed {seed + ep}: {len(ep_rows)} plan ticks, "
                 f"{'success' if res.success else 'fail'}")
    if not rows:
        return None
    out = {k: np.stack([r[k] for r in rows]) for k in ("image", "box", "truebox", "pose", "future")}
    out.update(seed=np.array([r["seed"] for r in rows]), success=np.array([r["success"] for r in rows]),
               grid=grid.occupied, origin=np.asarray(grid.origin, float), resolution=np.float64(grid.resolution))
    return out


def _planners(variants: Sequence[str], weights: Path) -> dict[str, Any]:
    from algorithms.planning.planner import DiffusionPlanner, StraightLinePlanner
    critic = weights / "freespace.pt"
    full = lambda sight: DiffusionPlanner.load(weights / "planner.pt", samples=5, critic=critic, sight_select=sight)
    make = {"full": lambda: full(True), "full-nosight": lambda: full(False), "full-truebox": lambda: full(True),
            "nobox": lambda: DiffusionPlanner.load(weights / "planner-nobox.pt", samples=5, critic=critic),
            "straight": StraightLinePlanner, "stay": lambda: None}
    unknown = [v for v in variants if v not in make]
    if unknown:
        raise ValueError(f"unknown variants {unknown}; known: {', '.join(VARIANTS)}")
    return {v: make[v]() for v in variants}


def score(files: Sequence[Path], variants: Sequence[str] = VARIANTS, weights: Optional[Path] = None,
          drone_radius_m: float = 0.15, rho_max: float = 7.5, box_scale: float = 1.0) -> dict[str, Any]:
    """Re-plan every stored state with each variant -> {variant: {"los_at_end": [per FUTURE_STEPS],
    "collision_rate", "length_m"}, "expert": {"reachable", "length_m"}, "states": N}; ``box_scale``:
    the ``full*`` variants plan on the box with its width and height times this."""
    if not (np.isfinite(box_scale) and 0.0 < box_scale <= 4.0):
        raise ValueError(f"box_scale must be in (0, 4], got {box_scale}")
    import torch

    from algorithms.planning.geometry import body_to_world
    from algorithms.types import scale_box_size
    from bench.planner.expert import plan_expert, segments_free
    from bench.trackers import PLANNER_WEIGHTS
    from sim.occupancy import OccupancyGrid

    torch.set_num_threads(1)
    planners = _planners(variants, Path(weights) if weights else PLANNER_WEIGHTS)
    rows: dict[str, list[list[float]]] = {v: [] for v in variants}
    expert: list[tuple[bool, float]] = []
    n = 0
    for f in files:
        with np.load(f, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        raw = OccupancyGrid(d["grid"], float(d["resolution"]), tuple(float(v) for v in d["origin"]))
        inflated = raw.inflate(drone_radius_m)
        for i in range(len(d["box"])):
            n += 1
            pose, future = d["pose"][i], d["future"][i]
            for name, pl in planners.items():
                box = d["box"][i]
                if name == "full-truebox" and np.all(np.isfinite(d["truebox"][i])) and d["truebox"][i][3] > 0:
                    box = d["truebox"][i]
                if name.startswith("full"):
                    box = scale_box_size(box, box_scale)
                wp = np.zeros((1, 2)) if pl is None else pl.plan(d["image"][i], box, seed=i).waypoints
                world = body_to_world(np.vstack([np.zeros((1, 2)), wp]), pose)
                hit = not bool(np.all(segments_free(inflated.occupied, inflated, world[:-1], world[1:])))
                end = world[-1]
                los = [float(np.linalg.norm(t - end) <= rho_max and segments_free(raw.occupied, raw, end[None], t)[0])
                       for t in future]
                rows[name].append([*los, float(hit), float(np.linalg.norm(np.diff(world, axis=0), axis=1).sum())])
            e = plan_expert(raw, pose[:2], future[1])
            expert.append((e is not None, e.length_m if e is not None else np.nan))
    out: dict[str, Any] = {"states": n, "future_s": [s / 10 for s in FUTURE_STEPS]}
    for name, v in rows.items():
        a = np.asarray(v, dtype=np.float64)
        out[name] = {"los_at_end": [round(float(x), 3) for x in a[:, :len(FUTURE_STEPS)].mean(axis=0)],
                     "collision_rate": round(float(a[:, -2].mean()), 3), "length_m": round(float(a[:, -1].mean()), 3)}
    e = np.asarray(expert, dtype=np.float64)
    out["expert"] = {"reachable": round(float(e[:, 0].mean()), 3), "length_m": round(float(np.nanmean(e[:, 1])), 3)}
    return out


def label(files: Sequence[Path], future_index: int = 1, horizon: int = 8,
          progress=print) -> dict[str, np.ndarray]:
    """Expert labels for stored plan states -> {"image" (N, H, W, 3) uint8, "box" (N, 4) float32,
    "traj" (N, horizon, 2) float32 body-frame m, "seed" (N,), "map_file" (N,) int (index into
    ``files``)}; N counts only the states with a reachable viewpoint of the target
    ``FUTURE_STEPS[future_index]`` steps on. Blocking (~10 ms of A* per state)."""
    from bench.planner.expert import plan_expert
    from sim.occupancy import OccupancyGrid

    if not 0 <= future_index < len(FUTURE_STEPS):
        raise ValueError(f"future_index must be in [0, {len(FUTURE_STEPS)}), got {future_index}")
    keep: dict[str, list[Any]] = {"image": [], "box": [], "traj": [], "seed": [], "map_file": []}
    for k, f in enumerate(files):
        with np.load(f, allow_pickle=False) as z:
            d = {key: z[key] for key in z.files}
        raw = OccupancyGrid(d["grid"], float(d["resolution"]), tuple(float(v) for v in d["origin"]))
        n_kept = 0
        for i in range(len(d["box"])):
            path = plan_expert(raw, d["pose"][i][:2], d["future"][i][future_index])
            if path is None:
                continue
            keep["image"].append(d["image"][i])
            keep["box"].append(np.asarray(d["box"][i], np.float32))
            keep["traj"].append(path.waypoints_body(d["pose"][i], horizon).astype(np.float32))
            keep["seed"].append(int(d["seed"][i]))
            keep["map_file"].append(k)
            n_kept += 1
        progress(f"replay label: {f}: {n_kept} of {len(d['box'])} states labelled")
    if not keep["box"]:
        raise ValueError("no state had a reachable viewpoint of the target: nothing to label")
    return {key: np.stack(v) if key in ("image", "box", "traj") else np.asarray(v) for key, v in keep.items()}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="oavat planner replay", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="run episodes and store their plan states")
    r.add_argument("--tracker", default="oavat")
    r.add_argument("--maps", required=True, help="comma-separated map names")
    r.add_argument("--episodes", type=int, default=10)
    r.add_argument("--seed", type=int, default=2000)
    r.add_argument("--max-steps", type=int, default=500)
    r.add_argument("--out", required=True, help="folder: one STATES-MAP.npz per map")
    s = sub.add_parser("score", help="re-plan stored states with each planner variant")
    s.add_argument("states", nargs="+", help=".npz files or folders of them")
    s.add_argument("--variants", default=",".join(VARIANTS))
    s.add_argument("--weights", default=None, help="folder with planner.pt, planner-nobox.pt, freespace.pt "
                                                   "(default: the shipped ones)")
    s.add_argument("--box-scale", type=float, default=1.0,
                   help="the full* variants plan on the box with its width and height times this "
                        "(PipelineConfig.plan_box_scale; default 1)")
    s.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    lb = sub.add_parser("label", help="expert paths for stored states: training samples for train --extra")
    lb.add_argument("states", nargs="+", help=".npz files or folders of them")
    lb.add_argument("--out", required=True, help="output .npz (image, box, traj, seed, map_file)")
    lb.add_argument("--future-s", type=float, default=1.0, choices=[s / 10 for s in FUTURE_STEPS],
                    help="the expert goes to a viewpoint of where the target is this long after the plan tick")
    return ap


def _state_files(paths: Sequence[str], command: str) -> list[Path] | None:
    """.npz files named or inside the folders named; None (after saying why) when there are none."""
    missing = [s for s in paths if not Path(s).exists()]
    if missing:
        print(f"oavat planner replay {command}: not found: {', '.join(missing)}", file=sys.stderr)
        return None
    files = [p for s in paths for p in (sorted(Path(s).glob("*.npz")) if Path(s).is_dir() else [Path(s)])]
    if not files:
        print(f"oavat planner replay {command}: no .npz state files given", file=sys.stderr)
        return None
    return files


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if args.cmd == "record":
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for m in args.maps.split(","):
            states = record_map(args.tracker, m, args.episodes, args.seed, args.max_steps,
                                progress=lambda s: print(s, file=sys.stderr, flush=True))
            if states is None:
                print(f"replay record: {m}: no plan tick in {args.episodes} episodes", file=sys.stderr)
                continue
            np.savez_compressed(out / f"states-{m}.npz", **states)
            print(f"replay record: {len(states['box'])} states -> {out / f'states-{m}.npz'}")
        return 0
    files = _state_files(args.states, args.cmd)
    if files is None:
        return 2
    if args.cmd == "label":
        try:
            out = label(files, FUTURE_STEPS.index(round(args.future_s * 10)),
                        progress=lambda s: print(s, file=sys.stderr, flush=True))
        except ValueError as exc:
            print(f"oavat planner replay label: {exc}", file=sys.stderr)
            return 2
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.out, **out)
        print(f"replay label: {len(out['box'])} samples -> {args.out}")
        return 0
    try:
        res = score(files, [v for v in args.variants.split(",") if v], args.weights, box_scale=args.box_scale)
    except ValueError as exc:
        print(f"oavat planner replay score: {exc}", file=sys.stderr)
        return 2
    stream = sys.stderr if args.json else sys.stdout
    print(f"{res['states']} plan states; line of sight from the end point to the target "
          f"{', '.join(f'+{t:.0f} s' for t in res['future_s'])}", file=stream)
    for name in [v for v in args.variants.split(",") if v]:
        r = res[name]
        print(f"{name:13s} LOS {' '.join(f'{x:.3f}' for x in r['los_at_end'])}  collision {r['collision_rate']:.3f}  "
              f"length {r['length_m']:.2f} m", file=stream)
    print(f"expert (to a viewpoint of the target 1 s on): reachable {res['expert']['reachable']:.3f}, "
          f"length {res['expert']['length_m']:.2f} m", file=stream)
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
