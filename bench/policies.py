"""The policies `oavat bench track` flies (see `bench.trackers` for their names): the OA-VAT
pipeline with its ablation switches (`PipelinePolicy`), the category-level baseline (`FanPolicy`), a policy
that does nothing (`IdlePolicy`), and what they share (`Unavailable`, `planner_checkpoint`).

Each policy: ``reset(world, obs, info)``, then ``act(obs, info) -> action (4,)``; blocking, one
pipeline step per call. The pipelines read ``info["flown"]`` (the drone's measured motion) and,
only for ``true_box``, the ground truth.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Optional, Protocol

import numpy as np

if TYPE_CHECKING:
    from algorithms.planning.planner import GuidanceConfig

REPO = Path(__file__).resolve().parents[1]
PLANNER_WEIGHTS = REPO / "algorithms" / "planning" / "weights"


class Unavailable(RuntimeError):
    """The configuration cannot run here yet; the message says what is missing."""


class TrackerPolicy(Protocol):
    def reset(self, world: Any, obs: Any, info: dict) -> None: ...

    def act(self, obs: Any, info: dict) -> np.ndarray: ...


class IdlePolicy:
    def reset(self, world, obs, info) -> None:
        pass

    def act(self, obs, info) -> np.ndarray:
        return np.zeros(4)


class FanPolicy:
    def reset(self, world, obs, info) -> None:
        from algorithms.perception.segmenter import LabelImageSegmenter
        from algorithms.fan import FanPipeline
        self.pipe = FanPipeline(LabelImageSegmenter())

    def act(self, obs, info) -> np.ndarray:
        self.last = self.pipe.step(obs.rgb, obs.stamp, aux=obs.labels)
        return self.last.action


def planner_checkpoint(variant: str) -> Path:
    """Shipped checkpoint of a planner variant ("full", "nobox", "world", "world-nobox" or
    "freespace", the critic); Unavailable if absent."""
    path = PLANNER_WEIGHTS / {"full": "planner.pt", "freespace": "freespace.pt"}.get(variant, f"planner-{variant}.pt")
    if not path.is_file():
        raise Unavailable(f"planner checkpoint {path.relative_to(REPO)} is not shipped yet "
                          f"(train it with `oavat planner train`, see README)")
    return path


class PipelinePolicy:
    """The pipeline with ablation switches; `planner` is None (PID only) or a checkpoint variant."""

    def __init__(self, augment: bool = True, ema: str = "ema", kalman: str = "confidence",
                 planner: Optional[str] = "full", critic: bool = True, true_box: bool = False,
                 true_box_scale: float = 1.0,
                 distractors: bool = True,
                 measured_motion: bool = True, scan_pursuit: bool = True, direct_when_clear: bool = False,
                 guidance: Optional["GuidanceConfig"] = None, close_look: bool = False,
                 trail: bool = False, wide_box_range: str = "height", peek: bool = True,
                 descriptor: Optional[dict] = None, overrides: Optional[dict] = None,
                 schedule: Optional[tuple[int, int]] = None, sight_select: bool = True) -> None:
        self.descriptor = descriptor   # HSVStripeConfig fields (None: the default descriptor)
        self.overrides = overrides or {}   # top-level PipelineConfig fields set over the calibrated default
        self.wide_box_range = wide_box_range   # what a too-wide box's restored height is trusted for
        self.close_look = close_look   # back off from a close, half-matching person while lost
        self.trail = trail   # keep to the target's own path (algorithms/control/trail.py)
        self.peek = peek     # hidden, slide away from the side it walked behind (algorithms/control/peek.py)
        self.measured_motion = measured_motion   # dead reckoning from info["flown"], not the commands
        self.augment, self.ema, self.kalman, self.planner_variant = augment, ema, kalman, planner
        self.distractors = distractors   # the distractor memory (algorithms/perception/distractors.py)
        self.true_box = true_box and planner is not None
        self.true_box_scale = true_box_scale   # the true box's width and height times this (true_box)
        self._planner_factory: Optional[Callable[[], Any]] = None
        if planner is not None:
            ckpt = planner_checkpoint(planner)
            crit = planner_checkpoint("freespace") if critic else None
            from algorithms.planning.recovery import PlanSchedule, RecoveryController
            # schedule: (replan_every frames, max_plans) of the receding horizon (None: PlanSchedule's)
            self._planner_factory = lambda dt: RecoveryController.from_checkpoint(
                ckpt, dt=dt, critic=crit, scan_pursuit=scan_pursuit, direct_when_clear=direct_when_clear,
                guidance=guidance, schedule=None if schedule is None else PlanSchedule(*schedule),
                sight_select=sight_select)

    def reset(self, world, obs, info) -> None:
        from algorithms.perception.descriptor import HSVStripeConfig, HSVStripeDescriptor
        from algorithms.perception.prototype import build_prototype
        from algorithms.perception.segmenter import GivenTarget, LabelImageSegmenter
        from algorithms.planning.camera import PinholeCamera
        from algorithms.pipeline import OAVATPipeline
        from algorithms.pipeline_config import PipelineConfig, calibrated_config
        from algorithms.types import Candidate, box_from_mask
        from service.sim_drone import reference_with_mask

        rgb, mask = reference_with_mask(world)
        desc = HSVStripeDescriptor(None if self.descriptor is None else HSVStripeConfig(**self.descriptor))
        proto = build_prototype(rgb, GivenTarget(Candidate(box_from_mask(mask), mask)), desc, augment=self.augment)
        base = calibrated_config(PipelineConfig(), desc.name)
        c = world.config   # the simulated camera turns with our yaw: compensate the Kalman box for it
        hfov = math.degrees(PinholeCamera(c.image_width, c.image_height, c.fov_diag_deg).hfov_rad)
        cfg = dataclasses.replace(base, augment=self.augment, camera_hfov_deg=hfov,
                                  ema=dataclasses.replace(base.ema, mode=self.ema),
                                  kalman=dataclasses.replace(base.kalman, mode=self.kalman),
                                  distractors=dataclasses.replace(base.distractors, enabled=self.distractors),
                                  close_look=dataclasses.replace(base.close_look, enabled=self.close_look),
                                  trail=dataclasses.replace(base.trail, enabled=self.trail),
                                  peek=dataclasses.replace(base.peek, enabled=self.peek),
                                  wide_box_range=self.wide_box_range)
        cfg = dataclasses.replace(cfg, **self.overrides)
        self.hook = self._planner_factory(world.config.dt) if self._planner_factory else None
        planner = TrueBoxHook(self.hook) if self.true_box else self.hook
        self.pipe = OAVATPipeline(cfg, proto, LabelImageSegmenter(), desc, planner=planner)

    def act(self, obs, info) -> np.ndarray:
        if self.true_box:
            from algorithms.types import normalize_box, scale_box_size
            b = info.get("amodal_box")
            h, w = obs.rgb.shape[:2]
            # true_box_scale: as PipelineConfig.plan_box_scale does to the pipeline's own plan box
            self.pipe.planner.truth = None if b is None else scale_box_size(normalize_box(b, w, h),
                                                                             self.true_box_scale)
        # the vehicle's velocity telemetry (None: the pipeline assumes its previous command was flown)
        flown = np.asarray(info["flown"], dtype=np.float64) if self.measured_motion else None
        self.last = self.pipe.step(obs.rgb, obs.stamp, aux=obs.labels, executed_action=flown)   # for --trace
        return self.last.action


def default_guidance():
    from algorithms.planning.planner import GuidanceConfig
    return GuidanceConfig(step_m2=0.15, iterations=2)


class TrueBoxHook:
    """The recovery hook with its box condition replaced by ``truth`` (the ground-truth amodal box,
    normalised; None: the pipeline's plan box). The faced point keeps the pipeline's prediction."""

    accepts_dt = accepts_plan_box = accepts_executed_action = True

    def __init__(self, hook: Any) -> None:
        self.hook, self.truth = hook, None

    def reset(self) -> None:
        self.hook.reset()

    def pursuit_look_rad(self) -> float:
        """The wrapped hook's scan angle for the pipeline's direct pursuit (as the hook itself)."""
        return float(self.hook.pursuit_look_rad())

    def __call__(self, image: np.ndarray, box_norm: np.ndarray, dt: Optional[float] = None,
                 plan_box: Optional[np.ndarray] = None,
                 executed_action: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
        return self.hook(image, box_norm, dt=dt, plan_box=plan_box if self.truth is None else self.truth,
                         executed_action=executed_action)
