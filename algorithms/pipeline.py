"""OA-VAT online loop (paper Algorithm 1) and the FAn-style baseline.

Three separable stages, composed lock-step by :class:`OAVATPipeline` and usable
one per process by the service:

- :class:`DetectionStage` (Seg + Desc + Eq. 4 matching + Eq. 9 enhancement):
  ``detect(image, aux) -> Detections``, ``match(...)``, ``enhance(...)``.
- :class:`TrackingStage` (correlation-filter tracker + confidence-aware Kalman
  + life-cycle state machine): ``acquire(image, box)``, ``track(image, dt)``,
  ``coast(dt)``.
- :class:`~algorithms.control.follow.FollowController` and an optional planner hook.

Per step (one frame, blocking, CPU): DETECT -> full-frame matching; a match
(S > eta_s, optionally a margin over the runner-up) initialises tracker and Kalman.
TRACK -> tracker update, c_t; a drifted tracker (its box on no candidate while
the prototype clearly matches an overlapping one) is re-initialised there, and so
is a tracker on someone else (another candidate beats the tracked one's similarity
by ``switch_margin``: re-identification); a box on a segmented instance that
overlaps nobody takes that instance's size (``size_from_instance``); no
candidate under the box for ``max_unassociated`` detector frames caps c_t;
c_t >= eta_c: Kalman update + gated prototype enhancement; else PREDICT.
PREDICT/PLAN -> Kalman coasts (with ``camera_hfov_deg`` set, the predicted box is the
projection of a world-frame ground-point filter dead-reckoned from the executed commands:
``algorithms.tracking.ground``); re-detection near the predicted box, then the
full frame, among the candidates the target could have walked to since its last sighting
(``reach_speed_mps``); a candidate cut off at the bottom (legs behind a car) is described on
its box extended to the person's aspect (``amodal_features``); a match re-initialises
tracker and Kalman (reset on re-acquisition).
Throughout, a distractor memory (``algorithms.perception.distractors``) taught in confident
TRACK frames with the people seen beside the target vetoes candidates that look more like one
of them than like the prototype: no re-detection, snap, switch or enhancement on them.
See algorithms/README.md for where and why this goes beyond the paper.
Actions: TRACK and PREDICT follow the (filtered / predicted) box with the PID;
PLAN calls ``planner(image, normalized predicted box)`` (plus ``dt=`` and the box to plan on,
``plan_box=``, for a hook that declares ``accepts_dt`` / ``accepts_plan_box``); without a planner, or
when it returns None, the drone keeps following the world-frame prediction
(``lost_pursuit``) or, without one, flies a bounded distance toward where the predicted
box puts the target (``lost_approach_speed``), then hovers and yaws toward it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from algorithms.control.close_look import CloseLook, CloseLookConfig
from algorithms.control.follow import FollowConfig, FollowController
from algorithms.control.peek import PeekConfig, PeekController, cross_speed, hidden_side_from_motion, partly_hidden
from algorithms.control.trail import TrailConfig, TrailFollower
from algorithms.perception.descriptor import Descriptor
from algorithms.perception.distractors import DistractorConfig, DistractorMemory
from algorithms.perception.ema import EMAConfig, PrototypeUpdater, UpdateDecision
from algorithms.perception.matching import MatchResult, cosine_similarity, match_prototype
from algorithms.perception.prototype import Prototype
from algorithms.perception.segmenter import Segmenter
from algorithms.planning.recovery import box_turned_by
from algorithms.tracking.ground import GroundConfig, GroundTracker, Odometry, camera_from_hfov
from algorithms.tracking.kalman import ConfidenceKalman, KalmanConfig
from algorithms.tracking.ortrack import ORTrackConfig, ORTrackTracker
from algorithms.tracking.sot import DCFConfig, DCFTracker
from algorithms.tracking.state_machine import Phase, StateMachineConfig, Transition, TrackStateMachine
from algorithms.types import (Candidate, iou_matrix, normalize_box, scale_box_size, validate_action, validate_image,
                              xywh_to_xyxy)

__all__ = [
    "PipelineConfig", "Detections", "DetectionStage", "TrackingStage", "TrackOutput", "StepResult",
    "OAVATPipeline", "FanPipeline", "Planner", "AppearanceScorer", "whole_views",
]

log = logging.getLogger(__name__)

WIDE_BOX_RANGES = ("height", "bearing")   # PipelineConfig.wide_box_range
_DETECT = object()  # OAVATPipeline.step: "run Seg + Desc here" (the default)

Planner = Callable[[np.ndarray, np.ndarray], "np.ndarray | None"]


@dataclass(frozen=True)
class PipelineConfig:
    """Everything tunable; the ablation switches are ``ema.mode``, ``kalman.mode``,
    ``augment`` (recorded; the prototype is built with/without flips by the caller)
    and the planner passed to the pipeline."""

    eta_s: float = 0.5
    eta_c: float = 0.5
    augment: bool = True
    redetect_radius: float = 2.0  # local re-detection: centre within radius * box size of the prediction
    detect_every: int = 1         # in TRACK, run Seg+Desc every k frames (EMA + appearance)
    overlap_iou: float = 0.5      # tracker box <-> candidate association
    yaw_only_gain: float = 1.0    # rad/s per unit horizontal error when hovering in PLAN
    # PLAN without a planner: fly (at most lost_approach_speed m/s) the distance at which the
    # predicted box puts the target -- to where it was last seen, e.g. the edge of the occluder
    # it walked behind -- then hover and yaw. The distance comes from the box height:
    # follow.desired_height_frac <-> nominal_distance_m (pinhole: height ~ 1 / distance).
    lost_approach_speed: float = 1.0   # m/s (0 = hover at once, the previous behaviour)
    nominal_distance_m: float = 2.5    # distance at which the box height is follow.desired_height_frac
    max_approach_m: float = 6.0
    lost_pursuit: bool = True          # ... unless world-frame coasting is on: then follow its prediction
    snap: bool = True             # re-initialise a drifted tracker on a clear prototype match
    snap_min_iou: float = 0.1     # ... that still overlaps the tracker box (drift, not a jump)
    max_unassociated: int = 5     # detector frames in a row with no candidate under the tracker box -> lost
    redetect_min_margin: float = 0.0   # full-frame (re-)detection: best must beat the runner-up by this (0 = paper)
    redetect_max_scale: float = 2.0    # PREDICT re-detection and snap: candidate height within this factor
    #                                    of the predicted / tracked box height (inf = off); with the
    #                                    reach gate on, only "not smaller by more than this" applies
    reach_speed_mps: float = 2.0       # PREDICT/PLAN re-detection (and a re-identification away from a
    #                                    vanished target): a candidate's ground point within this speed x
    #                                    the time since the last sighting, + 3 sigma of range / bearing
    #                                    noise (world-frame coasting only; inf = off)
    reach_cut_boxes: bool = True       # a box cut by the image's top / bottom edge gives only an upper
    #                                    bound of the range: reachable if any nearer point on its line of
    #                                    sight is (a walker come within ~1.3 m, seen chest-down, was refused)
    measure_with_segment: bool = False # TRACK: the associated, unoccluded instance box is the measurement
    size_from_instance: bool = True    # TRACK: ... only its size (the correlation filter's scale lags;
    #                                    measure_with_segment takes precedence)
    camera_hfov_deg: float = 0.0       # horizontal FOV of the camera the commands turn, for ego-rotation
    #                                    compensation of the Kalman box (Tello: 82.6 deg diagonal at 4:3 ->
    #                                    70.2 deg); 0 = off (open-loop replays: the frames ignore our yaw)
    coast_velocity_tau_s: float = 1.0  # PREDICT/PLAN: the Kalman velocity decays with this time constant
    #                                    (inf = constant velocity forever)
    # Amodal size: a target going behind an occluder leaves a box that narrows (a wall) or loses
    # its legs (a car). Read as "far away", that box made the controller charge and, coasted by
    # the Kalman filter to a 1-px sliver, handed the planner a box unlike any it was trained on.
    # The box's aspect (w / h) is learnt from clean instance boxes while tracking; a box whose
    # aspect falls outside [1 / amodal_tolerance, amodal_tolerance] x that is widened (or made
    # taller) back to it before the controller, the planner and the size gates see it.
    amodal_size: bool = True
    # a masked candidate too wide for its height (legs hidden by a car) is also described on its
    # box extended downward to the learnt aspect, so that the descriptor's stripes / pooling see
    # the visible part where it belongs; used by PREDICT/PLAN re-detection and by the tracker's
    # appearance term, never by the prototype enhancement
    amodal_features: bool = True
    amodal_tolerance: float = 1.35
    amodal_aspect_init: float = 0.35   # w / h of a standing person, until one is measured
    amodal_aspect_rate: float = 0.1    # EMA rate of the aspect estimate per clean measurement
    # only views within amodal_tolerance of the current estimate teach it: a box inside the image
    # that overlaps nobody can still be cut by an obstacle (legs behind a car: w / h 0.9 against a
    # walker's 0.3-0.5), and learning those drifted the aspect to 0.7, after which the same cut
    # views no longer looked cut (False: every clean view teaches it, before session 13)
    amodal_aspect_gated: bool = True
    switch_requires_instance: bool = False  # True: only while the tracker box is on a segmented instance
    switch_margin: float = 0.15        # TRACK: re-acquire on another candidate that beats the tracked one's
    #                                    prototype similarity by this much (inf = never)
    # TRACK: re-acquire on another candidate that beats the tracked instance's similarity to the
    # *offline* prototype (the anchor) by this much, and reset the live prototype to the anchor:
    # the EMA learnt a look-alike the tracker slid onto (inf = never, the default). Lock-step
    # only (the service's detection worker owns the EMA and is not told of the reset). At 0.1:
    # 146 of 180 on the distractor maps against 151, more identity failures (16 against 12):
    # one reference view is a worse judge than the live prototype (algorithms/README.md, s37)
    anchor_switch_margin: float = math.inf
    # TRACK: no prototype enhancement for this long (s) after the tracked instance's box last
    # overlapped another person's (a crossing: the tracker may have slid onto the other one, and
    # the EMA would learn them); 0 = off (the default: only the crossing frame itself is refused).
    # Lock-step only (the service's detection worker runs its own EMA). At 1 s: 144 of 180 on
    # the distractor maps against 151 (algorithms/README.md, s37)
    ema_hold_after_crossing_s: float = 0.0
    # World-frame coasting (algorithms/tracking/ground.py): while the target is hidden, the
    # predicted box is the projection of a ground-plane constant-velocity filter fed by the
    # tracked boxes and dead-reckoned from the executed commands, not the image-space Kalman
    # box (which cannot see the drone's own translation). Needs camera_hfov_deg > 0; off with
    # kalman.mode "none"; its measurement noise is confidence-aware only in "confidence" mode.
    ground_coast: bool = True
    ground_from_instance: bool = True  # ... measured from the associated instance box when there is one
    # A box too wide for the learnt aspect has its height restored from its width (amodal_size):
    # right for legs hidden by a car, wrong for a fragment (a head, an arm) or two people merged,
    # whose invented range made the drone charge or back off after a re-acquisition. "height":
    # that restored height gives the range (world-frame filter and controller); "bearing": when it
    # is more than wide_box_max_scale x off the world-frame prediction's (and the box is not cut by
    # the image's top or bottom edge), the box only corrects the filter's bearing
    # (GroundTracker.update bearing_only) and the controller keeps the filter's range.
    wide_box_range: str = "height"
    wide_box_max_scale: float = 1.6
    # The planner is conditioned on the box of a person standing plan_box_lead of the way from
    # the last sighting to the world-frame prediction (0: where the target vanished, 1: the
    # prediction itself; the controller, the re-detection and the faced point keep the
    # prediction). The planner was trained on targets just behind the occluder's edge, and a
    # walker mostly turns round the corner it vanished at while the constant-velocity
    # prediction runs on into open space (see algorithms/README.md, seventh round).
    plan_box_lead: float = 0.5
    # ... and that box's width and height are multiplied by plan_box_scale about its centre: the
    # planner was trained on targets ~4 m away (Planning-20k box heights 0.30-0.54 of the image,
    # p10-p90) while the loop plans on targets ~2.5 m away (0.53-0.75), outside what it has seen;
    # a scale under 1 moves the condition back into that range (the faced point, the controller
    # and the direct-line check keep the unscaled prediction). 0.5 since session 36: occlusion maps
    # 156 of 270 against 139 at 1 (algorithms/README.md, thirty-sixth round); 1 = off.
    plan_box_scale: float = 0.5
    ground: GroundConfig = field(default_factory=GroundConfig)
    ema: EMAConfig = field(default_factory=EMAConfig)
    # look-alikes seen beside the confidently tracked target are remembered as not-the-target
    # (algorithms/perception/distractors.py): no re-acquisition, snap, switch or enhancement on them
    distractors: DistractorConfig = field(default_factory=DistractorConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    # the tracker T: the CPU correlation filter, or ORTrack from a user's checkout (ORTrackConfig)
    tracker: DCFConfig | ORTrackConfig = field(default_factory=DCFConfig)
    state: StateMachineConfig = field(default_factory=StateMachineConfig)
    follow: FollowConfig = field(default_factory=FollowConfig)
    # lost, a person come within ~2 m (cut by the image's bottom edge) whom the prototype half
    # matches: back away (still facing the prediction) until the matcher sees the whole body
    # (off by default, see algorithms/control/close_look.py)
    close_look: CloseLookConfig = field(default_factory=CloseLookConfig)
    # TRACK / PREDICT with world-frame coasting: add the lateral speed that keeps the drone on the
    # target's own path (its breadcrumbs), follow distance behind, instead of cutting its corners
    # (algorithms/control/trail.py)
    trail: TrailConfig = field(default_factory=TrailConfig)
    # TRACK / PREDICT: while the target is partly or wholly hidden, slide sideways away from the
    # side it walked behind (algorithms/control/peek.py; off by default)
    peek: PeekConfig = field(default_factory=PeekConfig)

    def __post_init__(self) -> None:
        if not -1.0 <= self.eta_s <= 1.0:
            raise ValueError(f"PipelineConfig.eta_s must be in [-1, 1], got {self.eta_s}")
        if not 0.0 <= self.eta_c <= 1.0:
            raise ValueError(f"PipelineConfig.eta_c must be in [0, 1], got {self.eta_c}")
        if not 0.0 <= self.redetect_min_margin <= 2.0:
            raise ValueError(f"PipelineConfig.redetect_min_margin must be in [0, 2], got {self.redetect_min_margin}")
        if self.max_unassociated < 1:
            raise ValueError(f"PipelineConfig.max_unassociated must be >= 1, got {self.max_unassociated}")
        if self.detect_every < 1:
            raise ValueError(f"PipelineConfig.detect_every must be >= 1, got {self.detect_every}")
        if not (self.redetect_radius > 0 and math.isfinite(self.redetect_radius)):
            raise ValueError(f"PipelineConfig.redetect_radius must be > 0, got {self.redetect_radius}")
        if not 0.0 <= self.snap_min_iou <= 1.0:
            raise ValueError(f"PipelineConfig.snap_min_iou must be in [0, 1], got {self.snap_min_iou}")
        if not 0.0 <= self.camera_hfov_deg < 180.0:
            raise ValueError(f"PipelineConfig.camera_hfov_deg must be in [0, 180), got {self.camera_hfov_deg}")
        if not 0.0 <= self.plan_box_lead <= 1.0:
            raise ValueError(f"PipelineConfig.plan_box_lead must be in [0, 1], got {self.plan_box_lead}")
        if not (math.isfinite(self.plan_box_scale) and 0.0 < self.plan_box_scale <= 4.0):
            raise ValueError(f"PipelineConfig.plan_box_scale must be in (0, 4], got {self.plan_box_scale}")
        if not self.coast_velocity_tau_s > 0.0:
            raise ValueError(f"PipelineConfig.coast_velocity_tau_s must be > 0, got {self.coast_velocity_tau_s}")
        if not (self.lost_approach_speed >= 0.0 and self.nominal_distance_m > 0.0 and self.max_approach_m >= 0.0):
            raise ValueError("PipelineConfig.lost_approach_speed / nominal_distance_m / max_approach_m must be "
                             f">= 0 / > 0 / >= 0, got {self.lost_approach_speed}, {self.nominal_distance_m}, "
                             f"{self.max_approach_m}")
        if not (self.amodal_tolerance >= 1.0 and self.amodal_aspect_init > 0.0 and 0.0 < self.amodal_aspect_rate <= 1.0):
            raise ValueError("PipelineConfig.amodal_tolerance / amodal_aspect_init / amodal_aspect_rate must be "
                             f">= 1 / > 0 / in (0, 1], got {self.amodal_tolerance}, {self.amodal_aspect_init}, "
                             f"{self.amodal_aspect_rate}")
        if not self.switch_margin > 0.0:
            raise ValueError(f"PipelineConfig.switch_margin must be > 0, got {self.switch_margin}")
        if not (math.isfinite(self.ema_hold_after_crossing_s) and self.ema_hold_after_crossing_s >= 0.0):
            raise ValueError("PipelineConfig.ema_hold_after_crossing_s must be finite and >= 0, got "
                             f"{self.ema_hold_after_crossing_s}")
        if not self.anchor_switch_margin > 0.0:
            raise ValueError(f"PipelineConfig.anchor_switch_margin must be > 0, got {self.anchor_switch_margin}")
        if not self.redetect_max_scale >= 1.0:
            raise ValueError(f"PipelineConfig.redetect_max_scale must be >= 1, got {self.redetect_max_scale}")
        if not self.reach_speed_mps > 0:
            raise ValueError(f"PipelineConfig.reach_speed_mps must be > 0 (inf = off), got {self.reach_speed_mps!r}")
        if self.wide_box_range not in WIDE_BOX_RANGES:
            raise ValueError(f"PipelineConfig.wide_box_range must be one of {WIDE_BOX_RANGES}, "
                             f"got {self.wide_box_range!r}")
        if not self.wide_box_max_scale >= 1.0:
            raise ValueError(f"PipelineConfig.wide_box_max_scale must be >= 1, got {self.wide_box_max_scale!r}")
        if not 0.0 < self.overlap_iou <= 1.0:
            raise ValueError(f"PipelineConfig.overlap_iou must be in (0, 1], got {self.overlap_iou}")
        if self.kalman.eta_c != self.eta_c:
            object.__setattr__(self, "kalman", _replace(self.kalman, eta_c=self.eta_c))


# Similarity thresholds per descriptor. The paper's eta_s = 0.5 is for DINOv3 features; cosine
# scales differ between descriptors. HSV stripes v2, measured in the simulator (3 maps x 20
# seeds, reference image vs oracle-flown drone views, runs recorded in the issue notes): the
# target's similarity to its prototype has its 5th percentile at 0.67, the distractors' 95th at
# 0.69; at eta_s 0.5, 45 % of distractor views pass, at 0.7 3.8 % (and 5.9 % of target views fail).
SIMILARITY_THRESHOLDS: dict[str, dict[str, float]] = {
    # descriptor name -> eta_s, EMA min_similarity, EMA min_anchor_similarity, and the range the
    # tracker's appearance term maps to 0..1 (DCFConfig.sim_low / sim_high). HSV stripes: sim_high
    # 0.98 is about the 10th percentile of on-target boxes in closed-loop TRACK (their median is
    # 0.998; off-target boxes 0.93), and sim_low = appearance_sim_low(0.7, 0.5, 0.98) (0.6067,
    # rounded as measured) puts the tracker's confidence at eta_c where the similarity is eta_s, so
    # that re-detection and tracking agree on what is the target
    "hsv_stripes_v2": {"eta_s": 0.7, "min_similarity": 0.7, "min_anchor_similarity": 0.65,
                       "tracker_sim_low": 0.607, "tracker_sim_high": 0.98},
    "hsv_stripes_v3": {"eta_s": 0.7, "min_similarity": 0.7, "min_anchor_similarity": 0.65,
                       "tracker_sim_low": 0.607, "tracker_sim_high": 0.98},
}


def appearance_sim_low(eta_s: float, eta_c: float, sim_high: float) -> float:
    """The `DCFConfig.sim_low` that puts a box as similar as ``eta_s`` at confidence ``eta_c``:
    c = sqrt(c_psr * c_app) with the PSR term saturated, so c_app(eta_s) = eta_c^2."""
    if not 0.0 <= eta_c < 1.0:
        raise ValueError(f"eta_c must be in [0, 1), got {eta_c}")
    return (eta_s - eta_c ** 2 * sim_high) / (1.0 - eta_c ** 2)


def calibrated_config(config: "PipelineConfig", descriptor_name: str) -> "PipelineConfig":
    """``config`` with the similarity thresholds calibrated for ``descriptor_name`` (see
    SIMILARITY_THRESHOLDS); unchanged (paper values) for a descriptor without a calibration."""
    t = SIMILARITY_THRESHOLDS.get(descriptor_name)
    if t is None:
        return config
    return _replace(config, eta_s=t["eta_s"], ema=_replace(config.ema, min_similarity=t["min_similarity"],
                                                             min_anchor_similarity=t["min_anchor_similarity"]),
                    tracker=_replace(config.tracker, sim_low=t["tracker_sim_low"], sim_high=t["tracker_sim_high"]))


def _replace(cfg: Any, **kw: Any) -> Any:
    import dataclasses
    return dataclasses.replace(cfg, **kw)


@dataclass
class Detections:
    """Candidates of one frame and their features (N, D) float32 (unit rows)."""

    candidates: list[Candidate]
    features: np.ndarray

    def __len__(self) -> int:
        return len(self.candidates)

    @property
    def boxes(self) -> np.ndarray:
        return np.stack([c.box for c in self.candidates]) if self.candidates else np.zeros((0, 4))


class DetectionStage:
    """Seg + Desc + prototype matching + online enhancement. Owns the online prototype."""

    def __init__(self, segmenter: Segmenter, descriptor: Descriptor, prototype: Prototype,
                 eta_s: float = 0.5, ema: EMAConfig | None = None,
                 distractors: DistractorConfig | None = None) -> None:
        if prototype.descriptor_name != descriptor.name:
            raise ValueError(f"prototype was built with descriptor {prototype.descriptor_name!r}, "
                             f"not {descriptor.name!r}")
        if prototype.dim != descriptor.dim:
            raise ValueError(f"prototype dim {prototype.dim} != descriptor dim {descriptor.dim}")
        self.segmenter, self.descriptor, self.eta_s = segmenter, descriptor, eta_s
        self.updater = PrototypeUpdater(prototype.vector, ema)
        self.distractors = DistractorMemory(descriptor.dim, distractors)

    @property
    def prototype(self) -> np.ndarray:
        return self.updater.vector

    def detect(self, image: np.ndarray, aux: Any = None) -> Detections:
        """Segment and describe every candidate (blocking: the two model calls)."""
        cands = self.segmenter.segment(image, aux)
        valid: list[Candidate] = []
        feats = []
        for c in cands:
            try:
                feats.append(self.descriptor.describe(image, [c])[0])
                valid.append(c)
            except ValueError as exc:  # candidate fully outside / empty mask: skip, not fatal
                log.debug("dropping candidate %s: %s", c.box.tolist(), exc)
        f = np.stack(feats).astype(np.float32) if feats else np.zeros((0, self.descriptor.dim), np.float32)
        return Detections(valid, f)

    def match(self, det: Detections, near: np.ndarray | None = None, radius: float = 2.0,
              local_only: bool = False, allowed: np.ndarray | None = None) -> MatchResult:
        """Eq. 4 over ``det``; with ``near`` (a predicted box) candidates whose centre lies
        within ``radius`` box sizes are tried first, then (unless ``local_only``) the whole
        frame. ``allowed`` (N,) bool: candidates that may be chosen at all (e.g. size-gated);
        the others still count as runner-ups. ``margin``: best minus runner-up among the
        candidates considered."""
        if len(det) == 0:
            return MatchResult(None, np.zeros(0), float("nan"))
        res = match_prototype(self.prototype, det.features, self.eta_s)
        if allowed is not None and res.index is not None and not allowed[res.index]:
            ok = np.nonzero(allowed)[0]
            if ok.size == 0:
                return MatchResult(None, res.scores, float("nan"))
            j = int(ok[np.argmax(res.scores[ok])])
            others = np.delete(res.scores, j)
            margin = float(res.scores[j] - others.max()) if others.size else float("inf")
            res = MatchResult(j if res.scores[j] > self.eta_s else None, res.scores, margin)
        if near is not None and res.index is not None:
            size = math.sqrt(max(near[2] * near[3], 1.0))
            d = np.linalg.norm(det.boxes[:, :2] - near[:2], axis=1)
            local = np.nonzero((d <= radius * size) & (True if allowed is None else allowed))[0]
            if local.size:
                order = local[np.argsort(-res.scores[local])]
                j = int(order[0])
                if res.scores[j] > self.eta_s:
                    runner = float(res.scores[order[1]]) if order.size > 1 else -np.inf
                    return MatchResult(j, res.scores, float(res.scores[j] - runner))
            if local_only:
                return MatchResult(None, res.scores, float("nan"))
        return res

    def target_feature(self, image: np.ndarray, det: Detections | None, box: np.ndarray,
                       overlap_iou: float) -> tuple[np.ndarray, int | None]:
        """Feature of the tracked ``box``: the associated candidate's (masked) one when a
        candidate has IoU >= overlap_iou, else the descriptor of the raw box."""
        if det is not None and len(det):
            ious = iou_matrix(box, det.boxes)[0]
            j = int(np.argmax(ious))
            if ious[j] >= overlap_iou:
                return det.features[j], j
        return self.descriptor.describe(image, [Candidate(box)])[0], None

    def similarity(self, feature: np.ndarray) -> float:
        return float(cosine_similarity(self.prototype, feature[None])[0])

    def known_distractors(self, det: Detections | None, whole: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: candidates more like a remembered look-alike than like the prototype, among
        the ``whole`` ones ((N,) bool, default all; see :func:`whole_views`: a view cut by the
        image border or an occluder is compared with nothing reliably, so it is never vetoed)."""
        if det is None or not len(det):
            return np.zeros(0, dtype=bool)
        known = self.distractors.explains(det.features, cosine_similarity(self.prototype, det.features))
        return known if whole is None else known & whole

    def learn_distractors(self, det: Detections | None, target_index: int | None, stamp: float,
                          whole: np.ndarray | None = None) -> int:
        """Teach the distractor memory from a frame where candidate ``target_index`` is the
        confidently tracked target: every other ``whole`` candidate ((N,) bool, default all)
        that is a clean view (covered by nobody, over max_overlap) within ``floor_below_eta`` of
        eta_s, and that the target beats by ``min_gap`` in prototype similarity and in similarity
        to the offline anchor. Nothing when the target's own box overlaps someone (its rank could
        be a mix-up). Returns the number of new entries."""
        cfg = self.distractors.config
        if not cfg.enabled or det is None or target_index is None or len(det) < 2:
            return 0
        boxes, j = det.boxes, target_index
        if _max_overlap_either(boxes[j], np.delete(boxes, j, axis=0)) > self.updater.config.max_overlap:
            return 0
        s = cosine_similarity(self.prototype, det.features)
        a = cosine_similarity(self.updater.anchor, det.features)
        teach = []
        for i in range(len(det)):
            if i == j or s[i] < self.eta_s - cfg.floor_below_eta or s[j] - s[i] < cfg.min_gap or a[i] >= a[j]:
                continue
            if whole is not None and not whole[i]:
                continue
            if _max_cover(boxes[i], np.delete(boxes, i, axis=0)) > self.updater.config.max_overlap:
                continue
            teach.append(i)
        return self.distractors.teach(det.features[teach], stamp) if teach else 0

    def enhance(self, feature: np.ndarray, det: Detections | None, box: np.ndarray,
                target_index: int | None) -> UpdateDecision:
        """Gated Eq. 9 with the frame's other candidates as distractors / occluders; never from a
        feature that the distractor memory explains (gated mode)."""
        if self.updater.config.gated and self.updater.config.mode != "none":
            f = np.asarray(feature, dtype=np.float64).reshape(1, -1)
            if f.shape[1] == self.distractors.dim:
                sim = self.similarity(f[0])
                if self.distractors.explains(f, [sim])[0]:
                    self.updater.n_refused += 1
                    return UpdateDecision(False, "known_distractor", sim)
        distractor, overlap = None, 0.0
        if det is not None and len(det):
            others = [i for i in range(len(det)) if i != target_index]
            if others:
                s = cosine_similarity(self.prototype, det.features[others])
                distractor = float(s.max())
                overlap = _max_cover(box, det.boxes[others])
        return self.updater.propose(feature, distractor, overlap)


def whole_views(boxes: np.ndarray, image_size: tuple[int, int], aspect: float | None = None,
                tolerance: float = DistractorConfig.aspect_tolerance) -> np.ndarray:
    """(N,) bool: boxes (N, 4) [cx, cy, w, h] px that show a whole person -- not cut by the border
    of the (W, H) image (1 px) and, given the person's learnt ``aspect`` (w / h), with an aspect
    within a factor ``tolerance`` of it (a box too wide for its height has lost its legs behind a
    car, a too narrow one half its body behind a wall). Pure, vectorised."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    x1, y1 = b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2
    x2, y2 = b[:, 0] + b[:, 2] / 2, b[:, 1] + b[:, 3] / 2
    ok = (x1 > 1) & (y1 > 1) & (x2 < image_size[0] - 1) & (y2 < image_size[1] - 1)
    if aspect is not None:
        r = b[:, 2] / np.maximum(b[:, 3], 1e-9)
        ok &= (r >= aspect / tolerance) & (r <= aspect * tolerance)
    return ok


def _scale_ok(box: np.ndarray, ref: np.ndarray, max_scale: float, larger_ok: bool = False) -> bool:
    """Height of ``box`` within a factor ``max_scale`` of ``ref``'s (inf: always); ``larger_ok``:
    only the lower bound (a larger box is judged elsewhere, e.g. by the reach gate)."""
    if not math.isfinite(max_scale):
        return True
    r = float(box[3]) / max(float(ref[3]), 1e-6)
    return 1.0 / max_scale <= r and (larger_ok or r <= max_scale)


def _cut_top_or_bottom(box: np.ndarray, image_height: int) -> bool:
    """Whether the [cx, cy, w, h] px box touches the image's top or bottom edge (its height is
    then only a lower bound)."""
    return box[1] - box[3] / 2 <= 1.0 or box[1] + box[3] / 2 >= image_height - 1.0


def _max_overlap_either(box: np.ndarray, others: np.ndarray) -> float:
    """Largest intersection of ``box`` with one of ``others`` (M, 4) over the smaller of the two
    areas: 1 when either lies inside the other (e.g. a person seen past the one in front)."""
    a = xywh_to_xyxy(box)
    o = xywh_to_xyxy(others)
    iw = np.clip(np.minimum(a[2], o[:, 2]) - np.maximum(a[0], o[:, 0]), 0, None)
    ih = np.clip(np.minimum(a[3], o[:, 3]) - np.maximum(a[1], o[:, 1]), 0, None)
    small = np.minimum(box[2] * box[3], others[:, 2] * others[:, 3])
    return float(((iw * ih) / np.maximum(small, 1e-9)).max())


def _max_cover(box: np.ndarray, others: np.ndarray) -> float:
    """Largest fraction of ``box``'s area covered by one of ``others`` (M, 4)."""
    a = xywh_to_xyxy(box)
    o = xywh_to_xyxy(others)
    iw = np.clip(np.minimum(a[2], o[:, 2]) - np.maximum(a[0], o[:, 0]), 0, None)
    ih = np.clip(np.minimum(a[3], o[:, 3]) - np.maximum(a[1], o[:, 1]), 0, None)
    return float((iw * ih).max() / (box[2] * box[3]))


class AppearanceScorer:
    """Tracker ``appearance`` callback for a tracking worker that does not own the
    DetectionStage: Eq. 4 similarity of the raw tracked box to the latest prototype
    (pushed with :meth:`set_prototype`, e.g. received from the detection worker).
    Returns None (PSR-only confidence) until a prototype is set."""

    def __init__(self, descriptor: Descriptor, prototype: np.ndarray | None = None) -> None:
        self.descriptor = descriptor
        self._proto = None if prototype is None else np.asarray(prototype, np.float32).reshape(-1)

    def set_prototype(self, vector: np.ndarray) -> None:
        v = np.asarray(vector, np.float32).reshape(-1)
        if v.shape != (self.descriptor.dim,):
            raise ValueError(f"prototype dim {v.shape} != descriptor dim {self.descriptor.dim}")
        self._proto = v

    def __call__(self, image: np.ndarray, box: np.ndarray) -> float | None:
        if self._proto is None:
            return None
        try:
            f = self.descriptor.describe(image, [Candidate(box)])[0]
        except ValueError:
            return 0.0  # box left the image: nothing of the target to see
        return float(cosine_similarity(self._proto, f[None])[0])


@dataclass(frozen=True)
class TrackOutput:
    box: np.ndarray | None           # tracker measurement z_t (None when not run)
    confidence: float
    filtered_box: np.ndarray | None  # Kalman estimate after this step


class TrackingStage:
    """Tracker T (`DCFTracker`, or `ORTrackTracker` for an `ORTrackConfig`) + confidence-aware
    Kalman filter. No knowledge of the prototype except
    through the ``appearance`` callback given to the tracker."""

    def __init__(self, tracker: DCFConfig | ORTrackConfig | None = None, kalman: KalmanConfig | None = None) -> None:
        if isinstance(tracker, ORTrackConfig):  # loads the user's checkout and weights here
            self.tracker: DCFTracker | ORTrackTracker = ORTrackTracker(tracker)
        else:
            self.tracker = DCFTracker(tracker)
        self.kalman = ConfidenceKalman(kalman)

    def acquire(self, image: np.ndarray, box: np.ndarray) -> None:
        """(Re-)initialise tracker and Kalman on ``box`` (reset on re-acquisition)."""
        self.tracker.init(image, box)
        self.kalman.reset(box)

    def track(self, image: np.ndarray, dt: float) -> TrackOutput:
        """Kalman predict(dt), tracker update; Kalman update if c_t >= eta_c."""
        self.kalman.predict(dt)
        z, c = self.tracker.update(image)
        self.kalman.update(z, c)  # refuses itself below eta_c
        return TrackOutput(z, c, self.kalman.box)

    def measure(self, image: np.ndarray, dt: float) -> tuple[np.ndarray, float]:
        """Kalman predict(dt) and tracker update, *without* the Kalman correction."""
        self.kalman.predict(dt)
        return self.tracker.update(image)

    def correct(self, z: np.ndarray, c: float) -> bool:
        """Kalman update with measurement ``z`` (refused below eta_c)."""
        return self.kalman.update(z, c)

    def snap(self, image: np.ndarray, box: np.ndarray) -> None:
        """Re-initialise only the tracker on ``box`` (drift correction; Kalman keeps its velocity)."""
        self.tracker.init(image, box)

    def coast(self, dt: float) -> np.ndarray | None:
        """Prediction only (target not observed)."""
        return self.kalman.predict(dt)


@dataclass(frozen=True)
class StepResult:
    """One pipeline step. ``box``: target box [cx, cy, w, h] px when observed (TRACK),
    else None; ``predicted_box``: Kalman box (None before the first detection);
    ``action``: (4,) per CONVENTIONS.md; ``events``: phase transitions of this step.
    In PREDICT/PLAN with world-frame coasting, ``predicted_box`` is that prediction projected."""

    phase: Phase
    box: np.ndarray | None
    confidence: float
    action: np.ndarray
    events: list[Transition]
    predicted_box: np.ndarray | None
    similarity: float | None = None
    ema: UpdateDecision | None = None
    n_candidates: int = 0
    snapped: bool = False          # the tracker was re-initialised on a matched candidate (drift)
    plan_box: np.ndarray | None = None  # PREDICT/PLAN with world-frame coasting: the box the planner
    #                                     is conditioned on (PipelineConfig.plan_box_lead and
    #                                     plan_box_scale), else None


class OAVATPipeline:
    """Lock-step OA-VAT: ``step(image_rgb, stamp, aux=None) -> StepResult``.

    ``stamp``: monotonic seconds of the frame (dt = difference to the previous
    step; ValueError if it goes backwards). Blocking, CPU; cost dominated by the
    segmenter and the descriptor.
    """

    def __init__(self, config: PipelineConfig, prototype: Prototype, segmenter: Segmenter,
                 descriptor: Descriptor, planner: Planner | None = None) -> None:
        self.config = config
        self.detection = DetectionStage(segmenter, descriptor, prototype, config.eta_s, config.ema,
                                        config.distractors)
        self.tracking = TrackingStage(config.tracker, config.kalman)
        self.tracking.tracker.appearance = self._appearance
        self.state = TrackStateMachine(config.state)
        self.controller = FollowController(config.follow)
        self.planner = planner
        self._last_stamp: float | None = None
        self._frame_det: Detections | None = None
        self._frame_sim: float | None = None
        self._n = 0
        self._unassociated = 0
        self._ema_hold_until = -math.inf   # stamp before which the enhancement waits (a crossing)
        self._last_action = np.zeros(4)
        self._flown: np.ndarray | None = None
        self.odometry = Odometry()
        self.ground: GroundTracker | None = None   # made on the first frame (needs the image size)
        self._approach_left: float | None = None   # m still to fly toward the last-seen position (PLAN)
        self.aspect = config.amodal_aspect_init    # w / h of the target's unoccluded box (see amodal_size)
        self.close_look = CloseLook(config.close_look)
        self.trail = TrailFollower(config.trail)
        self.peek = PeekController(config.peek)
        self._peek_box: np.ndarray | None = None    # this step's target instance box, for the peek
        self._peek_expected: np.ndarray | None = None   # ... and the whole box expected before it

    @property
    def phase(self) -> Phase:
        return self.state.phase

    def amodal(self, box: np.ndarray | None) -> np.ndarray | None:
        """[cx, cy, w, h] with a too-narrow width or a too-short height restored from the learnt
        aspect (centre kept); unchanged when ``amodal_size`` is off or the aspect is plausible."""
        if box is None or not self.config.amodal_size:
            return box
        b = np.array(box, dtype=np.float64)
        tol, a = self.config.amodal_tolerance, self.aspect
        if b[2] < a * b[3] / tol:
            b[2] = a * b[3]
        elif self._too_wide(b):
            b[3] = b[2] / a
        return b

    def _too_wide(self, box: np.ndarray) -> bool:
        """Whether ``amodal`` restores this box's height from its width."""
        return self.config.amodal_size and box[2] > self.aspect * box[3] * self.config.amodal_tolerance

    def _bearing_only(self, box: np.ndarray, image_height: int) -> bool:
        """Whether a ground update from ``box`` keeps the filter's range (see wide_box_range)."""
        cfg, ground = self.config, self.ground
        if cfg.wide_box_range != "bearing" or ground is None or not ground.initialized or not self._too_wide(box):
            return False
        if _cut_top_or_bottom(box, image_height):
            return False   # its height is a bound, the width's the better guess
        ratio = self.amodal(box)[3] / ground.box(self.odometry, self.aspect)[3]
        return not 1.0 / cfg.wide_box_max_scale <= ratio <= cfg.wide_box_max_scale

    def _amodal_features(self, image: np.ndarray, det: Detections) -> tuple[Detections, np.ndarray]:
        """(``det`` with the features of height-truncated, masked candidates replaced by those of
        their box extended downward to the learnt aspect (same mask: only visible pixels are
        pooled) when that matches the prototype better, (N,) bool: which were replaced).
        Blocking: one describe per such candidate."""
        feats = det.features
        extended = np.zeros(len(det), dtype=bool)
        h_img = image.shape[0]
        for j, c in enumerate(det.candidates):
            b = c.box
            if c.mask is None or not b[2] > self.aspect * b[3] * self.config.amodal_tolerance:
                continue
            top, h_full = b[1] - b[3] / 2, b[2] / self.aspect
            if top + h_full > h_img and top <= 1.0:
                # cut at the top and the bottom (a person seen from very close by): where the
                # box would start is unknown. Cut at the bottom alone, the extension may run past
                # the image: the descriptor's stripes follow the extended box there.
                continue
            ext = Candidate(np.array([b[0], top + h_full / 2, b[2], h_full]), c.mask)
            try:
                f = self.detection.descriptor.describe(image, [ext])[0]
            except ValueError:
                continue
            if self.detection.similarity(f) > self.detection.similarity(feats[j]):
                feats = feats.copy() if feats is det.features else feats
                feats[j], extended[j] = f, True
        return (det if feats is det.features else Detections(det.candidates, feats)), extended

    def _reachable(self, ground: GroundTracker, box: np.ndarray) -> bool:
        """The reach gate for one candidate box (its amodal box; cut by the image's top or bottom
        edge, its range is only an upper bound); True before any sighting."""
        cut = self.config.reach_cut_boxes and _cut_top_or_bottom(box, ground.camera.height)
        return ground.reachable(self.amodal(box), self.odometry, self.config.reach_speed_mps, cut=cut)

    def _learn_aspect(self, det: Detections, j: int, image_size: tuple[int, int]) -> None:
        """Update the aspect from instance j when it is clean: not cut by the border of the
        (W, H) image, not overlapping another instance and (``amodal_aspect_gated``) of an
        aspect within ``amodal_tolerance`` of the current estimate (then its box is the whole person)."""
        b = det.boxes[j]
        others = np.delete(det.boxes, j, axis=0)
        if len(others) and _max_overlap_either(b, others) > 0.0:
            return
        x1, y1, x2, y2 = xywh_to_xyxy(b)
        if x1 <= 1 or y1 <= 1 or x2 >= image_size[0] - 1 or y2 >= image_size[1] - 1:
            return
        cfg = self.config
        ratio = b[2] / b[3]
        if cfg.amodal_aspect_gated and not self.aspect / cfg.amodal_tolerance <= ratio <= self.aspect * cfg.amodal_tolerance:
            return   # cut by something that is not a segmented instance (an obstacle), or not the whole body
        r = cfg.amodal_aspect_rate
        self.aspect = float(np.clip((1 - r) * self.aspect + r * ratio, 0.1, 3.0))

    def _ground_for(self, image: np.ndarray) -> GroundTracker | None:
        """The world-frame coasting filter (None when off; see PipelineConfig.ground_coast)."""
        cfg = self.config
        if not cfg.ground_coast or cfg.camera_hfov_deg <= 0 or cfg.kalman.mode == "none":
            return None
        h, w = image.shape[:2]
        if self.ground is None or (self.ground.camera.width, self.ground.camera.height) != (w, h):
            mode = "linear" if cfg.kalman.mode == "linear" else "confidence"
            gcfg = dataclasses.replace(cfg.ground, mode=mode, lam=cfg.kalman.lam, gamma=cfg.kalman.gamma)
            self.ground = GroundTracker(camera_from_hfov(w, h, cfg.camera_hfov_deg), gcfg)
        return self.ground

    def _appearance(self, image: np.ndarray, box: np.ndarray) -> float:
        feat, _ = self.detection.target_feature(image, self._frame_det, box, self.config.overlap_iou)
        self._frame_sim = self.detection.similarity(feat)
        return self._frame_sim

    def step(self, image_rgb: np.ndarray, stamp: float, aux: Any = None, *,
             detections: "Detections | None | object" = _DETECT,
             executed_action: np.ndarray | None = None) -> StepResult:
        """One frame. By default Seg + Desc run here (lock-step). A caller that detects elsewhere
        (the service's detection worker) passes ``detections``: the frame's candidates and
        features, or None when no detection is available for this frame (tracker only, as
        between detector frames). ``executed_action`` (4,): the command actually flown since
        the previous frame, for the ego-motion compensation (yaw in the image, dead reckoning
        for the world-frame coasting). Default: our own previous action."""
        validate_image(image_rgb)
        stamp = float(stamp)
        if not math.isfinite(stamp):
            raise ValueError(f"stamp must be finite, got {stamp!r}")
        if self._last_stamp is not None and stamp < self._last_stamp:
            raise ValueError(f"stamp went backwards: {stamp} < {self._last_stamp}")
        dt = 0.0 if self._last_stamp is None else stamp - self._last_stamp
        self._last_stamp = stamp
        self._n += 1
        cfg = self.config
        phase = self.state.phase
        self._flown = None   # the vehicle's report of this step's motion, for the path follower
        if executed_action is not None:
            self._flown = validate_action(executed_action, "executed_action")
            self._last_action = self._flown.copy()
        ground = self._ground_for(image_rgb)
        # with the world-frame reach gate on, a candidate larger than expected (the target come
        # nearer, or a nearer person) is judged by where it stands, not refused for its size
        reach_on = ground is not None and math.isfinite(cfg.reach_speed_mps)
        if ground is not None:
            self.odometry.advance(self._last_action, dt)
            ground.predict(dt, coasting=phase != Phase.TRACK)
        det: Detections | None = None
        if detections is not _DETECT:
            det = detections  # type: ignore[assignment]
        elif phase != Phase.TRACK or (self._n % cfg.detect_every == 0):
            det = self.detection.detect(image_rgb, aux)
        self._frame_det, self._frame_sim = det, None
        self._peek_box = None
        self._peek_expected = None   # the whole box the world-frame filter expects, before this frame corrects it
        if cfg.peek.enabled and ground is not None and ground.initialized:
            self._peek_expected = ground.box(self.odometry, self.aspect)
        if cfg.amodal_features and phase == Phase.TRACK and det is not None and len(det):
            # the tracker's appearance term judges a target half hidden by a car on its visible
            # part too (else a re-acquisition from the amodal feature drops back to PREDICT);
            # the prototype enhancement keeps the segment's own feature
            self._frame_det, _ = self._amodal_features(image_rgb, det)
        yaw_shift_px = 0.0
        if cfg.camera_hfov_deg > 0 and dt > 0 and self._last_action[3] != 0.0:
            # the drone turned by yaw_rate * dt since the last frame (our own command): everything,
            # the target included, moved the other way in the image; the Kalman filter models the
            # target's motion, not the camera's, so move its box (TRACK and coasting alike)
            fx = 0.5 * image_rgb.shape[1] / math.tan(math.radians(cfg.camera_hfov_deg) / 2)
            yaw_shift_px = -fx * math.tan(self._last_action[3] * dt)
            if self.tracking.kalman.initialized:
                self.tracking.kalman.shift(yaw_shift_px)
        events: list[Transition] = []
        box_out, conf, sim, ema = None, 0.0, None, None
        bearing_only = False   # this step's box gives a bearing only: the controller keeps the filter's range

        snapped = False
        self.detection.distractors.expire(stamp)
        img_size = (image_rgb.shape[1], image_rgb.shape[0])
        whole = None if det is None else whole_views(det.boxes, img_size, self.aspect,
                                                     cfg.distractors.aspect_tolerance)
        if phase == Phase.TRACK:
            known = self.detection.known_distractors(det, whole)   # (N,) bool: remembered look-alikes
            z, conf = self.tracking.measure(image_rgb, dt)
            sim = self._frame_sim
            if cfg.snap and det is not None and len(det) and iou_matrix(z, det.boxes)[0].max() < cfg.overlap_iou:
                # the tracker box sits on no candidate: if the prototype clearly matches one
                # nearby, the correlation filter drifted -> re-initialise it there
                res = self.detection.match(det, near=z, radius=cfg.redetect_radius, local_only=True,
                                           allowed=~known)
                ok = res.index is not None and iou_matrix(z, det.boxes[res.index])[0, 0] >= cfg.snap_min_iou \
                    and _scale_ok(det.boxes[res.index], z, cfg.redetect_max_scale, reach_on)
                if ok:  # clear winner over *every* other candidate of the frame, not just the local ones
                    others = np.delete(res.scores, res.index)
                    ok = others.size == 0 or res.scores[res.index] - others.max() >= cfg.ema.min_margin
                if ok:
                    z = det.candidates[res.index].box.copy()
                    sim = float(res.scores[res.index])
                    conf = self._similarity_confidence(sim)
                    self.tracking.snap(image_rgb, z)
                    snapped = True
            j = None
            if det is not None and len(det) and math.isfinite(cfg.switch_margin):
                # re-identification while tracking: a confident correlation filter can sit on a
                # look-alike (after an occlusion or a crossing) while the target, clearly the better
                # match to the prototype, is in view -> re-acquire on it (tracker and Kalman)
                ious = iou_matrix(z, det.boxes)[0]
                jt = int(np.argmax(ious)) if ious.max() >= cfg.overlap_iou else None
                s_all = cosine_similarity(self.detection.prototype, det.features)
                k = int(np.argmax(np.where(known, -np.inf, s_all)))
                # compared with the associated instance, else with the raw tracker box (see
                # switch_requires_instance), and only to a candidate of plausible size
                s_tracked = float(s_all[jt]) if jt is not None else (sim if sim is not None else 0.0)
                # with no instance under the tracker box the target has just gone (behind something):
                # the candidate must be where it could have walked since its last sighting
                reach_ok = jt is not None or not reach_on or self._reachable(ground, det.boxes[k])
                if (jt is not None or not cfg.switch_requires_instance) and k != jt and not known[k] \
                        and s_all[k] > cfg.eta_s \
                        and s_all[k] - s_tracked >= cfg.switch_margin \
                        and _scale_ok(det.boxes[k], z, cfg.redetect_max_scale, reach_on) and reach_ok:
                    z = det.candidates[k].box.copy()
                    sim = float(s_all[k])
                    self.tracking.acquire(image_rgb, z)
                    conf = self._similarity_confidence(sim)
                    snapped = True
                elif jt is not None and math.isfinite(cfg.anchor_switch_margin):
                    k = self._anchor_switch(det, jt, known, z, reach_on)
                    if k is not None:
                        self.detection.updater.set_vector(self.detection.updater.anchor)
                        z = det.candidates[k].box.copy()
                        sim = self.detection.similarity(det.features[k])
                        self.tracking.acquire(image_rgb, z)
                        conf = self._similarity_confidence(sim)
                        snapped = True
            if det is not None:
                ious = iou_matrix(z, det.boxes)[0] if len(det) else np.zeros(0)
                j = int(np.argmax(ious)) if ious.size and ious.max() >= cfg.overlap_iou else None
                self._unassociated = 0 if j is not None else self._unassociated + 1
                if j is not None and not snapped and (cfg.measure_with_segment or cfg.size_from_instance):
                    others = np.delete(det.boxes, j, axis=0)
                    if not len(others) or _max_overlap_either(det.boxes[j], others) <= cfg.ema.max_overlap:
                        # the instance mask localises the target better than the filter, whose
                        # scale lags when the distance changes (a walker coming at the drone kept
                        # a box of constant height, read as "not nearer", and the drone ran into
                        # it); keep the filter, move its box -- all of it, or only its size
                        inst = det.candidates[j].box
                        z = inst.copy() if cfg.measure_with_segment else np.concatenate([z[:2], inst[2:]])
                        self.tracking.tracker.relocate(z)
                if self._unassociated >= cfg.max_unassociated:
                    # the segmenter has not seen an instance under the tracker box for a while:
                    # the filter is locked on background (a pole, a wall) however sharp its peak
                    conf = min(conf, 0.5 * cfg.eta_c)
                if j is not None and known[j]:
                    # the tracker box sits on someone seen beside the target before: it drifted
                    # onto a look-alike (the target went behind someone) -> lost, re-detect
                    conf = min(conf, 0.5 * cfg.eta_c)
            confident = conf >= cfg.eta_c
            if confident and j is not None:
                self.detection.learn_distractors(det, j, stamp, whole)
            if confident:
                self.tracking.correct(z, conf)
                if ground is not None:
                    # the segmented instance under the tracker box localises the target better
                    # than the correlation filter's box (simulator: range error rms 0.28 vs 0.44 m)
                    zg = det.boxes[j] if (j is not None and cfg.ground_from_instance) else z
                    bearing_only = self._bearing_only(zg, image_rgb.shape[0])
                    ground.update(self.amodal(zg), conf, self.odometry, bearing_only=bearing_only)
                    self.trail.add(ground.position)
                if j is not None:   # gated: enhance only from a segmented instance, never a raw box
                    self._peek_box = det.candidates[j].box
                    if self._crossing(det, j):
                        self._ema_hold_until = stamp + cfg.ema_hold_after_crossing_s
                    if stamp < self._ema_hold_until:
                        ema = UpdateDecision(False, "crossing", float("nan"))
                    else:
                        ema = self.detection.enhance(det.features[j], det, z, j)
                    self._learn_aspect(det, j, (image_rgb.shape[1], image_rgb.shape[0]))
                elif det is not None and cfg.ema.gated:
                    ema = UpdateDecision(False, "no_candidate", float("nan"))
                else:               # the paper's rule: the tracker crop, whatever it is
                    feat, _ = self.detection.target_feature(image_rgb, None, z, cfg.overlap_iou)
                    ema = self.detection.enhance(feat, det, z, None)
                box_out = self.tracking.kalman.box
            events += self.state.step(confident=confident)
        else:
            predicted = self.tracking.coast(dt) if self.tracking.kalman.initialized else None
            if predicted is not None and math.isfinite(cfg.coast_velocity_tau_s):
                self.tracking.kalman.damp_velocity(math.exp(-dt / cfg.coast_velocity_tau_s))
            if ground is not None and ground.initialized and phase != Phase.DETECT:
                predicted = ground.box(self.odometry, self.aspect)
            res = None
            if det is not None and len(det):
                if cfg.amodal_features and phase != Phase.DETECT:
                    det, extended = self._amodal_features(image_rgb, det)
                    if whole is not None:
                        whole = whole & ~extended   # described on an extended box: a partial view, never vetoed
                allowed = None
                if predicted is not None and phase == Phase.PREDICT and math.isfinite(cfg.redetect_max_scale):
                    # shortly after a loss the target cannot have changed size much: a fragment
                    # (a head above a car, an arm past a wall) or a person much nearer / farther
                    # is not it, and following its small box would make the drone charge
                    ref = self.amodal(predicted)
                    allowed = np.array([_scale_ok(self.amodal(b) if cfg.amodal_features else b, ref,
                                                  cfg.redetect_max_scale, reach_on) for b in det.boxes])
                if reach_on and phase != Phase.DETECT:
                    # nobody walks faster than reach_speed_mps: a look-alike farther from where the
                    # target was last seen than it could have walked since is not the target
                    reach = np.array([self._reachable(ground, b) for b in det.boxes])
                    allowed = reach if allowed is None else allowed & reach
                known = self.detection.known_distractors(det, whole)   # on the (amodal) features matched
                # the close look takes a person nearer than the prediction (no size gate)
                look_ok = reach & ~known if reach_on and phase != Phase.DETECT else ~known
                if known.any():
                    allowed = ~known if allowed is None else allowed & ~known
                if predicted is not None:   # near the Kalman prediction first ...
                    res = self.detection.match(det, near=predicted, radius=cfg.redetect_radius, local_only=True,
                                               allowed=allowed)
                if res is None or res.index is None:   # ... then the full frame, only if unambiguous
                    res = self.detection.match(det, allowed=allowed)
                    if res.index is not None and res.margin < cfg.redetect_min_margin:
                        res = MatchResult(None, res.scores, res.margin)
            if phase != Phase.DETECT and (res is None or res.index is None):
                if res is not None:
                    self.close_look.update(det.boxes, res.scores, look_ok, img_size, yaw_shift_px)
                else:   # no detections this frame (none run, or nobody in view): the close look ends
                    self.close_look.update(np.zeros((0, 4)), np.zeros(0), None, img_size)
            if res is not None and res.index is not None:
                cand = det.candidates[res.index]
                self._peek_box = cand.box
                self.tracking.acquire(image_rgb, cand.box)
                self._unassociated = 0
                box_out, sim = cand.box.copy(), float(res.scores[res.index])
                conf = 1.0
                if ground is not None:
                    bearing_only = self._bearing_only(box_out, image_rgb.shape[0])
                    ground.update(self.amodal(box_out), conf, self.odometry, bearing_only=bearing_only)
                    self.trail.add(ground.position)
            events += self.state.step(matched=box_out is not None)
            if self.state.phase == Phase.DETECT and phase != Phase.DETECT:
                self.tracking.kalman.clear()  # gave up: forget the stale prediction
                if ground is not None:
                    ground.clear()
                self.trail.clear()
        if phase == Phase.PLAN and self.state.phase != Phase.PLAN and hasattr(self.planner, "reset"):
            self.planner.reset()   # PLAN ended (re-acquired / gave up): the next PLAN plans afresh
        predicted_box, plan_box = self.tracking.kalman.box, None
        if self.state.phase in (Phase.PREDICT, Phase.PLAN) and ground is not None and ground.initialized:
            predicted_box = ground.box(self.odometry, self.aspect)
            plan_box = ground.box(self.odometry, self.aspect, ground.toward_prediction(cfg.plan_box_lead))
            if plan_box is not None:
                plan_box = scale_box_size(plan_box, cfg.plan_box_scale)
        if self.state.phase != Phase.PLAN:
            self._approach_left = None
        if self.state.phase in (Phase.TRACK, Phase.DETECT):
            self.close_look.reset()
        action = self._act(image_rgb, box_out, predicted_box, dt, plan_box, bearing_only)
        if box_out is None and self.close_look.box is not None:
            action = self.close_look.back_off(action)
        self._last_action = np.asarray(action, dtype=np.float64).copy()
        return StepResult(self.state.phase, box_out, conf, action, events, predicted_box, sim, ema,
                          0 if det is None else len(det), snapped, plan_box)

    def _crossing(self, det: Detections, j: int) -> bool:
        """Whether the tracked instance ``j``'s box overlaps another candidate's beyond the EMA's
        ``max_overlap`` (either covering the other), with the hold after crossings on."""
        if self.config.ema_hold_after_crossing_s <= 0.0 or len(det) < 2:
            return False
        return _max_overlap_either(det.boxes[j], np.delete(det.boxes, j, axis=0)) > self.config.ema.max_overlap

    def _similarity_confidence(self, sim: float) -> float:
        """The confidence of a box re-acquired on a segmented candidate of prototype similarity
        ``sim``: the tracker's appearance range (``DCFConfig.sim_low..sim_high``) mapped to 0..1."""
        t = self.config.tracker
        return float(np.clip((sim - t.sim_low) / (t.sim_high - t.sim_low), 0.0, 1.0))

    def _anchor_switch(self, det: Detections, jt: int, known: np.ndarray, z: np.ndarray, reach_on: bool) -> int | None:
        """The candidate to re-acquire on by the offline prototype (``anchor_switch_margin``), or
        None: the best match to the anchor among those not remembered as look-alikes, above eta_s,
        of plausible size, beating the tracked instance ``jt``'s anchor similarity by the margin."""
        cfg = self.config
        a_all = cosine_similarity(self.detection.updater.anchor, det.features)
        k = int(np.argmax(np.where(known, -np.inf, a_all)))
        if k == jt or known[k] or a_all[k] <= cfg.eta_s or a_all[k] - a_all[jt] < cfg.anchor_switch_margin:
            return None
        return k if _scale_ok(det.boxes[k], z, cfg.redetect_max_scale, reach_on) else None

    def peek_hidden(self, phase: Phase) -> bool | None:
        """Whether the target is partly or wholly hidden this step, as the peek judges it (needs
        ``config.peek.enabled``): in TRACK its instance box against the whole box the world-frame
        filter expected (no instance under the tracker box: hidden), None when no detection ran
        (nothing new); in any other phase True (lost from view). Reads this step's state only."""
        if phase != Phase.TRACK:
            return True
        box, expected = self._peek_box, self._peek_expected
        if box is None and self._frame_det is None:
            return None
        return box is None or expected is None or partly_hidden(box, expected, self.config.peek)

    def _peek_side(self, phase: Phase) -> int | None:
        """The side an obstacle hides the target from this frame (-1 left, +1 right, 0 none), or
        None when there is nothing new to judge it by (see PeekController.update)."""
        ground = self.ground
        if ground is None or not ground.initialized:
            return None
        hidden = self.peek_hidden(phase)
        if hidden is None:
            return None
        cross = cross_speed(ground.position, ground.velocity, np.array([self.odometry.x, self.odometry.y]))
        return hidden_side_from_motion(hidden, cross, self.config.peek)

    def _act(self, image: np.ndarray, box: np.ndarray | None, predicted: np.ndarray | None,
             dt: float, plan_box: np.ndarray | None = None, bearing_only: bool = False) -> np.ndarray:
        """The command for this step; ``bearing_only``: in TRACK, ``box`` gives the target's column
        only and its range comes from the world-frame filter (see wide_box_range)."""
        h, w = image.shape[:2]
        phase = self.state.phase
        box, predicted, plan_box = self.amodal(box), self.amodal(predicted), self.amodal(plan_box)
        if (phase == Phase.TRACK and box is not None) or (phase == Phase.PREDICT and predicted is not None):
            if phase == Phase.TRACK and bearing_only:
                # the box's size is not the target's: follow its bearing at the filter's range
                h_ground = self.ground.box(self.odometry, self.aspect)[3]
                box = np.array([box[0], box[1], self.aspect * h_ground, h_ground])
            action = self.controller.act(box if phase == Phase.TRACK else predicted, (w, h), dt)
            if self.ground is not None and self.ground.initialized:
                action[1] = self.trail.lateral(self.odometry)
            if self.peek.config.enabled:
                cap = max(self.peek.config.speed_mps, abs(action[1]))
                action[1] = float(np.clip(action[1] + self.peek.update(self._peek_side(phase), dt), -cap, cap))
            return action
        self.peek.reset()
        if phase == Phase.PLAN and predicted is not None:
            if self.planner is not None:
                nbox = normalize_box(predicted, w, h)
                kw: dict[str, Any] = {"dt": dt} if getattr(self.planner, "accepts_dt", False) else {}
                if plan_box is not None and getattr(self.planner, "accepts_plan_box", False):
                    kw["plan_box"] = normalize_box(plan_box, w, h)
                if self._flown is not None and getattr(self.planner, "accepts_executed_action", False):
                    kw["executed_action"] = self._flown
                a = self.planner(image, nbox, **kw)
                if a is not None:
                    a = np.asarray(a, dtype=np.float64)
                    if a.shape != (4,) or not np.all(np.isfinite(a)):
                        raise ValueError(f"planner must return a finite (4,) action, got {a!r}")
                    return a
            cfg = self.config
            if cfg.lost_pursuit and self.ground is not None and self.ground.initialized:
                # no plan: keep following the world-frame prediction (it slows to a stop), turned
                # off it by the recovery's scan when it sweeps the pursuit too
                look = getattr(self.planner, "pursuit_look_rad", None)
                if callable(look):
                    predicted = box_turned_by(predicted, float(look()), w, math.radians(cfg.camera_hfov_deg))
                return self.controller.act(predicted, (w, h), dt)
            self.controller.reset()
            ex = float(np.clip((predicted[0] - w / 2) / (w / 2), -1, 1))
            if self._approach_left is None:   # entering PLAN: how far away was the target?
                d = cfg.nominal_distance_m * cfg.follow.desired_height_frac * h / max(float(predicted[3]), 1.0)
                self._approach_left = float(min(max(d - cfg.nominal_distance_m / 2, 0.0), cfg.max_approach_m))
            v = min(cfg.lost_approach_speed, self._approach_left / max(dt, 1e-3)) if dt > 0 else 0.0
            v *= max(0.0, 1.0 - abs(ex))      # turn first when the predicted box is off to the side
            self._approach_left = max(0.0, self._approach_left - v * dt)
            return np.array([v, 0.0, 0.0, cfg.yaw_only_gain * ex])
        return self.controller.act(None, (w, h), dt)


class FanPipeline:
    """Follow-Anything-style baseline: category detection + PID, no instance identity.

    Follows the candidate overlapping the previous target box best (IoU >= 0.3),
    otherwise the largest candidate (ties: the most central). Hovers when none.
    """

    def __init__(self, segmenter: Segmenter, follow: FollowConfig | None = None) -> None:
        self.segmenter = segmenter
        self.controller = FollowController(follow)
        self._prev: np.ndarray | None = None
        self._last_stamp: float | None = None

    def step(self, image_rgb: np.ndarray, stamp: float, aux: Any = None) -> StepResult:
        validate_image(image_rgb)
        stamp = float(stamp)
        dt = 0.0 if self._last_stamp is None else max(stamp - self._last_stamp, 0.0)
        self._last_stamp = stamp
        h, w = image_rgb.shape[:2]
        cands = self.segmenter.segment(image_rgb, aux)
        box = self.select(cands, self._prev, (w, h))
        self._prev = box
        phase = Phase.TRACK if box is not None else Phase.DETECT
        return StepResult(phase, box, 1.0 if box is not None else 0.0, self.controller.act(box, (w, h), dt), [],
                          box, None, None, len(cands))

    @staticmethod
    def select(cands: Sequence[Candidate], prev: np.ndarray | None, size: tuple[int, int]) -> np.ndarray | None:
        if not cands:
            return None
        boxes = np.stack([c.box for c in cands])
        if prev is not None:
            ious = iou_matrix(prev, boxes)[0]
            j = int(np.argmax(ious))
            if ious[j] >= 0.3:
                return boxes[j].copy()
        w, h = size
        area = boxes[:, 2] * boxes[:, 3]
        centrality = -np.hypot(boxes[:, 0] - w / 2, boxes[:, 1] - h / 2)
        j = int(np.lexsort((centrality, area))[-1])
        return boxes[j].copy()
