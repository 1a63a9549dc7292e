"""Named tracker configurations for `oavat bench track`, so every issue and note means the same.

    oracle           steers on ground truth (shows the metric is attainable; not a tracker)
    idle             does nothing (shows the metric is not trivial)
    fan              category-level detection + PID, Follow-Anything style (no instance identity)
    oavat            the full pipeline: augmented prototype, gated EMA, confidence-aware Kalman
                     (image box + world-frame coasting), diffusion planner (the medoid of the
                     draws its free-space critic predicts clear) on every plan tick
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
                     session 30); oavat-world-nobox its no-box ablation (planner-world-nobox.pt)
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
                     away from the side it walked behind (algorithms/control/peek.py; off by default)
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


class _Oracle:
    def __init__(self) -> None:
        from sim import OraclePolicy
        self.policy = OraclePolicy()

    def reset(self, world, obs, info) -> None:
        pass

    def act(self, obs, info) -> np.ndarray:
        return self.policy.act(obs, info)


class _OracleTrail(_Oracle):
    """The oracle's forward / vertical / yaw commands, with the lateral speed of
    `algorithms.control.trail` on the ground-truth target positions and drone pose."""

    def reset(self, world, obs, info) -> None:
        from algorithms.control.trail import TrailConfig, TrailFollower
        self.trail = TrailFollower(TrailConfig(enabled=True, distance_m=self.policy.d_star))

    def act(self, obs, info) -> np.ndarray:
        a = self.policy.act(obs, info)
        a[1] = _true_trail_lateral(self.trail, info)
        return a


class _OraclePeek(_Oracle):
    """The oracle's forward / vertical / yaw commands, with the lateral speed of
    `algorithms.control.peek` on the ground truth: hidden is a visible fraction under the peek's
    ``max_visible``, the side from the target's true motion across the line of sight."""

    def reset(self, world, obs, info) -> None:
        from algorithms.control.peek import PeekConfig, PeekController
        self.peek = PeekController(PeekConfig(enabled=True))
        self._prev: Optional[np.ndarray] = None
        self._dt = float(world.config.dt)
        self.cross = 0.0   # the target's true speed across the line of sight at the last step, m/s

    def act(self, obs, info) -> np.ndarray:
        from algorithms.control.peek import cross_speed, hidden_side_from_motion
        a = self.policy.act(obs, info)
        target = np.asarray(info["target_pose"][:2], dtype=np.float64)
        side = None
        if self._prev is not None:
            hidden = float(info["visible_fraction"]) < self.peek.config.max_visible
            self.cross = cross_speed(target, (target - self._prev) / self._dt, np.asarray(info["drone_pose"][:2]))
            side = hidden_side_from_motion(hidden, self.cross, self.peek.config)
        self._prev = target
        a[1] = self.peek.update(side, self._dt)
        return a


def _true_trail_lateral(trail, info: dict) -> float:
    """Add the ground-truth target position to ``trail`` (a `TrailFollower`); its lateral speed
    (m/s, + = right) at the true drone pose."""
    from algorithms.tracking.ground import Odometry
    trail.add(np.asarray(info["target_pose"][:2], dtype=np.float64))
    x, y, _, yaw = info["drone_pose"]
    return trail.lateral(Odometry(x, y, yaw))


class _Idle:
    def reset(self, world, obs, info) -> None:
        pass

    def act(self, obs, info) -> np.ndarray:
        return np.zeros(4)


class _Fan:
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


class _OAVAT:
    """The pipeline with ablation switches; `planner` is None (PID only) or a checkpoint variant."""

    def __init__(self, augment: bool = True, ema: str = "ema", kalman: str = "confidence",
                 planner: Optional[str] = "full", critic: bool = True, true_box: bool = False,
                 distractors: bool = True,
                 measured_motion: bool = True, scan_pursuit: bool = True, direct_when_clear: bool = False,
                 guidance: Optional["GuidanceConfig"] = None, close_look: bool = False,
                 trail: bool = False, wide_box_range: str = "height", peek: bool = False,
                 descriptor: Optional[dict] = None, overrides: Optional[dict] = None) -> None:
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
        self._planner_factory: Optional[Callable[[], Any]] = None
        if planner is not None:
            ckpt = planner_checkpoint(planner)
            crit = planner_checkpoint("freespace") if critic else None
            from algorithms.planning.recovery import RecoveryController
            self._planner_factory = lambda dt: RecoveryController.from_checkpoint(
                ckpt, dt=dt, critic=crit, scan_pursuit=scan_pursuit, direct_when_clear=direct_when_clear,
                guidance=guidance)

    def reset(self, world, obs, info) -> None:
        from algorithms.perception.descriptor import HSVStripeConfig, HSVStripeDescriptor
        from algorithms.perception.ema import EMAConfig
        from algorithms.perception.prototype import build_prototype
        from algorithms.perception.segmenter import GivenTarget, LabelImageSegmenter
        from algorithms.planning.camera import PinholeCamera
        from algorithms.pipeline import OAVATPipeline
        from algorithms.pipeline_config import PipelineConfig, calibrated_config
        from algorithms.tracking.kalman import KalmanConfig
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
        planner = _TrueBoxHook(self.hook) if self.true_box else self.hook
        self.pipe = OAVATPipeline(cfg, proto, LabelImageSegmenter(), desc, planner=planner)

    def act(self, obs, info) -> np.ndarray:
        if self.true_box:
            from algorithms.types import normalize_box
            b = info.get("amodal_box")
            h, w = obs.rgb.shape[:2]
            self.pipe.planner.truth = None if b is None else normalize_box(b, w, h)
        # the vehicle's velocity telemetry (None: the pipeline assumes its previous command was flown)
        flown = np.asarray(info["flown"], dtype=np.float64) if self.measured_motion else None
        self.last = self.pipe.step(obs.rgb, obs.stamp, aux=obs.labels, executed_action=flown)   # for --trace
        return self.last.action


class _OAVATTrueTrail(_OAVAT):
    """The full pipeline, its lateral speed in TRACK / PREDICT (world-frame filter initialised, as
    `PipelineConfig.trail` does it) replaced by the trail's on the ground-truth target positions
    and drone pose; its own trail stays off."""

    def reset(self, world, obs, info) -> None:
        from algorithms.control.trail import TrailConfig, TrailFollower
        super().reset(world, obs, info)
        self.true_trail = TrailFollower(TrailConfig(enabled=True))

    def act(self, obs, info) -> np.ndarray:
        from algorithms.tracking.state_machine import Phase
        a = np.array(super().act(obs, info), dtype=np.float64)
        lateral = _true_trail_lateral(self.true_trail, info)   # crumbs every step, like oracle-trail
        ground = self.pipe.ground
        if self.pipe.state.phase in (Phase.TRACK, Phase.PREDICT) and ground is not None and ground.initialized:
            a[1] = lateral
        return a


class _OAVATOracleWhen(_OAVAT):
    """Diagnosis: the full pipeline runs every step (its state goes on from what is flown), but on
    the steps ``when`` picks a guide flies instead (algorithms/README.md, thirty-fourth round).

    ``when``: "hidden" (the target's true visible fraction under the peek's ``max_visible``);
    "partly" (hidden, but the visible fraction still at or over the SR metric's threshold, 0.2:
    partly covered); "out" (under that threshold);
    "long" (truly out of sight, under the SR metric's visibility threshold, for
    ``LONG_HIDDEN_STEPS`` steps or more); "onset" (hidden, not yet long); "lost" (the pipeline is
    not in TRACK); "cue" (the pipeline's own judgement of the onset: PREDICT, or TRACK with the
    peek's partly-hidden box test, `OAVATPipeline.peek_hidden`; its peek runs at speed 0 so
    that it judges without sliding). ``guide``: "truth" (the oracle-peek, `_OraclePeek`) or
    "filter" (the same control law on the pipeline's world-frame filter: P on its range and
    bearing, the peek's side from its velocity, the pipeline's altitude command); and that law
    with some of its inputs from the ground truth instead (thirty-fifth round; `LAW_INPUTS`:
    range, bearing, side, each "filter" or "truth")."""

    LAW_INPUTS = {"filter": ("filter", "filter", "filter"),
                  "filter-true-side": ("filter", "filter", "truth"),
                  "truth-filter-side": ("truth", "truth", "filter"),
                  "true-bearing": ("filter", "truth", "filter"),
                  "true-range": ("truth", "filter", "filter")}
    GUIDES = ("truth", *LAW_INPUTS)
    TRIGGERS = ("hidden", "partly", "out", "long", "onset", "lost", "cue")

    LONG_HIDDEN_STEPS = 10   # 1 s at the simulator's 0.1 s step: the coasting's error passes ~1 m

    def __init__(self, when: str, guide: str = "truth") -> None:
        if when not in self.TRIGGERS:
            raise ValueError(f"when must be one of {', '.join(map(repr, self.TRIGGERS))}, got {when!r}")
        if guide not in self.GUIDES:
            raise ValueError(f"guide must be one of {', '.join(map(repr, self.GUIDES))}, got {guide!r}")
        super().__init__(peek=when == "cue")
        self.when, self.guide = when, guide

    def reset(self, world, obs, info) -> None:
        from algorithms.control.peek import PeekConfig, PeekController
        super().reset(world, obs, info)
        self.oracle = _OraclePeek()
        self.oracle.reset(world, obs, info)
        self.filter_peek = PeekController(PeekConfig(enabled=True))
        self._dt = float(world.config.dt)
        self._cue, self._out_of_sight = False, 0
        self._in_sight = float(world.metrics_cfg.visible_fraction_threshold)   # the SR metric's (0.2)
        if self.when == "cue":
            self.pipe.peek = PeekController(PeekConfig(enabled=True, speed_mps=0.0))

    def _pipeline_hidden(self) -> bool:
        from algorithms.tracking.state_machine import Phase
        phase = self.pipe.state.phase
        if phase in (Phase.TRACK, Phase.PREDICT):
            hidden = self.pipe.peek_hidden(phase)
            if hidden is not None:   # None: no detection ran this step, the last judgement stands
                self._cue = hidden
        else:
            self._cue = False
        return self._cue

    def _filter_guide(self, fallback: np.ndarray, info: dict) -> np.ndarray:
        from algorithms.control.peek import cross_speed, hidden_side_from_motion
        from sim.camera import bearing_and_range   # the simulator's own rho / theta, which the oracle steers on
        ground, odom = self.pipe.ground, self.pipe.odometry
        if ground is None or not ground.initialized:
            return fallback
        range_from, bearing_from, side_from = self.LAW_INPUTS[self.guide]
        rho, theta = bearing_and_range(odom.x, odom.y, odom.yaw, *map(float, ground.position))
        rho = float(info["rho"]) if range_from == "truth" else rho
        theta = float(info["theta"]) if bearing_from == "truth" else theta
        law = self.oracle.policy
        if side_from == "truth":
            cross = self.oracle.cross   # the oracle-peek's own, from this step's truth
        else:
            cross = cross_speed(ground.position, ground.velocity, np.array([odom.x, odom.y]))
        side = hidden_side_from_motion(True, cross, self.filter_peek.config)
        return np.array([law.k_rho * (rho - law.d_star), self.filter_peek.update(side, self._dt),
                         fallback[2], law.k_theta * theta])

    def act(self, obs, info) -> np.ndarray:
        from algorithms.tracking.state_machine import Phase
        a = np.array(super().act(obs, info), dtype=np.float64)
        guide = self.oracle.act(obs, info)   # every step, so its motion estimate stays current
        vf = float(info["visible_fraction"])
        self._out_of_sight = self._out_of_sight + 1 if vf < self._in_sight else 0
        gone_long = self._out_of_sight >= self.LONG_HIDDEN_STEPS
        hidden = vf < self.oracle.peek.config.max_visible
        if self.when == "hidden":
            take = hidden
        elif self.when == "partly":
            take = hidden and vf >= self._in_sight
        elif self.when == "out":
            take = vf < self._in_sight
        elif self.when == "long":
            take = gone_long
        elif self.when == "onset":
            take = hidden and not gone_long
        elif self.when == "cue":
            take = self._pipeline_hidden()
        else:
            take = self.pipe.state.phase is not Phase.TRACK
        if not take:
            self.filter_peek.reset()
            return a
        return guide if self.guide == "truth" else self._filter_guide(a, info)


def rotation(yaw: float) -> np.ndarray:
    """(2, 2) counter-clockwise rotation by ``yaw`` rad."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def odometry_in_world(drone_pose: Any, odometry: Any) -> tuple[float, np.ndarray]:
    """(yaw rad, (2,) offset m): world = R(yaw) @ p + offset for a point p of the pipeline's
    odometry frame at this step, from the simulator's true ``drone_pose`` (x, y, z, yaw) and the
    pipeline's `Odometry` (x, y, yaw) of the same instant (its drift then does not count)."""
    yaw = float(drone_pose[3]) - float(odometry.yaw)
    offset = np.asarray(drone_pose[:2], dtype=np.float64) - rotation(yaw) @ np.array([float(odometry.x), float(odometry.y)])
    return yaw, offset


class _OAVATMapSlide(_OAVAT):
    """Diagnosis: the full pipeline, its world-frame filter's coasting (every step outside TRACK)
    turned along the simulator's true obstacles, grown as for the walkers' own paths, instead of
    running into them (`algorithms.tracking.obstacle_coast.slide_step`): what a map of the
    obstacles would be worth to the coasting (algorithms/README.md, thirty-fifth round). The
    filter's odometry frame is placed in the world by the true drone pose at each step."""

    def reset(self, world, obs, info) -> None:
        from sim.world import walkable_grid
        super().reset(world, obs, info)
        self._is_free = walkable_grid(world.occupancy_grid()).is_free   # where the walkers' A* runs
        self._pose = info["drone_pose"]
        self._wrapped = None
        self.slides = 0   # coasting steps the map turned

    def _rotation(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, d): world = R @ odometry + d at this step (`odometry_in_world`)."""
        a, d = odometry_in_world(self._pose, self.pipe.odometry)
        return rotation(a), d

    def _wrap(self, ground) -> None:
        from algorithms.tracking.obstacle_coast import slide_step
        plain = ground.predict

        def predict(dt: float, coasting: bool = False) -> None:
            if not coasting or not ground.initialized or not dt > 0:
                plain(dt, coasting)
                return
            p0, v0 = ground.position, ground.velocity
            plain(dt, coasting)
            r, d = self._rotation()
            p1, v1 = slide_step(r @ p0 + d, r @ v0, dt, self._is_free)
            if np.array_equal(v1, r @ v0):   # the plain step was free (or nothing to slide along)
                return
            decay = math.exp(-dt / ground.config.velocity_tau_s)
            ground.set_motion(r.T @ (p1 - d), r.T @ v1 * decay)
            self.slides += 1

        ground.predict = predict
        self._wrapped = ground

    def act(self, obs, info) -> np.ndarray:
        self._pose = info["drone_pose"]
        ground = self.pipe.ground
        if ground is not None and ground is not self._wrapped:
            self._wrap(ground)
        return super().act(obs, info)


def _guidance():
    from algorithms.planning.planner import GuidanceConfig
    return GuidanceConfig(step_m2=0.15, iterations=2)


class _TrueBoxHook:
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


TRACKERS: dict[str, tuple[str, Callable[[], TrackerPolicy]]] = {
    "oracle": ("steers on ground truth", _Oracle),
    "idle": ("does nothing", _Idle),
    "fan": ("category-level detection + PID (Follow-Anything style)", _Fan),
    "oavat": ("full OA-VAT pipeline", lambda: _OAVAT()),
    "oavat-no-aug": ("prototype without flip augmentation", lambda: _OAVAT(augment=False)),
    "oavat-hsv-ratio": ("HSV stripes with the stripes' brightness ratios (hsv_stripes_v3)",
                        lambda: _OAVAT(descriptor={"ratio_bins": 6, "ratio_weight": 0.7})),
    "oavat-anchor-switch": ("re-acquire on whoever beats the tracked person's match to the offline prototype by 0.1",
                            lambda: _OAVAT(overrides={"anchor_switch_margin": 0.1})),
    "oavat-crossing-hold": ("no prototype enhancement for 1 s after the tracked person's box overlapped another's",
                            lambda: _OAVAT(overrides={"ema_hold_after_crossing_s": 1.0})),
    "oavat-hsv-ratio-anchor": ("oavat-hsv-ratio with the anchor switch",
                               lambda: _OAVAT(descriptor={"ratio_bins": 6, "ratio_weight": 0.7},
                                              overrides={"anchor_switch_margin": 0.1})),
    "oavat-no-ema": ("no online prototype enhancement", lambda: _OAVAT(ema="none")),
    "oavat-avg-ema": ("running-average enhancement", lambda: _OAVAT(ema="average")),
    "oavat-no-kf": ("no Kalman filter", lambda: _OAVAT(kalman="none")),
    "oavat-linear-kf": ("linear Kalman filter", lambda: _OAVAT(kalman="linear")),
    "oavat-pid": ("no planner (PID only)", lambda: _OAVAT(planner=None)),
    "oavat-nobox": ("planner without the box condition", lambda: _OAVAT(planner="nobox")),
    "oavat-no-critic": ("planner without the free-space critic", lambda: _OAVAT(critic=False)),
    "oavat-world": ("planner fine-tuned with hidden-target states of the tracking world (planner-world.pt)",
                    lambda: _OAVAT(planner="world")),
    "oavat-world-nobox": ("the no-box planner fine-tuned the same way (planner-world-nobox.pt)",
                          lambda: _OAVAT(planner="world-nobox")),
    "oavat-plan-on-prediction": ("planner conditioned on the prediction itself (plan_box_lead 1)",
                                 lambda: _OAVAT(overrides={"plan_box_lead": 1.0})),
    "oavat-plan-on-sighting": ("planner conditioned on the last sighting itself (plan_box_lead 0)",
                               lambda: _OAVAT(overrides={"plan_box_lead": 0.0})),
    "oavat-plan-box-half": ("planner conditioned on the plan box at half its size (plan_box_scale 0.5, "
                            "the default since session 36)", lambda: _OAVAT(overrides={"plan_box_scale": 0.5})),
    "oavat-plan-box-unscaled": ("planner conditioned on the plan box at its own size (plan_box_scale 1, "
                                "the default before session 36)", lambda: _OAVAT(overrides={"plan_box_scale": 1.0})),
    "oavat-no-memory": ("without the distractor memory (look-alikes seen beside the target)",
                        lambda: _OAVAT(distractors=False)),
    "oavat-commanded-motion": ("dead reckoning from the commands sent, not the velocity telemetry",
                               lambda: _OAVAT(measured_motion=False)),
    "oavat-fixed-pursuit": ("oavat-direct, the look scan swinging recovery paths only, not the direct pursuit",
                            lambda: _OAVAT(scan_pursuit=False, direct_when_clear=True)),
    "oavat-direct": ("direct pursuit at a plan tick whose line to the prediction the critic sees clear",
                     lambda: _OAVAT(direct_when_clear=True)),
    "oavat-nobox-direct": ("the no-box planner with direct pursuit where the line is clear",
                           lambda: _OAVAT(planner="nobox", direct_when_clear=True)),
    "oavat-close-look": ("lost, back off from a person come within ~2 m whom the prototype half matches",
                         lambda: _OAVAT(close_look=True)),
    "oavat-trail": ("TRACK / PREDICT keep to the target's own path, follow distance behind it",
                    lambda: _OAVAT(trail=True)),
    "oracle-trail": ("steers on ground truth, keeping to the target's own path", _OracleTrail),
    "oavat-peek": ("TRACK / PREDICT slide away from the side the target walked behind while it is hidden",
                   lambda: _OAVAT(peek=True)),
    "oracle-peek": ("steers on ground truth, sliding away from the side the target walked behind", _OraclePeek),
    "oavat-bearing": ("a too-wide box off the prediction's size corrects the world-frame bearing only",
                      lambda: _OAVAT(wide_box_range="bearing")),
    "oavat-true-trail": ("diagnosis: TRACK / PREDICT lateral speed from the trail on ground truth",
                         _OAVATTrueTrail),
    "oavat-oracle-hidden": ("diagnosis: the oracle-peek flies while the target is truly partly hidden",
                            lambda: _OAVATOracleWhen("hidden")),
    "oavat-oracle-partly": ("diagnosis: the oracle-peek flies while the target is partly hidden, visible fraction >= 0.2",
                            lambda: _OAVATOracleWhen("partly")),
    "oavat-oracle-out": ("diagnosis: the oracle-peek flies while the target's visible fraction is under 0.2",
                         lambda: _OAVATOracleWhen("out")),
    "oavat-oracle-onset": ("diagnosis: the oracle-peek flies while the target goes out of sight (hidden, not yet 1 s)",
                           lambda: _OAVATOracleWhen("onset")),
    "oavat-oracle-long": ("diagnosis: the oracle-peek flies once the target has been out of sight for 1 s",
                          lambda: _OAVATOracleWhen("long")),
    "oavat-oracle-lost": ("diagnosis: the oracle-peek flies whenever the pipeline is not in TRACK",
                          lambda: _OAVATOracleWhen("lost")),
    "oavat-filter-hidden": ("diagnosis: the oracle-peek's law on the pipeline's filter while truly partly hidden",
                            lambda: _OAVATOracleWhen("hidden", "filter")),
    "oavat-filter-onset": ("diagnosis: the oracle-peek's law on the pipeline's filter over the true onset",
                           lambda: _OAVATOracleWhen("onset", "filter")),
    "oavat-filter-true-side": ("diagnosis: oavat-filter-hidden with the peek's side from the target's true motion",
                               lambda: _OAVATOracleWhen("hidden", "filter-true-side")),
    "oavat-truth-filter-side": ("diagnosis: oavat-oracle-hidden's true range and bearing, the side from the filter",
                                lambda: _OAVATOracleWhen("hidden", "truth-filter-side")),
    "oavat-true-bearing": ("diagnosis: oavat-filter-hidden with the true bearing (range and side from the filter)",
                           lambda: _OAVATOracleWhen("hidden", "true-bearing")),
    "oavat-true-range": ("diagnosis: oavat-filter-hidden with the true range (bearing and side from the filter)",
                         lambda: _OAVATOracleWhen("hidden", "true-range")),
    "oavat-filter-cue": ("diagnosis: the oracle-peek's law on the pipeline's filter over its own onset cue",
                         lambda: _OAVATOracleWhen("cue", "filter")),
    "oavat-map-slide": ("diagnosis: the world-frame coasting turns along the simulator's true obstacles",
                        _OAVATMapSlide),
    "oavat-true-box": ("diagnosis: planner conditioned on the ground-truth box", lambda: _OAVAT(true_box=True)),
    "oavat-guided": ("planner draws guided off the critic's predicted obstacles while sampling",
                     lambda: _OAVAT(guidance=_guidance())),
    "oavat-nobox-guided": ("the no-box planner, guided the same way",
                           lambda: _OAVAT(planner="nobox", guidance=_guidance())),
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
