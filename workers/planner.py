"""Diffusion-planner worker: `python -m workers.planner`.

Entered when the tracking worker reports the PLAN phase: plans a recovery path from the frame of
that state and the box it carries to plan on (between the last sighting and the prediction;
the predicted box when it sends none), normalised, DDIM with few steps; re-plans every
`replan_every` lost frames (receding horizon) up to `max_plans` per loss (with `--direct`, a
plan tick whose straight line to the target the free-space critic predicts clear publishes
status "direct" instead: nothing to plan around, the service pursues the predicted box; off by
default since session 16), then publishes a
"gave_up" path (the service hovers and reports why). The moment the phase leaves PLAN it
publishes "abandoned". Planning blocks only this process; the service keeps commanding from
the latest path or hovers.
"""
from __future__ import annotations

import argparse
import logging
import time
from collections import OrderedDict
from pathlib import Path as FsPath
from typing import Any, Optional

import numpy as np

from algorithms.planning.planner import DiffusionPlanner, GuidanceConfig, StraightLinePlanner
from algorithms.planning.recovery import PlanSchedule, direct_line_clear, target_ground_point
from algorithms.types import normalize_box
from protocol import FrameDecoder, Keys, MessageDecoder, PlannedPath, TrackState
from workers.runtime import FrameNumbering, Input, Output, worker_main

log = logging.getLogger(__name__)

WEIGHTS = FsPath(__file__).resolve().parents[1] / "algorithms" / "planning" / "weights"
DEFAULT_CHECKPOINT = WEIGHTS / "planner.pt"
DEFAULT_CRITIC = WEIGHTS / "freespace.pt"


def load_planner(checkpoint: str, steps: Optional[int] = None, threads: Optional[int] = 1, samples: int = 5,
                 critic: str = "", guidance: str = ""):
    """The diffusion planner from `checkpoint` ("" = the shipped one); "straight" = baseline.
    `critic`: free-space critic checkpoint ("" = the shipped one, "none" = plain medoid).
    `guidance`: "" (off, the default) or STEP[xITERATIONS], the draws guided off the critic's
    predicted obstacles while sampling (`GuidanceConfig.parse`; needs the critic).

    `threads`: torch intra-op threads. One is the default: on a loaded 2-core machine two threads
    made a 20 ms plan take up to ~0.4 s (p95), long enough to look like a stalled worker."""
    if checkpoint == "straight":
        return StraightLinePlanner()
    if threads:
        import torch
        torch.set_num_threads(threads)
    path = FsPath(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
    crit = None if critic == "none" or samples < 2 else (FsPath(critic) if critic else DEFAULT_CRITIC)
    planner = DiffusionPlanner.load(path, num_steps=steps, samples=samples, critic=crit,
                                    guidance=GuidanceConfig.parse(guidance) if guidance else None)
    planner.warm_up()  # the first plan in a loss should not pay for set-up
    return planner


class PlannerLogic:
    name = "planner"
    trigger = "track"

    def __init__(self, planner: Any, replan_every: int = 10, max_plans: int = 5, history: int = 32,
                 direct_when_clear: bool = False) -> None:
        self.planner = planner
        self.direct_when_clear = direct_when_clear
        self.schedule = PlanSchedule(replan_every, max_plans)
        self.frames: OrderedDict[int, np.ndarray] = OrderedDict()
        self.history = history
        self._plan_id = 0
        self._in_loss = False
        self._last_frame = -1
        self._seq = 0
        self._numbering = FrameNumbering()
        self._key = ""

    def bind(self, keys: Keys) -> "PlannerLogic":
        self._key = keys.plan_path
        return self

    def inputs(self, keys: Keys) -> dict[str, Input]:
        return {"frame": Input(keys.frame, FrameDecoder()),
                "track": Input(keys.track_state, MessageDecoder(TrackState))}

    def on_event(self, name: str, msg: Any, now: float) -> list[Output]:
        return []

    def _msg(self, status: str, reason: str, frame_seq: int, now: float, waypoints=(), latency_ms=0.0,
             look_at=None) -> Output:
        self._seq += 1
        look = None if look_at is None else (float(look_at[0]), float(look_at[1]))
        return (self._key, PlannedPath(plan_id=self._plan_id, waypoints=[(float(x), float(y)) for x, y in waypoints],
                                       look_at=look, status=status, reason=reason, latency_ms=latency_ms,
                                       seq=self._seq, stamp=now, frame_seq=frame_seq))

    def step(self, trigger: Any, latest: dict[str, Any], now: float) -> list[Output]:
        frame = latest.get("frame")
        if frame is not None:
            header, pixels = frame
            if self._numbering.restarted(header.frame_seq):  # the service restarted: new frame numbers
                self.frames.clear()
                self._last_frame, self._in_loss = -1, False
                self.schedule.reset()
            self.frames[header.frame_seq] = pixels
            while len(self.frames) > self.history:
                self.frames.popitem(last=False)
        st: TrackState = trigger
        if st.phase != "plan":
            if self._in_loss:
                reason = "target re-acquired" if st.phase == "track" else f"phase {st.phase}"
                self._in_loss = False
                self.schedule.reset()
                return [self._msg("abandoned", reason, st.frame_seq, now)]
            return []
        if st.frame_seq <= self._last_frame:
            return []
        pixels = self.frames.get(st.frame_seq)
        if pixels is None or st.box is None:
            return []  # its frame has not arrived yet (or no prediction): the next state will do
        self._last_frame = st.frame_seq
        self._in_loss = True
        decision = self.schedule.tick()
        if decision == "give_up":
            return [self._msg("gave_up", f"gave up after {self.schedule.max_plans} plans", st.frame_seq, now)]
        if decision != "plan":
            return []
        h, w = pixels.shape[:2]
        box_norm = normalize_box(st.box, w, h)
        t0 = time.perf_counter()
        if self.direct_when_clear and direct_line_clear(self.planner, pixels, box_norm):
            self._plan_id += 1
            return [self._msg("direct", f"line to the target predicted clear ({self.schedule.plans}/"
                              f"{self.schedule.max_plans})", st.frame_seq, now,
                              latency_ms=(time.perf_counter() - t0) * 1e3, look_at=target_ground_point(box_norm))]
        # conditioned on the box between the last sighting and the prediction when the tracking
        # worker sends one (PipelineConfig.plan_box_lead); the faced point stays the prediction
        plan_on = box_norm if st.plan_box is None else normalize_box(st.plan_box, w, h)
        path = self.planner.plan(pixels, plan_on, seed=self._plan_id)
        latency = (time.perf_counter() - t0) * 1e3
        self._plan_id += 1
        return [self._msg("active", f"plan {self.schedule.plans}/{self.schedule.max_plans}", st.frame_seq, now,
                          path.waypoints, latency, look_at=target_ground_point(box_norm))]


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", default="", help="planner checkpoint ('' = shipped; 'straight' = baseline)")
    p.add_argument("--ddim-steps", type=int, default=None)
    p.add_argument("--replan-every", type=int, default=10)
    p.add_argument("--max-plans", type=int, default=5)
    p.add_argument("--threads", type=int, default=1, help="torch threads for inference")
    p.add_argument("--samples", type=int, default=5, help="draws per plan, medoid kept (5 with the critic: ~80 ms on the 2-core CI machine)")
    p.add_argument("--critic", default="", help="free-space critic checkpoint ('' = shipped; 'none' = off)")
    p.add_argument("--direct", action="store_true",
                   help="a plan tick whose straight line to the target the critic predicts clear publishes "
                        "status 'direct' (the service pursues the predicted box) instead of planning "
                        "(default: every plan tick plans; before session 16 --direct was the default)")
    p.add_argument("--guidance", default="", metavar="STEP[xITERATIONS]",
                   help="guide the draws off the critic's predicted obstacles while sampling, e.g. 0.15x2 "
                        "(default: off; offline it halves the full model's collisions, closed loop it changed "
                        "nothing: algorithms/README.md, twenty-second round)")


def _make(args: argparse.Namespace) -> PlannerLogic:
    planner = load_planner(args.checkpoint, args.ddim_steps, args.threads, args.samples, args.critic,
                           args.guidance)
    return PlannerLogic(planner, args.replan_every, args.max_plans,
                        direct_when_clear=args.direct).bind(Keys(args.vehicle))


def main(argv: Optional[list[str]] = None) -> int:
    return worker_main(_make, _args, argv)


if __name__ == "__main__":
    raise SystemExit(main())
