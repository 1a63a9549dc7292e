"""Named tracker configurations for `oavat bench track`, so every issue and note means the same.
The policies live in `bench.policies` (the pipeline and the baselines), `bench.oracles` (ground
truth) and `bench.diagnoses` (the pipeline with a part replaced by the truth).

    oracle           steers on ground truth (shows the metric is attainable; not a tracker)
    idle             does nothing (shows the metric is not trivial)
    fan              category-level detection + PID, Follow-Anything style (no instance identity)
    oavat            the full pipeline: augmented prototype, gated EMA, confidence-aware Kalman
                     (image box + world-frame coasting), the peek's slide while the target is
                     partly hidden (since session 38), diffusion planner (the medoid of the
                     draws its free-space critic predicts clear) on every plan tick; since
                     session 41 the planner was fine-tuned on noisy box conditions (planner.pt;
                     oavat-exact-box: the one before, planner-exact-box.pt)
    oavat-no-aug     prototype from the reference alone (no flips)
    oavat-no-ema     no online prototype enhancement
    oavat-avg-ema    running-average enhancement instead of EMA
    oavat-no-kf      no Kalman filter (neither the box filter nor the world-frame one)
    oavat-linear-kf  standard linear Kalman filters (constant R, no confidence term)
    oavat-pid        no planner: PID only (follows the predicted box when lost)
    oavat-nobox      planner trained without the box condition (same critic)
    oavat-no-critic  the full planner without the free-space critic (plain medoid of the draws,
                     so never direct pursuit: it always plans)
    oavat-world      the planner pair fine-tuned with hidden-target states the tracking world
                     renders in random arenas (`oavat planner world-states`; planner-world.pt,
                     session 30, from planner-exact-box.pt); oavat-world-nobox its no-box
                     ablation (planner-world-nobox.pt)
    oavat-plan-on-prediction  the planner conditioned on the world-frame prediction itself
                     (plan_box_lead 1.0, the paper's choice and session 6's default) rather than
                     on the point halfway back to the last sighting
    oavat-plan-box-unscaled  the planner conditioned on the plan box at its own size
                     (plan_box_scale 1, the default before session 36) rather than at half of it
                     (oavat-plan-box-half, the default's value)
    oavat-no-memory  without the distractor memory (look-alikes seen beside the target)
    oavat-commanded-motion  dead-reckons the drone's own motion from the commands it sent rather
                     than from the vehicle's velocity telemetry (`info["flown"]`; the default
                     before session 13, wrong whenever an obstacle stopped the drone)
    oavat-fixed-pursuit  oavat-direct whose look scan swings recovery paths only, not the direct
                     pursuit of the prediction (the default before session 14)
    oavat-direct     a plan tick whose straight line to the prediction the critic predicts clear
                     pursues the prediction instead of planning (the default before session 16);
                     oavat-nobox-direct the same for the no-box planner
    oavat-close-look  lost, backs off (heading unchanged) from a person come within ~2 m, cut by the
                     image's bottom edge, whom the prototype half matches (algorithms/control/
                     close_look.py; session 24: 156 vs 155 of 180 on the distractor maps, off by default)
    oavat-trail      TRACK / PREDICT add the lateral speed that keeps the drone on the target's own
                     path, follow distance behind it, instead of cutting the corners it turns
                     (algorithms/control/trail.py; off by default)
    oracle-trail     the oracle with the same trail following, on the ground-truth positions
    oavat-peek       TRACK / PREDICT: while the target is partly or wholly hidden, slide sideways
                     away from the side it walked behind (algorithms/control/peek.py; on by default
                     since session 38, so the same as oavat); oavat-no-peek the pipeline without it,
                     oavat-nobox-no-peek and oavat-pid-no-peek its no-box and PID-only ablations
    oracle-peek      the oracle with the same slide, on the ground truth's visibility and motion
    oavat-bearing    a too-wide box whose height restored from its width is more than 1.6 x off the
                     world-frame prediction's (a fragment, two people merged) corrects the filter's
                     bearing only, and the controller keeps the filter's range (PipelineConfig.
                     wide_box_range "bearing"; session 28: 156 vs 155 of 180, off by default)
    oavat-true-trail  diagnosis, not a tracker: the full pipeline whose TRACK / PREDICT lateral speed
                     is the trail's on the ground-truth positions (oracle-trail's), its other
                     commands its own: what a perfect trail estimate would give the pipeline
    oavat-true-box   diagnosis, not a tracker: the full pipeline whose planner is conditioned on
                     the ground-truth amodal box (when the target is in front of the camera),
                     what a perfect prediction would give the box condition
    oavat-hsv-ratio  the descriptor with the stripes' brightness ratios (HSVStripeConfig(ratio_bins=6),
                     hsv_stripes_v3; session 37: 141 vs 151 of 180, off by default)
    oavat-anchor-switch  TRACK re-acquires on whoever beats the tracked person's match to the
                     offline prototype by 0.1 and resets the live prototype to it (PipelineConfig.
                     anchor_switch_margin; session 37: 146 vs 151, off by default);
                     oavat-hsv-ratio-anchor both
    oavat-crossing-hold  no prototype enhancement for 1 s after the tracked person's box last
                     overlapped another person's (PipelineConfig.ema_hold_after_crossing_s;
                     session 37: 144 vs 151, off by default)
    oavat-guided     the planner's draws guided off the critic's predicted obstacles while they
                     are denoised (GuidanceConfig(0.15, 2)); oavat-nobox-guided the same for the
                     no-box planner

A configuration whose parts do not exist yet (e.g. no planner checkpoint) is refused with
`Unavailable`, never approximated. Each tracker is a policy: `reset(world, obs, info)`, then
`act(obs, info) -> action (4,)`. Only `oracle`, `oracle-trail`, `oracle-peek`, `oavat-true-trail` and
`oavat-true-box` read the ground truth in `info`; the pipelines read `info["flown"]`, the drone's own
measured motion (what a Tello's velocity telemetry gives), for their dead reckoning.
"""
from __future__ import annotations

from typing import Callable

from bench.diagnoses import PipelineGuidedWhen, PipelineMapSlide, PipelineTrueTrail
from bench.oracles import GroundTruthOracle, OraclePeek, OracleTrail
from bench.policies import (PLANNER_WEIGHTS, FanPolicy, IdlePolicy, PipelinePolicy, TrackerPolicy, Unavailable,
                            default_guidance, planner_checkpoint)

__all__ = ["TRACKERS", "TrackerPolicy", "Unavailable", "make_tracker", "planner_checkpoint", "PLANNER_WEIGHTS",
           "require_pipeline_tracker"]


def _plan_after(frames: int):
    """The state machine with PLAN after ``frames`` lost frames (the `*-plan-after-5` screens)."""
    from algorithms.tracking.state_machine import StateMachineConfig
    return StateMachineConfig(plan_after=frames)


TRACKERS: dict[str, tuple[str, Callable[[], TrackerPolicy]]] = {
    "oracle": ("steers on ground truth", GroundTruthOracle),
    "idle": ("does nothing", IdlePolicy),
    "fan": ("category-level detection + PID (Follow-Anything style)", FanPolicy),
    "oavat": ("full OA-VAT pipeline (planner.pt: fine-tuned on noisy box conditions since session 41)",
              lambda: PipelinePolicy()),
    "oavat-no-aug": ("prototype without flip augmentation", lambda: PipelinePolicy(augment=False)),
    "oavat-hsv-ratio": ("HSV stripes with the stripes' brightness ratios (hsv_stripes_v3)",
                        lambda: PipelinePolicy(descriptor={"ratio_bins": 6, "ratio_weight": 0.7})),
    "oavat-anchor-switch": ("re-acquire on whoever beats the tracked person's match to the offline prototype by 0.1",
                            lambda: PipelinePolicy(overrides={"anchor_switch_margin": 0.1})),
    "oavat-crossing-hold": ("no prototype enhancement for 1 s after the tracked person's box overlapped another's",
                            lambda: PipelinePolicy(overrides={"ema_hold_after_crossing_s": 1.0})),
    "oavat-hsv-ratio-anchor": ("oavat-hsv-ratio with the anchor switch",
                               lambda: PipelinePolicy(descriptor={"ratio_bins": 6, "ratio_weight": 0.7},
                                              overrides={"anchor_switch_margin": 0.1})),
    "oavat-no-ema": ("no online prototype enhancement", lambda: PipelinePolicy(ema="none")),
    "oavat-avg-ema": ("running-average enhancement", lambda: PipelinePolicy(ema="average")),
    "oavat-no-kf": ("no Kalman filter", lambda: PipelinePolicy(kalman="none")),
    "oavat-linear-kf": ("linear Kalman filter", lambda: PipelinePolicy(kalman="linear")),
    "oavat-pid": ("no planner (PID only)", lambda: PipelinePolicy(planner=None)),
    "oavat-nobox": ("planner without the box condition", lambda: PipelinePolicy(planner="nobox")),
    "oavat-no-critic": ("planner without the free-space critic", lambda: PipelinePolicy(critic=False)),
    "oavat-no-sight-select": ("the critic keeps the medoid of the clear draws, not only those whose end it "
                              "predicts to see the box's target (sight_select False)",
                              lambda: PipelinePolicy(sight_select=False)),
    "oavat-world": ("planner fine-tuned with hidden-target states of the tracking world (planner-world.pt)",
                    lambda: PipelinePolicy(planner="world")),
    "oavat-world-nobox": ("the no-box planner fine-tuned the same way (planner-world-nobox.pt)",
                          lambda: PipelinePolicy(planner="world-nobox")),
    "oavat-exact-box": ("the planner trained on exact boxes only (planner-exact-box.pt, the default until "
                        "session 41)", lambda: PipelinePolicy(planner="exact-box")),
    "oavat-ft3": ("control: planner-exact-box.pt fine-tuned 3 epochs on exact boxes as planner.pt was on noisy "
                  "ones (planner-ft3.pt, not shipped: weights/README.md)", lambda: PipelinePolicy(planner="ft3")),
    "oavat-nobox-ft3": ("control: planner-nobox.pt fine-tuned the same 3 epochs (planner-nobox-ft3.pt, not "
                        "shipped: weights/README.md)", lambda: PipelinePolicy(planner="nobox-ft3")),
    "oavat-plan-on-prediction": ("planner conditioned on the prediction itself (plan_box_lead 1)",
                                 lambda: PipelinePolicy(overrides={"plan_box_lead": 1.0})),
    "oavat-plan-on-sighting": ("planner conditioned on the last sighting itself (plan_box_lead 0)",
                               lambda: PipelinePolicy(overrides={"plan_box_lead": 0.0})),
    "oavat-plan-box-half": ("planner conditioned on the plan box at half its size (plan_box_scale 0.5, "
                            "the default since session 36)", lambda: PipelinePolicy(overrides={"plan_box_scale": 0.5})),
    "oavat-plan-box-unscaled": ("planner conditioned on the plan box at its own size (plan_box_scale 1, "
                                "the default before session 36)", lambda: PipelinePolicy(overrides={"plan_box_scale": 1.0})),
    "oavat-no-memory": ("without the distractor memory (look-alikes seen beside the target)",
                        lambda: PipelinePolicy(distractors=False)),
    "oavat-commanded-motion": ("dead reckoning from the commands sent, not the velocity telemetry",
                               lambda: PipelinePolicy(measured_motion=False)),
    "oavat-fixed-pursuit": ("oavat-direct, the look scan swinging recovery paths only, not the direct pursuit",
                            lambda: PipelinePolicy(scan_pursuit=False, direct_when_clear=True)),
    "oavat-direct": ("direct pursuit at a plan tick whose line to the prediction the critic sees clear",
                     lambda: PipelinePolicy(direct_when_clear=True)),
    "oavat-nobox-direct": ("the no-box planner with direct pursuit where the line is clear",
                           lambda: PipelinePolicy(planner="nobox", direct_when_clear=True)),
    "oavat-close-look": ("lost, back off from a person come within ~2 m whom the prototype half matches",
                         lambda: PipelinePolicy(close_look=True)),
    "oavat-trail": ("TRACK / PREDICT keep to the target's own path, follow distance behind it",
                    lambda: PipelinePolicy(trail=True)),
    "oracle-trail": ("steers on ground truth, keeping to the target's own path", OracleTrail),
    "oavat-peek": ("TRACK / PREDICT slide away from the side the target walked behind while it is hidden "
                   "(the default since session 38: the same as oavat)", lambda: PipelinePolicy(peek=True)),
    "oavat-no-peek": ("without the peek's slide (the default before session 38)", lambda: PipelinePolicy(peek=False)),
    "oavat-nobox-no-peek": ("the no-box planner without the peek's slide (issue 5's ablation before session 38)",
                            lambda: PipelinePolicy(planner="nobox", peek=False)),
    "oavat-pid-no-peek": ("PID only without the peek's slide (issue 5's baseline before session 38)",
                          lambda: PipelinePolicy(planner=None, peek=False)),
    "oavat-replan-5": ("re-plan every 5 lost frames instead of 10, up to 10 plans a loss (PlanSchedule(5, 10))",
                       lambda: PipelinePolicy(schedule=(5, 10))),
    "oavat-nobox-replan-5": ("the no-box planner re-planning every 5 lost frames, up to 10 plans a loss",
                             lambda: PipelinePolicy(planner="nobox", schedule=(5, 10))),
    "oavat-plan-after-5": ("PLAN after 5 lost frames instead of 10 (StateMachineConfig(plan_after=5))",
                           lambda: PipelinePolicy(overrides={"state": _plan_after(5)})),
    "oavat-nobox-plan-after-5": ("the no-box planner, PLAN after 5 lost frames instead of 10",
                                 lambda: PipelinePolicy(planner="nobox", overrides={"state": _plan_after(5)})),
    "oavat-pid-plan-after-5": ("PID only, its lost-target approach after 5 lost frames instead of 10",
                               lambda: PipelinePolicy(planner=None, overrides={"state": _plan_after(5)})),
    "oracle-peek": ("steers on ground truth, sliding away from the side the target walked behind", OraclePeek),
    "oavat-bearing": ("a too-wide box off the prediction's size corrects the world-frame bearing only",
                      lambda: PipelinePolicy(wide_box_range="bearing")),
    "oavat-true-trail": ("diagnosis: TRACK / PREDICT lateral speed from the trail on ground truth",
                         PipelineTrueTrail),
    "oavat-oracle-hidden": ("diagnosis: the oracle-peek flies while the target is truly partly hidden",
                            lambda: PipelineGuidedWhen("hidden")),
    "oavat-oracle-partly": ("diagnosis: the oracle-peek flies while the target is partly hidden, visible fraction >= 0.2",
                            lambda: PipelineGuidedWhen("partly")),
    "oavat-oracle-out": ("diagnosis: the oracle-peek flies while the target's visible fraction is under 0.2",
                         lambda: PipelineGuidedWhen("out")),
    "oavat-oracle-onset": ("diagnosis: the oracle-peek flies while the target goes out of sight (hidden, not yet 1 s)",
                           lambda: PipelineGuidedWhen("onset")),
    "oavat-oracle-long": ("diagnosis: the oracle-peek flies once the target has been out of sight for 1 s",
                          lambda: PipelineGuidedWhen("long")),
    "oavat-oracle-lost": ("diagnosis: the oracle-peek flies whenever the pipeline is not in TRACK",
                          lambda: PipelineGuidedWhen("lost")),
    "oavat-filter-hidden": ("diagnosis: the oracle-peek's law on the pipeline's filter while truly partly hidden",
                            lambda: PipelineGuidedWhen("hidden", "filter")),
    "oavat-filter-onset": ("diagnosis: the oracle-peek's law on the pipeline's filter over the true onset",
                           lambda: PipelineGuidedWhen("onset", "filter")),
    "oavat-filter-true-side": ("diagnosis: oavat-filter-hidden with the peek's side from the target's true motion",
                               lambda: PipelineGuidedWhen("hidden", "filter-true-side")),
    "oavat-truth-filter-side": ("diagnosis: oavat-oracle-hidden's true range and bearing, the side from the filter",
                                lambda: PipelineGuidedWhen("hidden", "truth-filter-side")),
    "oavat-true-bearing": ("diagnosis: oavat-filter-hidden with the true bearing (range and side from the filter)",
                           lambda: PipelineGuidedWhen("hidden", "true-bearing")),
    "oavat-true-range": ("diagnosis: oavat-filter-hidden with the true range (bearing and side from the filter)",
                         lambda: PipelineGuidedWhen("hidden", "true-range")),
    "oavat-filter-cue": ("diagnosis: the oracle-peek's law on the pipeline's filter over its own onset cue",
                         lambda: PipelineGuidedWhen("cue", "filter")),
    "oavat-map-slide": ("diagnosis: the world-frame coasting turns along the simulator's true obstacles",
                        PipelineMapSlide),
    "oavat-true-box": ("diagnosis: planner conditioned on the ground-truth box", lambda: PipelinePolicy(true_box=True)),
    "oavat-exact-box-true-box": ("diagnosis: the exact-box planner (trained on true boxes only) conditioned on the "
                                 "ground-truth box", lambda: PipelinePolicy(planner="exact-box", true_box=True)),
    "oavat-true-box-half": ("diagnosis: planner conditioned on the ground-truth box at half its size (as the "
                            "pipeline's plan box, plan_box_scale 0.5)",
                            lambda: PipelinePolicy(true_box=True, true_box_scale=0.5)),
    "oavat-guided": ("planner draws guided off the critic's predicted obstacles while sampling",
                     lambda: PipelinePolicy(guidance=default_guidance())),
    "oavat-nobox-guided": ("the no-box planner, guided the same way",
                           lambda: PipelinePolicy(planner="nobox", guidance=default_guidance())),
}


def require_pipeline_tracker(parser, name: str) -> bool:
    """CLI check for the tools that read the pipeline's insides (`oavat bench confidence`,
    `oavat bench candidates`): ``parser.error`` (exit 2) unless ``name`` is an oavat pipeline
    configuration; False, with the reason on stderr, when its parts are not available."""
    import sys
    if name not in TRACKERS or not name.startswith("oavat"):
        parser.error(f"--tracker must be an oavat pipeline configuration, got {name!r}")
    try:
        make_tracker(name)
    except Unavailable as exc:
        print(f"{parser.prog}: tracker {name!r} is not available: {exc}", file=sys.stderr)
        return False
    return True


def make_tracker(name: str) -> TrackerPolicy:
    """Build a named tracker; ValueError if unknown, Unavailable if its parts are missing."""
    if name not in TRACKERS:
        raise ValueError(f"unknown tracker {name!r}; known: {', '.join(TRACKERS)}")
    return TRACKERS[name][1]()
