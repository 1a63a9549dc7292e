"""Everything tunable in the OA-VAT online loop (:class:`PipelineConfig`, validated on
construction) and the per-descriptor calibration of its similarity thresholds
(:data:`SIMILARITY_THRESHOLDS`, :func:`calibrated_config`). Pure values, no state.

See algorithms/README.md for where the defaults come from.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from algorithms.control.close_look import CloseLookConfig
from algorithms.control.follow import FollowConfig
from algorithms.control.peek import PeekConfig
from algorithms.control.trail import TrailConfig
from algorithms.perception.distractors import DistractorConfig
from algorithms.perception.ema import EMAConfig
from algorithms.tracking.ground import GroundConfig
from algorithms.tracking.kalman import KalmanConfig
from algorithms.tracking.ortrack import ORTrackConfig
from algorithms.tracking.sot import DCFConfig
from algorithms.tracking.state_machine import StateMachineConfig

__all__ = ["PipelineConfig", "SIMILARITY_THRESHOLDS", "WIDE_BOX_RANGES", "appearance_sim_low", "calibrated_config"]

WIDE_BOX_RANGES = ("height", "bearing")   # PipelineConfig.wide_box_range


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
    # side it walked behind (algorithms/control/peek.py; on by default since session 38: occlusion
    # maps 204 of 270 against 156 without it, distractor maps 156 of 180 against 151)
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


def calibrated_config(config: PipelineConfig, descriptor_name: str) -> PipelineConfig:
    """``config`` with the similarity thresholds calibrated for ``descriptor_name`` (see
    SIMILARITY_THRESHOLDS); unchanged (paper values) for a descriptor without a calibration."""
    t = SIMILARITY_THRESHOLDS.get(descriptor_name)
    if t is None:
        return config
    return _replace(config, eta_s=t["eta_s"], ema=_replace(config.ema, min_similarity=t["min_similarity"],
                                                             min_anchor_similarity=t["min_anchor_similarity"]),
                    tracker=_replace(config.tracker, sim_low=t["tracker_sim_low"], sim_high=t["tracker_sim_high"]))


def _replace(cfg: Any, **kw: Any) -> Any:
    return dataclasses.replace(cfg, **kw)

