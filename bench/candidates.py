"""`oavat bench candidates`: what re-detection saw, step by step, in one lock-step episode.

    oavat bench candidates --map parking_lot --seed 6005 --from 150 --to 176
    oavat bench candidates --map urban_city --seed 4006 --from 280 --to 290 --json

Replays episode ``--seed`` of ``--map`` exactly as `oavat bench track` runs it (same tracker, same
steps) and, for the steps ``--from`` .. ``--to``, lists every candidate the segmenter found in the
frame the pipeline just processed: its box, which image edges cut it, its aspect, its IoU with the
target's ground-truth amodal box (which one is the target), its prototype similarity on its own
box and after the amodal extension (and whether it was extended), whether the reach gate lets it
be the target and whether the distractor memory vetoes it; per step also the phase, the target's
range / bearing / visible fraction and the learnt aspect. This is the tool that found session 13's
aspect drift; read it next to the episode's `--trace` CSV. The gates are evaluated with the
pipeline's state after that step (its filter and memory have seen the frame). `--json` prints
`{"tracker", "map", "seed", "steps": [{"step", "phase", "rho_m", "theta_deg", "visible_fraction",
"aspect", "candidates": [{"box", "cut", "aspect", "iou_gt", "similarity", "similarity_amodal",
"extended", "reachable", "known_distractor"}]}]}` last. Blocking; one process, seconds to a minute.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Optional

import numpy as np

from bench import track
from bench.trackers import require_pipeline_tracker


def _cut_edges(box: np.ndarray, width: int, height: int) -> str:
    """Which image edges (T, B, L, R) a [cx, cy, w, h] px box touches (1 px)."""
    x1, y1, x2, y2 = box[0] - box[2] / 2, box[1] - box[3] / 2, box[0] + box[2] / 2, box[1] + box[3] / 2
    return "".join(e for e, hit in (("T", y1 <= 1), ("B", y2 >= height - 1), ("L", x1 <= 1), ("R", x2 >= width - 1))
                   if hit)


def describe_step(policy: Any, info: dict, obs: Any) -> dict:
    """One step's record (see the module doc) from a pipeline policy (`bench.trackers`), the
    ground truth ``info`` and the observation ``obs`` it just processed. Pure: the pipeline's
    state is read, never changed (the descriptor runs again on the frame)."""
    from algorithms.perception.stage import Detections, whole_views
    from algorithms.types import iou_matrix

    pipe, res = policy.pipe, policy.last
    h, w = obs.rgb.shape[:2]
    gt = info.get("amodal_box")
    row: dict = {"step": int(info["step"]), "phase": res.phase.value, "rho_m": round(float(info["rho"]), 3),
                 "theta_deg": round(math.degrees(float(info["theta"])), 1),
                 "visible_fraction": round(float(info["visible_fraction"]), 3), "aspect": round(pipe.aspect, 3),
                 "candidates": []}
    cands = pipe.detection.segmenter.segment(obs.rgb, obs.labels)
    if not cands:
        return row
    det = Detections(cands, pipe.detection.descriptor.describe(obs.rgb, cands))
    amodal, extended = pipe._amodal_features(obs.rgb, det)
    # as re-detection asks it: only whole views (inside the image, plausible aspect, not extended)
    whole = whole_views(det.boxes, (w, h), pipe.aspect, pipe.config.distractors.aspect_tolerance) & ~extended
    known = pipe.detection.known_distractors(amodal, whole)
    ground = pipe.ground
    for j, c in enumerate(cands):
        b = np.asarray(c.box, dtype=np.float64)
        row["candidates"].append({
            "box": [round(float(v), 1) for v in b],
            "cut": _cut_edges(b, w, h),
            "aspect": round(float(b[2] / b[3]), 3),
            "iou_gt": None if gt is None else round(float(iou_matrix(b, np.asarray(gt, dtype=np.float64))[0, 0]), 3),
            "similarity": round(float(pipe.detection.similarity(det.features[j])), 3),
            "similarity_amodal": round(float(pipe.detection.similarity(amodal.features[j])), 3),
            "extended": bool(extended[j]),
            "reachable": None if ground is None or not ground.initialized else bool(pipe._reachable(ground, b)),
            "known_distractor": bool(known[j]) if len(known) else False,
        })
    return row


def replay(tracker: str, map_name: str, seed: int, first: int, last: int, max_steps: int = 500) -> list[dict]:
    """Records of steps ``first`` .. ``last`` of episode ``seed`` (blocking; runs the episode up
    to its end or ``max_steps``)."""
    rows: list[dict] = []

    def record(policy, info: dict, obs) -> None:
        if first <= int(info["step"]) <= last:
            rows.append(describe_step(policy, info, obs))

    track.run_episode(tracker, map_name, 0, seed, min(max_steps, last + 1), on_step=record)
    return rows


def _print_text(rows: list[dict]) -> None:
    for r in rows:
        print(f"step {r['step']} {r['phase']}: target at {r['rho_m']:.2f} m, {r['theta_deg']:+.0f} deg, "
              f"visible {r['visible_fraction']:.2f}; learnt aspect {r['aspect']:.2f}")
        for j, c in enumerate(r["candidates"]):
            iou = "  -  " if c["iou_gt"] is None else f"{c['iou_gt']:.2f}"
            print(f"  {j}: box {c['box']} cut {c['cut'] or '-':4s} w/h {c['aspect']:.2f} IoU(target) {iou} "
                  f"sim {c['similarity']:.3f} amodal {c['similarity_amodal']:.3f}{' (extended)' if c['extended'] else ''} "
                  f"reachable {c['reachable']} known {c['known_distractor']}")


def main(argv: Optional[list[str]] = None) -> int:
    from sim.maps import MAP_NAMES

    p = argparse.ArgumentParser(prog="oavat bench candidates", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tracker", default="oavat")
    p.add_argument("--map", required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--from", dest="first", type=int, required=True, help="first step to list")
    p.add_argument("--to", dest="last", type=int, required=True, help="last step to list")
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.map not in MAP_NAMES:
        p.error(f"unknown map {args.map!r}; known: {', '.join(MAP_NAMES)}")
    if not 0 <= args.first <= args.last:
        p.error("need 0 <= --from <= --to")
    if not require_pipeline_tracker(p, args.tracker):
        return 2
    rows = replay(args.tracker, args.map, args.seed, args.first, args.last, args.max_steps)
    if not rows:
        print(f"the episode ended before step {args.first}", file=sys.stderr)
    _print_text(rows)
    if args.json:
        print(json.dumps({"tracker": args.tracker, "map": args.map, "seed": args.seed, "steps": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
