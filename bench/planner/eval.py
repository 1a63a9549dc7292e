"""Evaluate planners on held-out samples of a collected data set.

Per method (full diffusion model, no-box ablation, straight-line baseline, and the expert itself as
a reference), over the samples of one split (default "test"; "all": every sample, for a data set
collected apart as a whole held-out set, e.g. with another ``--seed``), overall and by occlusion
structure, tracker distance and look (``by_look``: default vs randomized textures and lighting;
the shipped Planning-20k's val and test splits hold default-look samples only, its split rule
being "mod20", see ``bench.planner.dataset``):

- ``ade`` / ``fde``: mean / final waypoint distance (m) to the expert A* trajectory (same T_p
  arc-length parametrisation);
- ``collision_rate``: fraction of paths (start + waypoints, as straight segments) that touch the
  occupancy grid inflated by the drone radius (outside the room counts as occupied);
- ``los_at_end``: fraction whose end point has a line of sight to the target on the raw grid and
  is within ``rho_max`` (7.5 m, the sim's visibility range);
- ``visible_at_end``: ``los_at_end`` and the true target inside the horizontal FOV when the drone,
  at the end point, faces where the box said the target was (the box back-projected at plan time,
  the same for every method, since a path carries no heading);
- ``visible_at_end_render`` (with ``--render``): the scene is re-rendered (default look) from the end
  point with that heading; visible when >= 20 % of the target's unoccluded pixels and >= 4 pixels
  show (the simulator's visibility thresholds).

``latency_ms`` is the median wall time of ``DiffusionPlanner.plan`` (one image, the stored number of
DDIM steps) with ``--threads`` torch threads. ``--json`` prints one JSON object on the last line.
CLI: ``python -m bench.planner.eval --data DIR --full CKPT --nobox CKPT [--plots DIR] [--json]``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path as FsPath
from typing import Any, Sequence

import numpy as np

from algorithms.planning.camera import PinholeCamera
from algorithms.planning.geometry import body_to_world
from algorithms.planning.planner import DiffusionPlanner, GuidanceConfig, StraightLineConfig, StraightLinePlanner
from bench.planner.dataset import load_arrays, read_manifest
from bench.planner.expert import ExpertConfig, segments_free
from bench.planner.scene import SceneConfig, layout_from_arrays, render_layout
from sim.occupancy import OccupancyGrid

EVAL_FIELDS = ("image", "box", "traj", "grid", "grid_origin", "tracker_pose", "target_xy", "structure", "index",
               "room", "obstacles", "person", "near", "textured")
RENDER_MIN_FRACTION = 0.2
RENDER_MIN_PIXELS = 4


def end_pose(pred_body: np.ndarray, tracker_pose: np.ndarray, predicted_target_body: np.ndarray) -> np.ndarray:
    """World (x, y, yaw) at the path's end, facing where the box put the target."""
    pose = np.asarray(tracker_pose, dtype=np.float64)
    end = body_to_world(np.asarray(pred_body, float)[-1:], pose)[0]
    aim = body_to_world(np.asarray(predicted_target_body, float)[None], pose)[0] - end
    yaw = math.atan2(aim[1], aim[0]) if np.linalg.norm(aim) > 1e-6 else float(pose[2])
    return np.array([end[0], end[1], yaw])


def rendered_visible(sample: dict[str, np.ndarray], pose: np.ndarray, structures: Sequence[str], resolution: float,
                     scene_cfg: SceneConfig) -> bool:
    """Re-render the sample's scene from ``pose`` (default look) and apply the visibility thresholds."""
    layout = layout_from_arrays(sample["room"], sample["obstacles"], sample["person"], sample["tracker_pose"],
                                sample["target_xy"], structures[int(sample["structure"])], resolution)
    obs = render_layout(layout, scene_cfg, False, np.random.default_rng(0), pose=tuple(float(v) for v in pose))
    return obs.visible_fraction >= RENDER_MIN_FRACTION and obs.visible_px >= RENDER_MIN_PIXELS


def path_metrics(pred_body: np.ndarray, sample: dict[str, np.ndarray], resolution: float, drone_radius_m: float,
                 hfov_rad: float, predicted_target_body: np.ndarray, rho_max: float = 7.5) -> dict[str, float]:
    """Metrics of one (T, 2) body-frame path against one data set sample (dict of single rows).

    predicted_target_body: (2,) where the box puts the target (body frame at plan time, m); the end
    heading faces it.
    """
    expert = sample["traj"].astype(np.float64)
    err = np.linalg.norm(pred_body - expert, axis=1)
    pose = sample["tracker_pose"].astype(np.float64)
    world = body_to_world(np.vstack([np.zeros((1, 2)), pred_body]), pose)
    raw = OccupancyGrid(np.asarray(sample["grid"], dtype=bool), resolution, tuple(float(v) for v in sample["grid_origin"]))
    inflated = raw.inflate(drone_radius_m)
    collide = not bool(np.all(segments_free(inflated.occupied, inflated, world[:-1], world[1:])))
    target = sample["target_xy"].astype(np.float64)
    end = world[-1]
    los = bool(segments_free(raw.occupied, raw, end[None], target)[0]) and float(np.linalg.norm(target - end)) <= rho_max
    heading = end_pose(pred_body, pose, predicted_target_body)[2]
    bearing = math.atan2(target[1] - end[1], target[0] - end[0]) - heading
    bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
    return {"ade": float(err.mean()), "fde": float(err[-1]), "collision": float(collide), "los_at_end": float(los),
            "visible_at_end": float(los and abs(bearing) <= hfov_rad / 2)}


def summarize(rows: list[dict[str, float]]) -> dict[str, float]:
    if not rows:
        return {}
    m = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    out = {"ade": m["ade"], "fde": m["fde"], "collision_rate": m["collision"], "visible_at_end": m["visible_at_end"],
           "los_at_end": m["los_at_end"]}
    if "visible_render" in m:
        out["visible_at_end_render"] = m["visible_render"]
    return out


def diffusion_paths(planner: DiffusionPlanner, images: np.ndarray, boxes: np.ndarray, seed: int, batch: int = 128) -> np.ndarray:
    """(N, T, 2) body-frame paths, batched DDIM sampling (same maths as ``plan``), seeded."""
    import torch

    out = []
    gen = torch.Generator().manual_seed(seed)
    model = planner.model
    batch = max(1, batch // planner.samples)
    for s in range(0, len(images), batch):
        img = torch.from_numpy(np.ascontiguousarray(images[s:s + batch]))
        box = torch.from_numpy(boxes[s:s + batch].astype(np.float32)) if model.config.use_box else None
        out.append(planner.sample_paths(img, box, gen))
    return np.concatenate(out) if out else np.zeros((0, model.config.horizon, 2))


def measure_latency(planner: DiffusionPlanner, image: np.ndarray, box: np.ndarray, n: int = 30) -> tuple[float, float]:
    """(median, p95) ms of ``planner.plan`` on one input after 3 warm-up calls."""
    for _ in range(3):
        planner.plan(image, box, seed=0)
    ts = []
    for i in range(n):
        t0 = time.perf_counter()
        planner.plan(image, box, seed=i)
        ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts)), float(np.percentile(ts, 95))


def _check_fits(planner: DiffusionPlanner, checkpoint: str, arr: dict[str, np.ndarray], data: str) -> None:
    """ValueError naming both when the checkpoint's horizon or image size is not the data set's."""
    cfg = planner.model.config
    horizon, (h, w) = arr["traj"].shape[1], arr["image"].shape[1:3]
    if cfg.horizon != horizon or (cfg.image_width, cfg.image_height) != (w, h):
        raise ValueError(f"checkpoint {checkpoint!r} plans {cfg.horizon} waypoints on {cfg.image_width}x"
                         f"{cfg.image_height} images, the data set {data!r} has {horizon} on {w}x{h}")


def evaluate(data: str, full_ckpt: str | None, nobox_ckpt: str | None, split: str = "test", limit: int | None = None,
             ddim_steps: int | None = None, seed: int = 0, threads: int = 1, plots: str | None = None,
             n_plots: int = 8, render: bool = False, samples: int = 1, critic: str | None = None,
             sight_select: bool = True, guidance: "GuidanceConfig | None" = None) -> dict[str, Any]:
    """Run the evaluation; returns the result dict (see module doc). ``critic``: free-space critic
    checkpoint used by both diffusion variants (needs ``samples`` > 1); ``sight_select``: the full
    model prefers the draws whose end the critic predicts to see the box's target
    (``DiffusionPlanner(sight_select=...)``); ``guidance``: both diffusion variants are guided off the
    critic's predicted obstacles while sampling (``DiffusionPlanner(guidance=...)``; needs ``critic``)."""
    import torch

    torch.set_num_threads(threads)
    man = read_manifest(data)
    res = float(man["grid"]["resolution"])
    expert_cfg = ExpertConfig(**{k: v for k, v in man["config"]["expert"].items()})
    sc = man["config"]["scene"]
    scene_cfg = SceneConfig(**sc)
    camera = PinholeCamera(sc["image_width"], sc["image_height"], sc["fov_diag_deg"], sc["camera_height_m"], sc["camera_pitch_deg"])
    arr = load_arrays(data, None if split == "all" else split, EVAL_FIELDS)
    if limit is not None:
        arr = {k: v[:limit] for k, v in arr.items()}
    n = len(arr["index"])
    if n == 0:
        raise ValueError(f"no samples in split {split!r} of {data!r}")
    preds: dict[str, np.ndarray] = {"expert": arr["traj"].astype(np.float64)}
    straight = StraightLinePlanner(StraightLineConfig(horizon=arr["traj"].shape[1], camera=camera))
    aims = np.stack([straight.predicted_target(arr["box"][i]) for i in range(n)])
    preds["straight"] = np.stack([straight.plan(None, arr["box"][i]).waypoints for i in range(n)])
    latency, steps_used = None, ddim_steps
    for name, ck in (("full", full_ckpt), ("nobox", nobox_ckpt)):
        if ck:
            pl = DiffusionPlanner.load(ck, num_steps=ddim_steps, samples=samples, critic=critic,
                                       sight_select=sight_select, guidance=guidance)
            _check_fits(pl, ck, arr, data)
            steps_used = pl.num_steps   # the checkpoint's own when not given
            preds[name] = diffusion_paths(pl, arr["image"], arr["box"], seed)
            if name == "full":
                latency = measure_latency(pl, arr["image"][0], arr["box"][0])
    result: dict[str, Any] = {}
    for name in ("full", "nobox", "straight", "expert"):
        if name not in preds:
            result[name] = None
            continue
        rows = []
        for i in range(n):
            sample = {k: v[i] for k, v in arr.items()}
            row = path_metrics(preds[name][i], sample, res, expert_cfg.drone_radius_m, camera.hfov_rad, aims[i])
            if render:
                pose = end_pose(preds[name][i], sample["tracker_pose"], aims[i])
                row["visible_render"] = float(rendered_visible(sample, pose, man["structures"], res, scene_cfg))
            rows.append(row)
        result[name] = summarize(rows)
        by = {}
        for s_id, s_name in enumerate(man["structures"]):
            sel = [r for r, s in zip(rows, arr["structure"]) if s == s_id]
            by[s_name] = summarize(sel)
        result[name]["by_structure"] = by
        # trackers at a follower's distance (CollectConfig.near_fraction) and the rest
        result[name]["by_distance"] = {k: summarize([r for r, nr in zip(rows, arr["near"]) if bool(nr) == want])
                                       for k, want in (("near", True), ("far", False))}
        result[name]["by_look"] = {k: summarize([r for r, tx in zip(rows, arr["textured"]) if bool(tx) == want])
                                   for k, want in (("default", False), ("randomized", True))}
    result["latency_ms"] = None if latency is None else latency[0]
    result["info"] = {"n_samples": n, "split": split, "ddim_steps": steps_used, "threads": threads,
                      "samples": samples, "critic": critic, "sight_select": sight_select,
                      "guidance": None if guidance is None else dataclasses.asdict(guidance),
                      "latency_p95_ms": None if latency is None else latency[1],
                      "drone_radius_m": expert_cfg.drone_radius_m}
    if plots:
        from bench.planner.plots import save_path_figure
        FsPath(plots).mkdir(parents=True, exist_ok=True)
        panels = []
        for i in range(min(n_plots, n)):
            panels.append({"image": arr["image"][i], "box": arr["box"][i], "grid": arr["grid"][i],
                           "grid_origin": arr["grid_origin"][i], "resolution": res, "tracker_pose": arr["tracker_pose"][i],
                           "target_xy": arr["target_xy"][i], "paths": {k: v[i] for k, v in preds.items()},
                           "title": f"#{int(arr['index'][i])} {man['structures'][int(arr['structure'][i])]}"})
        save_path_figure(FsPath(plots) / "paths.png", panels)
    return result


def parse_guidance(text: str) -> GuidanceConfig:
    """``--guidance``: '0.15' or '0.15x2' -> GuidanceConfig (``GuidanceConfig.parse``)."""
    try:
        return GuidanceConfig.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"--{e}")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="oavat planner eval", description="Evaluate planners on held-out samples.")
    ap.add_argument("--data", required=True)
    ap.add_argument("--full", default=None, help="checkpoint of the full (box-conditioned) model")
    ap.add_argument("--nobox", default=None, help="checkpoint of the no-box ablation")
    ap.add_argument("--split", default="test", choices=("train", "val", "test", "all"),
                    help="samples to evaluate (default test; all: the whole data set, for one collected apart)")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--ddim-steps", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--plots", default=None, help="folder for paths.png")
    ap.add_argument("--render", action="store_true", help="also re-render the scene from each end point (slower)")
    ap.add_argument("--samples", type=int, default=1, help="draws per plan; the medoid is kept (1: a single draw)")
    ap.add_argument("--critic", default=None,
                    help="free-space critic checkpoint (both diffusion variants keep the medoid of the draws it "
                         "predicts clear; needs --samples > 1)")
    ap.add_argument("--no-sight-select", dest="sight_select", action="store_false",
                    help="with --critic: the full model keeps the medoid of all cleared draws, not only of those "
                         "whose end the critic predicts to see the box's target")
    ap.add_argument("--guidance", default=None, type=parse_guidance, metavar="STEP[xITERATIONS]",
                    help="with --critic: guide both diffusion variants off the critic's predicted obstacles while "
                         "sampling, STEP m per unit of occupancy gradient per DDIM step, ITERATIONS times (e.g. 0.05x1)")
    ap.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        res = evaluate(args.data, args.full, args.nobox, args.split, args.limit, args.ddim_steps, args.seed,
                       args.threads, args.plots, render=args.render, samples=args.samples, critic=args.critic,
                       sight_select=args.sight_select, guidance=args.guidance)
    except (ValueError, OSError) as exc:  # DatasetError, CheckpointError, a missing file or folder
        print(f"oavat planner eval: error: {exc}", file=sys.stderr)
        return 2
    for name in ("full", "nobox", "straight", "expert"):
        r = res[name]
        if r is None:
            print(f"{name:9s} (no checkpoint given)", file=sys.stderr if args.json else sys.stdout)
            continue
        print(f"{name:9s} ADE {r['ade']:.3f} m  FDE {r['fde']:.3f} m  collision {r['collision_rate']:.3f}  "
              f"visible@end {r['visible_at_end']:.3f}  LOS@end {r['los_at_end']:.3f}"
              + (f"  visible@end(render) {r['visible_at_end_render']:.3f}" if "visible_at_end_render" in r else ""),
              file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
