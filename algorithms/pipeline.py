"""OA-VAT online loop (paper Algorithm 1), lock-step: :class:`OAVATPipeline`.

It composes the separable stages, which the service runs one per process:

- :class:`~algorithms.perception.stage.DetectionStage` (Seg + Desc + Eq. 4 matching + Eq. 5
  enhancement): ``detect(image, aux) -> Detections``, ``match(...)``, ``enhance(...)``.
- :class:`~algorithms.tracking.stage.TrackingStage` (correlation-filter tracker +
  confidence-aware Kalman): ``acquire(image, box)``, ``track(image, dt)``, ``coast(dt)``;
  the life-cycle state machine (:mod:`algorithms.tracking.state_machine`).
- :class:`~algorithms.control.follow.FollowController` and an optional planner hook.

Everything tunable is :class:`~algorithms.pipeline_config.PipelineConfig`; the category-level
baseline is :class:`algorithms.fan.FanPipeline`.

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
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from algorithms.control.close_look import CloseLook
from algorithms.control.follow import FollowController
from algorithms.control.peek import PeekController, cross_speed, hidden_side_from_motion, partly_hidden
from algorithms.control.trail import TrailFollower
from algorithms.perception.descriptor import Descriptor
from algorithms.perception.ema import UpdateDecision
from algorithms.perception.matching import MatchResult, cosine_similarity
from algorithms.perception.prototype import Prototype
from algorithms.perception.segmenter import Segmenter
from algorithms.perception.stage import DetectionStage, Detections, whole_views
from algorithms.pipeline_config import PipelineConfig
from algorithms.planning.recovery import box_turned_by
from algorithms.tracking.ground import GroundTracker, Odometry, camera_from_hfov
from algorithms.tracking.stage import TrackingStage
from algorithms.tracking.state_machine import Phase, Transition, TrackStateMachine
from algorithms.types import (Candidate, cut_top_or_bottom, iou_matrix, max_overlap_either, normalize_box,
                              scale_box_size, scale_ok, validate_action, validate_image, xywh_to_xyxy)

__all__ = ["OAVATPipeline", "StepResult", "Planner"]

_DETECT = object()  # OAVATPipeline.step: "run Seg + Desc here" (the default)

Planner = Callable[[np.ndarray, np.ndarray], "np.ndarray | None"]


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


@dataclass
class _Frame:
    """What one :meth:`OAVATPipeline.step` works on (the first block, set by ``_begin``) and
    what it finds (the rest, filled in by the phase's handler)."""

    image: np.ndarray                 # (H, W, 3) uint8 RGB
    stamp: float                      # s
    dt: float                         # s since the previous step
    ground: GroundTracker | None      # the world-frame filter (None: off)
    reach_on: bool                    # the reach gate applies (world-frame filter on)
    det: Detections | None            # this frame's candidates (None: no detection ran)
    whole: np.ndarray | None          # (N,) bool: candidates that are whole views (see whole_views)
    img_size: tuple[int, int]         # (W, H) px
    yaw_shift_px: float               # the image's shift by our own yaw since the last frame
    z: np.ndarray | None = None       # TRACK: the tracker's measurement, as snapped / re-sized
    box: np.ndarray | None = None     # the target's box when observed (the result's ``box``)
    conf: float = 0.0
    sim: float | None = None
    ema: UpdateDecision | None = None
    snapped: bool = False
    bearing_only: bool = False        # the box gives a bearing only: the controller keeps the filter's range
    events: list[Transition] = field(default_factory=list)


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
        if cut_top_or_bottom(box, image_height):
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
        cut = self.config.reach_cut_boxes and cut_top_or_bottom(box, ground.camera.height)
        return ground.reachable(self.amodal(box), self.odometry, self.config.reach_speed_mps, cut=cut)

    def _learn_aspect(self, det: Detections, j: int, image_size: tuple[int, int]) -> None:
        """Update the aspect from instance j when it is clean: not cut by the border of the
        (W, H) image, not overlapping another instance and (``amodal_aspect_gated``) of an
        aspect within ``amodal_tolerance`` of the current estimate (then its box is the whole person)."""
        b = det.boxes[j]
        others = np.delete(det.boxes, j, axis=0)
        if len(others) and max_overlap_either(b, others) > 0.0:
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
        phase = self.state.phase
        f = self._begin(image_rgb, stamp, aux, detections, executed_action, phase)
        if phase == Phase.TRACK:
            self._track(f)
        else:
            self._recover(f, phase)
        return self._finish(f, phase)

    def _begin(self, image_rgb: np.ndarray, stamp: float, aux: Any, detections: Any,
               executed_action: np.ndarray | None, phase: Phase) -> _Frame:
        """Validate the frame, advance the clocks, the dead reckoning and the world-frame
        prediction, detect (unless given or skipped) and compensate the Kalman box for our yaw."""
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
        self.detection.distractors.expire(stamp)
        img_size = (image_rgb.shape[1], image_rgb.shape[0])
        whole = None if det is None else whole_views(det.boxes, img_size, self.aspect,
                                                     cfg.distractors.aspect_tolerance)
        return _Frame(image_rgb, stamp, dt, ground, reach_on, det, whole, img_size, yaw_shift_px)

    def _track(self, f: _Frame) -> None:
        """TRACK: tracker update, drift snap, re-identification, association with an instance,
        and on a confident box the Kalman / world-frame correction and the gated enhancement."""
        cfg = self.config
        known = self.detection.known_distractors(f.det, f.whole)   # (N,) bool: remembered look-alikes
        f.z, f.conf = self.tracking.measure(f.image, f.dt)
        f.sim = self._frame_sim
        if cfg.snap and f.det is not None and len(f.det) and iou_matrix(f.z, f.det.boxes)[0].max() < cfg.overlap_iou:
            self._snap_drifted(f, known)
        if f.det is not None and len(f.det) and math.isfinite(cfg.switch_margin):
            self._reidentify(f, known)
        j = self._associate(f, known) if f.det is not None else None
        confident = f.conf >= cfg.eta_c
        if confident and j is not None:
            self.detection.learn_distractors(f.det, j, f.stamp, f.whole)
        if confident:
            self._correct(f, j)
        f.events += self.state.step(confident=confident)

    def _snap_drifted(self, f: _Frame, known: np.ndarray) -> None:
        """The tracker box sits on no candidate: if the prototype clearly matches one nearby, the
        correlation filter drifted -> re-initialise it there (the Kalman filter keeps its velocity)."""
        cfg, det, z = self.config, f.det, f.z
        res = self.detection.match(det, near=z, radius=cfg.redetect_radius, local_only=True, allowed=~known)
        ok = res.index is not None and iou_matrix(z, det.boxes[res.index])[0, 0] >= cfg.snap_min_iou \
            and scale_ok(det.boxes[res.index], z, cfg.redetect_max_scale, f.reach_on)
        if ok:  # clear winner over *every* other candidate of the frame, not just the local ones
            others = np.delete(res.scores, res.index)
            ok = others.size == 0 or res.scores[res.index] - others.max() >= cfg.ema.min_margin
        if ok:
            f.z = det.candidates[res.index].box.copy()
            f.sim = float(res.scores[res.index])
            f.conf = self._similarity_confidence(f.sim)
            self.tracking.snap(f.image, f.z)
            f.snapped = True

    def _reidentify(self, f: _Frame, known: np.ndarray) -> None:
        """Re-identification while tracking: a confident correlation filter can sit on a
        look-alike (after an occlusion or a crossing) while the target, clearly the better match
        to the prototype, is in view -> re-acquire on it (tracker and Kalman); with
        ``anchor_switch_margin`` set, the same by the offline prototype."""
        cfg, det, z = self.config, f.det, f.z
        ious = iou_matrix(z, det.boxes)[0]
        jt = int(np.argmax(ious)) if ious.max() >= cfg.overlap_iou else None
        s_all = cosine_similarity(self.detection.prototype, det.features)
        k = int(np.argmax(np.where(known, -np.inf, s_all)))
        # compared with the associated instance, else with the raw tracker box (see
        # switch_requires_instance), and only to a candidate of plausible size
        s_tracked = float(s_all[jt]) if jt is not None else (f.sim if f.sim is not None else 0.0)
        # with no instance under the tracker box the target has just gone (behind something):
        # the candidate must be where it could have walked since its last sighting
        reach_ok = jt is not None or not f.reach_on or self._reachable(f.ground, det.boxes[k])
        if (jt is not None or not cfg.switch_requires_instance) and k != jt and not known[k] \
                and s_all[k] > cfg.eta_s \
                and s_all[k] - s_tracked >= cfg.switch_margin \
                and scale_ok(det.boxes[k], z, cfg.redetect_max_scale, f.reach_on) and reach_ok:
            self._reacquire(f, k, float(s_all[k]))
        elif jt is not None and math.isfinite(cfg.anchor_switch_margin):
            k = self._anchor_switch(det, jt, known, z, f.reach_on)
            if k is not None:
                self.detection.updater.set_vector(self.detection.updater.anchor)
                self._reacquire(f, k, self.detection.similarity(det.features[k]))

    def _reacquire(self, f: _Frame, k: int, sim: float) -> None:
        """Re-initialise tracker and Kalman on candidate ``k`` of prototype similarity ``sim``."""
        f.z = f.det.candidates[k].box.copy()
        f.sim = sim
        self.tracking.acquire(f.image, f.z)
        f.conf = self._similarity_confidence(sim)
        f.snapped = True

    def _associate(self, f: _Frame, known: np.ndarray) -> int | None:
        """The instance under the tracker box (IoU >= overlap_iou), or None; its size corrects the
        box (``size_from_instance``), and the confidence is capped below eta_c when no instance
        has been under the box for ``max_unassociated`` detector frames or the instance is a
        remembered look-alike."""
        cfg, det = self.config, f.det
        ious = iou_matrix(f.z, det.boxes)[0] if len(det) else np.zeros(0)
        j = int(np.argmax(ious)) if ious.size and ious.max() >= cfg.overlap_iou else None
        self._unassociated = 0 if j is not None else self._unassociated + 1
        if j is not None and not f.snapped and (cfg.measure_with_segment or cfg.size_from_instance):
            others = np.delete(det.boxes, j, axis=0)
            if not len(others) or max_overlap_either(det.boxes[j], others) <= cfg.ema.max_overlap:
                # the instance mask localises the target better than the filter, whose
                # scale lags when the distance changes (a walker coming at the drone kept
                # a box of constant height, read as "not nearer", and the drone ran into
                # it); keep the filter, move its box -- all of it, or only its size
                inst = det.candidates[j].box
                f.z = inst.copy() if cfg.measure_with_segment else np.concatenate([f.z[:2], inst[2:]])
                self.tracking.tracker.relocate(f.z)
        if self._unassociated >= cfg.max_unassociated:
            # the segmenter has not seen an instance under the tracker box for a while:
            # the filter is locked on background (a pole, a wall) however sharp its peak
            f.conf = min(f.conf, 0.5 * cfg.eta_c)
        if j is not None and known[j]:
            # the tracker box sits on someone seen beside the target before: it drifted
            # onto a look-alike (the target went behind someone) -> lost, re-detect
            f.conf = min(f.conf, 0.5 * cfg.eta_c)
        return j

    def _correct(self, f: _Frame, j: int | None) -> None:
        """A confident TRACK box ``f.z`` (instance ``j`` under it, or None): Kalman and world-frame
        corrections, the gated prototype enhancement and the aspect."""
        cfg, det, z, conf, ground = self.config, f.det, f.z, f.conf, f.ground
        self.tracking.correct(z, conf)
        if ground is not None:
            # the segmented instance under the tracker box localises the target better
            # than the correlation filter's box (simulator: range error rms 0.28 vs 0.44 m)
            zg = det.boxes[j] if (j is not None and cfg.ground_from_instance) else z
            f.bearing_only = self._bearing_only(zg, f.image.shape[0])
            ground.update(self.amodal(zg), conf, self.odometry, bearing_only=f.bearing_only)
            self.trail.add(ground.position)
        if j is not None:   # gated: enhance only from a segmented instance, never a raw box
            self._peek_box = det.candidates[j].box
            if self._crossing(det, j):
                self._ema_hold_until = f.stamp + cfg.ema_hold_after_crossing_s
            if f.stamp < self._ema_hold_until:
                f.ema = UpdateDecision(False, "crossing", float("nan"))
            else:
                f.ema = self.detection.enhance(det.features[j], det, z, j)
            self._learn_aspect(det, j, f.img_size)
        elif cfg.ema.gated:   # no instance under the box, or no detection this frame (detect_every)
            f.ema = UpdateDecision(False, "no_candidate" if det is not None else "no_detection", float("nan"))
        else:               # the paper's rule: the tracker crop, whatever it is
            feat, _ = self.detection.target_feature(f.image, None, z, cfg.overlap_iou)
            f.ema = self.detection.enhance(feat, det, z, None)
        f.box = self.tracking.kalman.box

    def _recover(self, f: _Frame, phase: Phase) -> None:
        """DETECT / PREDICT / PLAN: coast the prediction, re-detect (near it first), re-acquire on
        a match; a DETECT reached from a loss forgets the stale prediction."""
        cfg, ground = self.config, f.ground
        predicted = self.tracking.coast(f.dt) if self.tracking.kalman.initialized else None
        if predicted is not None and math.isfinite(cfg.coast_velocity_tau_s):
            self.tracking.kalman.damp_velocity(math.exp(-f.dt / cfg.coast_velocity_tau_s))
        if ground is not None and ground.initialized and phase != Phase.DETECT:
            predicted = ground.box(self.odometry, self.aspect)
        det, res, look_ok = f.det, None, None
        if det is not None and len(det):
            det, res, look_ok = self._redetect(f, phase, predicted)
        if phase != Phase.DETECT and (res is None or res.index is None):
            if res is not None:
                self.close_look.update(det.boxes, res.scores, look_ok, f.img_size, f.yaw_shift_px)
            else:   # no detections this frame (none run, or nobody in view): the close look ends
                self.close_look.update(np.zeros((0, 4)), np.zeros(0), None, f.img_size)
        if res is not None and res.index is not None:
            cand = det.candidates[res.index]
            self._peek_box = cand.box
            self.tracking.acquire(f.image, cand.box)
            self._unassociated = 0
            f.box, f.sim = cand.box.copy(), float(res.scores[res.index])
            f.conf = 1.0
            if ground is not None:
                f.bearing_only = self._bearing_only(f.box, f.image.shape[0])
                ground.update(self.amodal(f.box), f.conf, self.odometry, bearing_only=f.bearing_only)
                self.trail.add(ground.position)
        f.events += self.state.step(matched=f.box is not None)
        if self.state.phase == Phase.DETECT and phase != Phase.DETECT:
            self.tracking.kalman.clear()  # gave up: forget the stale prediction
            if ground is not None:
                ground.clear()
            self.trail.clear()

    def _redetect(self, f: _Frame, phase: Phase, predicted: np.ndarray | None
                  ) -> tuple[Detections, MatchResult, np.ndarray]:
        """Prototype matching over ``f.det`` (non-empty) outside TRACK, near ``predicted`` first,
        among the candidates the gates allow. Returns the detections as matched (amodal features
        in), the match and (N,) bool: the candidates the close look may judge."""
        cfg = self.config
        det, whole = f.det, f.whole
        if cfg.amodal_features and phase != Phase.DETECT:
            det, extended = self._amodal_features(f.image, det)
            if whole is not None:
                whole = whole & ~extended   # described on an extended box: a partial view, never vetoed
        allowed = None
        if predicted is not None and phase == Phase.PREDICT and math.isfinite(cfg.redetect_max_scale):
            # shortly after a loss the target cannot have changed size much: a fragment
            # (a head above a car, an arm past a wall) or a person much nearer / farther
            # is not it, and following its small box would make the drone charge
            ref = self.amodal(predicted)
            allowed = np.array([scale_ok(self.amodal(b) if cfg.amodal_features else b, ref,
                                         cfg.redetect_max_scale, f.reach_on) for b in det.boxes])
        reach = None
        if f.reach_on and phase != Phase.DETECT:
            # nobody walks faster than reach_speed_mps: a look-alike farther from where the
            # target was last seen than it could have walked since is not the target
            reach = np.array([self._reachable(f.ground, b) for b in det.boxes])
            allowed = reach if allowed is None else allowed & reach
        known = self.detection.known_distractors(det, whole)   # on the (amodal) features matched
        # the close look takes a person nearer than the prediction (no size gate)
        look_ok = reach & ~known if reach is not None else ~known
        if known.any():
            allowed = ~known if allowed is None else allowed & ~known
        res = None
        if predicted is not None:   # near the Kalman prediction first ...
            res = self.detection.match(det, near=predicted, radius=cfg.redetect_radius, local_only=True,
                                       allowed=allowed)
        if res is None or res.index is None:   # ... then the full frame, only if unambiguous
            res = self.detection.match(det, allowed=allowed)
            if res.index is not None and res.margin < cfg.redetect_min_margin:
                res = MatchResult(None, res.scores, res.margin)
        return det, res, look_ok

    def _finish(self, f: _Frame, phase: Phase) -> StepResult:
        """The boxes for the controller and the planner, this step's command, the result."""
        cfg, ground = self.config, f.ground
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
        action = self._act(f.image, f.box, predicted_box, f.dt, plan_box, f.bearing_only)
        if f.box is None and self.close_look.box is not None:
            action = self.close_look.back_off(action)
        self._last_action = np.asarray(action, dtype=np.float64).copy()
        return StepResult(self.state.phase, f.box, f.conf, action, f.events, predicted_box, f.sim, f.ema,
                          0 if f.det is None else len(f.det), f.snapped, plan_box)

    def _crossing(self, det: Detections, j: int) -> bool:
        """Whether the tracked instance ``j``'s box overlaps another candidate's beyond the EMA's
        ``max_overlap`` (either covering the other), with the hold after crossings on."""
        if self.config.ema_hold_after_crossing_s <= 0.0 or len(det) < 2:
            return False
        return max_overlap_either(det.boxes[j], np.delete(det.boxes, j, axis=0)) > self.config.ema.max_overlap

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
        return k if scale_ok(det.boxes[k], z, cfg.redetect_max_scale, reach_on) else None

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
                    # the planner flies: the box PIDs start afresh on re-acquisition (no integral,
                    # derivative or slew base from before the loss; FollowController's promise)
                    self.controller.reset()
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

