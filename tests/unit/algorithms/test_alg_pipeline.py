"""End-to-end lock-step pipeline on synthetic sequences (label-image segmenter + HSV descriptor)."""

import math

import numpy as np
import pytest

from algo_synth import make_sequence, person
from algorithms.perception.descriptor import HSVStripeDescriptor
from algorithms.perception.ema import EMAConfig
from algorithms.perception.prototype import Prototype, build_prototype
from algorithms.perception.segmenter import LabelImageSegmenter
from algorithms.fan import FanPipeline
from algorithms.perception.stage import DetectionStage
from algorithms.pipeline import OAVATPipeline
from algorithms.pipeline_config import PipelineConfig
from algorithms.tracking.kalman import KalmanConfig
from algorithms.tracking.state_machine import Phase, StateMachineConfig
from algorithms.types import iou

SEG, DESC = LabelImageSegmenter(), HSVStripeDescriptor()


@pytest.fixture(scope="module")
def occl():
    return make_sequence(110, occlude=(50, 70), distractor=True)


@pytest.fixture(scope="module")
def cross():
    return make_sequence(110, distractor=True)   # the distractor walks in front of the target (~frame 60-68)


def proto_of(seq, augment=True):
    return build_prototype(seq.reference, SEG, DESC, aux=seq.reference_labels, augment=augment)


def run(p, seq, every=None):
    out = []
    for i, (f, lab) in enumerate(zip(seq.frames, seq.labels)):
        r = p.step(f, i / 30.0, lab)
        out.append(r)
        if every is not None:
            every(i, r)
    return out


def on_target(results, seq):
    return np.array([r.box is not None and iou(r.box, seq.boxes[i]) > 0.5 for i, r in enumerate(results)])


def on_distractor(results, seq):
    return np.array([r.box is not None and iou(r.box, seq.distractor_boxes[i]) > 0.3
                     and iou(r.box, seq.distractor_boxes[i]) > iou(r.box, seq.boxes[i])
                     for i, r in enumerate(results)])


def test_occlusion_cycle(occl):
    planner_calls = []

    def planner(image, nbox):
        planner_calls.append(nbox.copy())
        return np.array([0.1, 0.2, 0.0, 0.0])

    cfg = PipelineConfig(state=StateMachineConfig(plan_after=8))
    res = run(OAVATPipeline(cfg, proto_of(occl), SEG, DESC, planner=planner), occl)
    phases = [r.phase for r in res]
    reasons = [e.reason for r in res for e in r.events]
    assert reasons == ["detected", "low_confidence", "lost_too_long", "reacquired"]
    assert phases[0] == Phase.TRACK and phases[-1] == Phase.TRACK
    lost = [i for i, p in enumerate(phases) if p != Phase.TRACK]
    assert 49 <= lost[0] <= 52 and 69 <= lost[-1] <= 72          # wall frames 50..69
    vis = np.array(occl.visible) > 0.9
    tracked = on_target(res, occl)
    assert tracked[vis].mean() > 0.95
    assert not on_distractor(res, occl).any()
    # in PLAN the planner got the predicted box, normalised, and its action was used
    plan_res = [r for r in res if r.phase == Phase.PLAN]
    assert len(plan_res) == len(planner_calls) > 0
    assert all(0 < b[0] < 1.2 and 0 < b[3] < 1 for b in planner_calls)
    assert all(np.allclose(r.action, [0.1, 0.2, 0, 0]) for r in plan_res)
    # the prediction coasted forward (target walks right) while occluded
    pred = [r.predicted_box[0] for r in res if r.phase != Phase.TRACK]
    assert pred[-1] > pred[0]
    # the prototype was enhanced on visible frames and never while the wall hid the target
    assert any(r.ema is not None and r.ema.applied for r in res)
    assert all(r.ema is None for r in res if r.phase != Phase.TRACK)


def test_no_planner_hovers_and_yaws(occl):
    # lost_approach_speed=0: the original no-planner fallback (hover, yaw toward the prediction)
    cfg = PipelineConfig(state=StateMachineConfig(plan_after=5), lost_approach_speed=0.0)
    res = run(OAVATPipeline(cfg, proto_of(occl), SEG, DESC), occl)
    plan = [r for r in res if r.phase == Phase.PLAN]
    assert plan and all(r.action[0] == r.action[1] == r.action[2] == 0 for r in plan)
    assert all(np.sign(r.action[3]) == np.sign(r.predicted_box[0] - 160) for r in plan)


def test_no_planner_approaches_the_last_seen_position_then_yaws(occl):
    # default (changed deliberately): fly toward where the box put the target, a bounded distance
    cfg = PipelineConfig(state=StateMachineConfig(plan_after=5))
    res = run(OAVATPipeline(cfg, proto_of(occl), SEG, DESC), occl)
    plan = [r for r in res if r.phase == Phase.PLAN]
    assert plan and all(r.action[1] == r.action[2] == 0 for r in plan)
    assert all(0 <= r.action[0] <= cfg.lost_approach_speed for r in plan) and plan[0].action[0] > 0
    assert all(np.sign(r.action[3]) == np.sign(r.predicted_box[0] - 160) for r in plan)
    h = plan[0].predicted_box[3]   # 240 px image: distance ~ 2.5 m * 0.65 * 240 / h, minus 1.25 m
    budget = 2.5 * 0.65 * 240 / h - 1.25
    assert sum(r.action[0] for r in plan) / 30.0 <= budget + 1e-6


def test_crossing_distractor_oavat_vs_fan(cross):
    oavat = run(OAVATPipeline(PipelineConfig(), proto_of(cross), SEG, DESC), cross)
    fan = run(FanPipeline(SEG), cross)
    after = slice(75, 110)   # after the crossing
    assert on_target(oavat, cross)[after].all()
    assert not on_distractor(oavat, cross).any()
    # the category-level baseline hops onto the distractor that walked in front of it
    assert on_distractor(fan, cross)[after].mean() > 0.9
    # gating: while the distractor covers the target, no update is accepted
    refused = [r.ema.reason for r in oavat[58:68] if r.ema is not None and not r.ema.applied]
    assert refused and set(refused) <= {"occluded", "low_margin", "low_similarity"}


def test_ablation_switches(occl):
    proto = proto_of(occl)
    frozen = OAVATPipeline(PipelineConfig(ema=EMAConfig(mode="none")), proto, SEG, DESC)
    run(frozen, occl)
    np.testing.assert_array_equal(frozen.detection.prototype, proto.vector)
    for mode in ("none", "linear"):
        p = OAVATPipeline(PipelineConfig(kalman=KalmanConfig(mode=mode)), proto, SEG, DESC)
        res = run(p, occl)
        assert on_target(res, occl)[:45].mean() > 0.9
    nk = OAVATPipeline(PipelineConfig(kalman=KalmanConfig(mode="none")), proto, SEG, DESC)
    res = run(nk, occl)
    pred = [r.predicted_box[0] for r in res if r.phase == Phase.PREDICT]
    assert pred and max(pred) == min(pred)          # no motion model: the box stays put
    assert not np.allclose(proto_of(occl, augment=False).vector, proto.vector)


def test_larger_distractor_fan_follows_it_oavat_does_not():
    seq = make_sequence(3)
    frame, labels = seq.frames[0].copy(), seq.labels[0].copy()
    big, mask = person(40, 110, (40, 170, 60), (90, 80, 60), seed=5)   # a closer look-alike
    frame[60:170, 220:260][mask] = big[mask]
    labels[60:170, 220:260][mask] = 7
    big_box = np.array([240.0, 115.0, 40.0, 110.0])
    fan, oa = FanPipeline(SEG), OAVATPipeline(PipelineConfig(), proto_of(seq), SEG, DESC)
    for t in (0.0, 1 / 30):   # first step has dt = 0: the PIDs hold 0
        res_fan, res_oa = fan.step(frame, t, labels), oa.step(frame, t, labels)
    assert iou(res_oa.box, seq.boxes[0]) > 0.8
    assert iou(res_fan.box, big_box) > 0.8
    assert res_fan.action[3] > 0 > res_oa.action[3]   # fan turns right to the look-alike, OA-VAT left


def test_pipeline_input_errors(occl):
    p = OAVATPipeline(PipelineConfig(), proto_of(occl), SEG, DESC)
    p.step(occl.frames[0], 1.0, occl.labels[0])
    with pytest.raises(ValueError, match="backwards"):
        p.step(occl.frames[1], 0.5, occl.labels[1])
    bad = Prototype(np.ones(DESC.dim), "dinov3_x")
    with pytest.raises(ValueError, match="descriptor"):
        OAVATPipeline(PipelineConfig(), bad, SEG, DESC)
    with pytest.raises(ValueError, match="eta_c"):
        PipelineConfig(eta_c=1.5)


def test_detection_stage_alone(occl):
    stage = DetectionStage(SEG, DESC, proto_of(occl))
    det = stage.detect(occl.frames[10], occl.labels[10])
    assert len(det) == 2 and det.features.shape == (2, DESC.dim)
    m = stage.match(det)
    assert iou(det.candidates[m.index].box, occl.boxes[10]) > 0.8


def test_split_tracking_worker_with_appearance_scorer(occl):
    """The tracking stage alone (as in a separate worker), fed the prototype from outside."""
    from algorithms.perception.stage import AppearanceScorer
    from algorithms.tracking.stage import TrackingStage
    proto = proto_of(occl)
    stage = TrackingStage()
    scorer = AppearanceScorer(DESC)
    stage.tracker.appearance = scorer
    stage.acquire(occl.frames[0], occl.boxes[0])
    out = stage.track(occl.frames[1], 1 / 30)
    assert out.confidence > 0.8 and scorer(occl.frames[1], out.box) is None   # PSR only so far
    scorer.set_prototype(proto.vector)
    confs = [stage.track(occl.frames[i], 1 / 30).confidence for i in range(2, 56)]
    assert min(confs[:45]) > 0.5 and max(confs[-3:]) < 0.5
    ahead = stage.kalman.extrapolate(0.1)
    assert ahead is not None and ahead[0] > stage.kalman.box[0]       # still moving right
    with pytest.raises(ValueError):
        scorer.set_prototype(np.ones(3))


def test_tracker_on_an_undetected_thing_is_declared_lost(occl):
    """Frames unchanged but the segmenter stops seeing the target (e.g. the filter sits on a
    pole): after max_unassociated frames the pipeline stops trusting the sharp PSR."""
    p = OAVATPipeline(PipelineConfig(max_unassociated=4), proto_of(occl), SEG, DESC)
    res = [p.step(occl.frames[i], i / 30, occl.labels[i]) for i in range(10)]
    assert all(r.phase == Phase.TRACK for r in res)
    empty = np.zeros_like(occl.labels[0])
    res = [p.step(occl.frames[i], i / 30, empty) for i in range(10, 20)]
    phases = [r.phase for r in res]
    assert phases[:3] == [Phase.TRACK] * 3 and phases[3] == Phase.PREDICT
    assert [r.ema.reason for r in res[:3]] == ["no_candidate"] * 3   # never enhanced from a raw box
    assert res[0].confidence > 0.5                                   # the filter itself was still sure


def test_ambiguous_full_frame_detection_waits(occl):
    """Two instances that look the same: no full-frame acquisition (margin < redetect_min_margin)."""
    seq = make_sequence(2)
    frame, labels = seq.frames[0].copy(), seq.labels[0].copy()
    sprite, mask = person(24, 64, (200, 40, 40), (40, 50, 160), seed=1)   # the target's twin
    frame[80:144, 240:264][mask] = sprite[mask]
    labels[80:144, 240:264][mask] = 9
    r = OAVATPipeline(PipelineConfig(redetect_min_margin=0.05), proto_of(seq), SEG, DESC).step(frame, 0.0, labels)
    assert r.phase == Phase.DETECT and r.box is None
    r = OAVATPipeline(PipelineConfig(), proto_of(seq), SEG, DESC).step(frame, 0.0, labels)   # paper: best > eta_s
    assert r.phase == Phase.TRACK


def test_detect_every_skips_the_segmenter_in_track(occl):
    p = OAVATPipeline(PipelineConfig(detect_every=3), proto_of(occl), SEG, DESC)
    res = run(p, occl)
    counts = [r.n_candidates for r in res[1:40]]
    assert 0 in counts and 2 in counts                       # skipped and detection frames
    assert on_target(res, occl)[:45].mean() > 0.9
    # the gated enhancement waits for a detection frame: never a raw tracker crop in between
    skipped = [r for r in res if r.phase == Phase.TRACK and r.n_candidates == 0]
    assert skipped and all(r.ema is not None and not r.ema.applied and r.ema.reason == "no_detection" for r in skipped)
    assert any(r.ema is not None and r.ema.applied for r in res)


class RecordingPlanner:
    """A real Planner interface: records the boxes it is handed, plans ``step_m`` x 1..8 ahead."""

    def __init__(self, step_m: float = 1.0):
        self.boxes, self.step_m = [], step_m

    def plan(self, image, box_norm, seed=None):
        from algorithms.planning.planner import Path
        self.boxes.append(np.asarray(box_norm).copy())
        return Path(np.array([[self.step_m * k, 0.0] for k in range(1, 9)]))


def test_recovery_hook_plans_on_entering_plan_and_follows_with_the_frame_dt(occl):
    from algorithms.planning.recovery import PlanSchedule, RecoveryController

    for face_target in (False, True):
        planner = RecordingPlanner()
        hook = RecoveryController(planner, dt=1.0, schedule=PlanSchedule(replan_every=1000, max_plans=3),
                                  face_target=face_target)
        res = run(OAVATPipeline(PipelineConfig(state=StateMachineConfig(plan_after=5)), proto_of(occl), SEG, DESC,
                                planner=hook), occl)
        plan = [r for r in res if r.phase == Phase.PLAN]
        assert plan and hook.plans_made == 1 and len(planner.boxes) == 1
        b = planner.boxes[0]
        assert b.shape == (4,) and np.all((b > 0) & (b < 1.5))           # a normalised predicted box
        assert all(r.action[0] > 0 for r in plan)                        # following the path forward
        if not face_target:
            assert all(r.action[1] == 0 for r in plan)                   # unicycle: no lateral velocity
        else:   # the camera turns towards where the box puts the target while the path is flown
            look = hook.look_at(b)
            assert np.sign(plan[0].action[3]) == -np.sign(look[1]) or abs(look[1]) < 0.05
        assert not hook._active                                          # reset when PLAN ended


def test_the_planner_is_conditioned_on_the_box_between_the_last_sighting_and_the_prediction(occl):
    from algorithms.planning.recovery import PlanSchedule, RecoveryController
    from algorithms.types import normalize_box

    got = {}
    for lead in (0.0, 0.5, 1.0):
        planner = RecordingPlanner()
        hook = RecoveryController(planner, dt=0.1, schedule=PlanSchedule(replan_every=1000, max_plans=1),
                                  direct_when_clear=False)
        cfg = PipelineConfig(camera_hfov_deg=70.2, plan_box_lead=lead, plan_box_scale=1.0,
                             state=StateMachineConfig(plan_after=5))
        res = run(OAVATPipeline(cfg, proto_of(occl), SEG, DESC, planner=hook), occl)
        first = next(r for r in res if r.phase == Phase.PLAN)   # the frame of the one plan
        assert first.plan_box is not None and len(planner.boxes) == 1
        h, w = occl.frames[0].shape[:2]
        assert planner.boxes[0] == pytest.approx(normalize_box(first.plan_box, w, h))
        if lead == 1.0:   # all the way: the prediction itself
            assert first.plan_box == pytest.approx(first.predicted_box)
        got[lead] = first.plan_box[0]
        assert all(r.plan_box is None for r in res if r.phase == Phase.TRACK)
    # same state at that frame (the lead acts only in PLAN): the box slides along the line from the
    # last sighting to the prediction (the open-loop frames ignore our yaw, so which way is arbitrary)
    assert (got[0.0] - got[0.5]) * (got[0.5] - got[1.0]) > 0 and abs(got[0.0] - got[1.0]) > 5
    with pytest.raises(ValueError, match="plan_box_lead"):
        PipelineConfig(plan_box_lead=1.5)


def test_the_plan_box_scale_shrinks_the_planners_box_about_its_centre_and_nothing_else(occl):
    from algorithms.planning.recovery import PlanSchedule, RecoveryController

    got = {}
    for scale in (1.0, 0.5):
        planner = RecordingPlanner()
        hook = RecoveryController(planner, dt=0.1, schedule=PlanSchedule(replan_every=1000, max_plans=1),
                                  direct_when_clear=False)
        cfg = PipelineConfig(camera_hfov_deg=70.2, plan_box_scale=scale, state=StateMachineConfig(plan_after=5))
        res = run(OAVATPipeline(cfg, proto_of(occl), SEG, DESC, planner=hook), occl)
        got[scale] = next(r for r in res if r.phase == Phase.PLAN), planner.boxes[0]
    (full, seen_full), (half, seen_half) = got[1.0], got[0.5]
    assert half.plan_box[:2] == pytest.approx(full.plan_box[:2])           # same centre
    assert half.plan_box[2:] == pytest.approx(0.5 * full.plan_box[2:])     # half the width and height
    assert seen_half == pytest.approx(seen_full * np.array([1, 1, 0.5, 0.5]))   # what the planner saw
    assert half.predicted_box == pytest.approx(full.predicted_box)         # the prediction is not scaled
    assert half.action == pytest.approx(full.action)                       # (the recording planner ignores its box)
    for bad in (0.0, -0.5, float("nan"), 4.5):
        with pytest.raises(ValueError, match="plan_box_scale"):
            PipelineConfig(plan_box_scale=bad)


def test_recovery_plans_on_the_plan_box_and_faces_the_predicted_box():
    from algorithms.planning.recovery import PlanSchedule, RecoveryController

    img = np.zeros((120, 160, 3), np.uint8)
    predicted, plan_on = np.array([0.8, 0.55, 0.15, 0.5]), np.array([0.2, 0.55, 0.15, 0.5])
    planner = RecordingPlanner(step_m=0.5)
    hook = RecoveryController(planner, dt=0.1, schedule=PlanSchedule(replan_every=1000, max_plans=1),
                              direct_when_clear=False)
    a = hook(img, predicted, plan_box=plan_on)
    assert planner.boxes[0] == pytest.approx(plan_on)
    assert hook.look_at(predicted)[1] < 0 and a[3] > 0   # faces the prediction: right (-y), yaw_rate + = clockwise
    hook.reset()
    hook(img, predicted)   # no plan box: planned on the predicted box
    assert planner.boxes[1] == pytest.approx(predicted)


def test_recovery_follows_the_path_on_the_motion_flown_not_the_commands_sent():
    """A drone held by a wall flew none of its commands: its follower must not think it moved."""
    from algorithms.planning.recovery import PlanSchedule, RecoveryController

    img, box = np.zeros((120, 160, 3), np.uint8), np.array([0.5, 0.55, 0.15, 0.5])
    hooks = {}
    for flown in ("commands", "held", "drift_right"):
        hook = RecoveryController(RecordingPlanner(step_m=0.5), dt=0.1, face_target=False,
                                  schedule=PlanSchedule(replan_every=1000, max_plans=1), direct_when_clear=False)
        a = hook(img, box, executed_action=np.array([9.0, 9.0, 0.0, 0.0]))   # before the plan: ignored
        for _ in range(20):
            motion = {"commands": a, "held": np.zeros(4), "drift_right": np.array([0.0, 0.3, 0.0, 0.0])}[flown]
            a = hook(img, box, executed_action=motion)
        hooks[flown] = hook
    pose = {k: h.follower.pose for k, h in hooks.items()}
    assert pose["commands"][0] > 1.0 and np.allclose(pose["held"], 0.0)   # 4 m path, 2 s at <= 1 m/s
    assert pose["drift_right"][1] == pytest.approx(-0.6) and pose["drift_right"][0] == pytest.approx(0.0)
    # pushed off the path to the right, pure pursuit steers back left (yaw_rate < 0: anticlockwise)
    assert a[3] < 0
    # without a report the follower dead-reckons on its own commands: as if they were flown
    silent = RecoveryController(RecordingPlanner(step_m=0.5), dt=0.1, face_target=False,
                                schedule=PlanSchedule(replan_every=1000, max_plans=1), direct_when_clear=False)
    for _ in range(21):
        silent(img, box)
    assert silent.follower.pose == pytest.approx(pose["commands"])
    with pytest.raises(ValueError, match="executed_action"):
        silent(img, box, executed_action=np.array([np.nan, 0, 0, 0]))


def test_the_pipeline_hands_the_reported_motion_to_the_planner_hook_only_when_it_has_one(occl):
    class Hook:   # the hook interface: records what the pipeline hands it, flies forward
        accepts_dt = accepts_executed_action = True

        def __init__(self):
            self.motions = []

        def __call__(self, image, box_norm, dt=None, executed_action=None):
            self.motions.append(None if executed_action is None else np.asarray(executed_action).copy())
            return np.array([0.5, 0.0, 0.0, 0.0])

    cfg = PipelineConfig(state=StateMachineConfig(plan_after=5))
    reported, silent = Hook(), Hook()
    p = OAVATPipeline(cfg, proto_of(occl), SEG, DESC, planner=reported)
    for i, (f, lab) in enumerate(zip(occl.frames, occl.labels)):
        p.step(f, i / 30.0, lab, executed_action=np.array([0.1, 0.0, 0.0, 0.01 * i]))
    run(OAVATPipeline(cfg, proto_of(occl), SEG, DESC, planner=silent), occl)
    assert reported.motions and all(m is not None and m[0] == 0.1 for m in reported.motions)
    assert silent.motions and all(m is None for m in silent.motions)


def test_motion_model_keeps_the_prediction_on_the_hidden_target(occl):
    """Predicted-box centre error while the wall hides the target (frames 50-69)."""
    proto, err = proto_of(occl), {}
    for mode in ("confidence", "none"):
        res = run(OAVATPipeline(PipelineConfig(kalman=KalmanConfig(mode=mode)), proto, SEG, DESC), occl)
        err[mode] = np.mean([abs(res[i].predicted_box[0] - occl.boxes[i][0]) for i in range(50, 70)])
    assert err["confidence"] < 5.0 < 10.0 < err["none"]   # measured ~1.5 px vs ~18 px


def test_recovery_hands_a_clear_line_back_to_direct_pursuit():
    from algorithms.planning.planner import Path
    from algorithms.planning.recovery import PlanSchedule, RecoveryController

    class CriticPlanner:   # the Planner interface plus the critic's line check, answer scripted
        def __init__(self, clear):
            self.clear, self.plans, self.goals = clear, 0, []

        def plan(self, image, box_norm, seed=None):
            self.plans += 1
            return Path(np.array([[float(k), 0.0] for k in range(1, 9)]))

        def line_clear(self, image, goal):
            self.goals.append(np.asarray(goal))
            return self.clear

    img, box = np.zeros((120, 160, 3), np.uint8), np.array([0.5, 0.55, 0.15, 0.5])
    for clear in (True, False):
        planner = CriticPlanner(clear)
        hook = RecoveryController(planner, dt=0.1, schedule=PlanSchedule(replan_every=3, max_plans=2),
                                  direct_when_clear=True)
        out = [hook(img, box) for _ in range(7)]
        if clear:   # no obstacle predicted: the caller pursues (None) until the schedule gives up
            assert out[:6] == [None] * 6 and planner.plans == 0 and hook.direct_plans == 2
            assert np.array_equal(out[6], np.zeros(4))                  # gave up: hover
            goal, target = planner.goals[0], hook.look_at(box)
            assert np.linalg.norm(target) - np.linalg.norm(goal) == pytest.approx(hook.standoff_m)
        else:
            assert planner.plans == 2 and all(isinstance(a, np.ndarray) for a in out)
        hook.reset()
        assert hook.direct_plans == 0


def test_the_scan_can_swing_the_direct_pursuit_too(occl):
    from algorithms.planning.planner import Path
    from algorithms.planning.recovery import LookScan, PlanSchedule, RecoveryController

    class ClearLine:   # a planner whose critic always sees the line to the target clear
        def plan(self, image, box_norm, seed=None):
            return Path(np.array([[float(k), 0.0] for k in range(1, 9)]))

        def line_clear(self, image, goal):
            return True

    img, box = np.zeros((120, 160, 3), np.uint8), np.array([0.5, 0.55, 0.15, 0.5])
    scan = LookScan(amplitude_deg=30.0, period_s=2.0, delay_s=0.5)
    angles = {}
    for on in (False, True):
        hook = RecoveryController(ClearLine(), dt=0.1, schedule=PlanSchedule(replan_every=5, max_plans=100),
                                  scan=scan, scan_pursuit=on, direct_when_clear=True)
        angles[on] = []
        for _ in range(15):
            assert hook(img, box) is None   # direct pursuit, every frame
            angles[on].append(hook.pursuit_look_rad())
    assert angles[False] == [0.0] * 15
    assert angles[True][:5] == [0.0] * 5                                  # the delay: 0.5 s
    assert angles[True][9] == pytest.approx(math.radians(30.0))           # a quarter period later: full left
    # the pipeline turns its pursuit of the prediction by that angle: left here
    class Swung:
        accepts_dt = True

        def __init__(self, angle):
            self.angle = angle

        def __call__(self, image, box_norm, dt=None):
            return None

        def pursuit_look_rad(self):
            return self.angle

    yaw = {}
    for angle in (0.0, 0.5):
        cfg = PipelineConfig(camera_hfov_deg=70.2, state=StateMachineConfig(plan_after=5))
        res = run(OAVATPipeline(cfg, proto_of(occl), SEG, DESC, planner=Swung(angle)), occl)
        yaw[angle] = np.array([r.action[3] for r in res if r.phase == Phase.PLAN])
    assert len(yaw[0.0]) and np.mean(yaw[0.5][3:]) < np.mean(yaw[0.0][3:]) - 0.1   # yaw_rate + = clockwise


@pytest.mark.parametrize("enabled", [True, False])
def test_trail_following_adds_the_lateral_speed_toward_the_target_path(occl, enabled):
    """With world-frame coasting, TRACK / PREDICT fly sideways toward the point of the target's own
    path the follow distance behind it (algorithms/control/trail.py); off, the lateral speed is 0."""
    from algorithms.control.peek import PeekConfig
    from algorithms.control.trail import TrailConfig

    # the peek's slide (on by default) off, so that the lateral speed is the trail's alone
    cfg = PipelineConfig(camera_hfov_deg=70.2, trail=TrailConfig(enabled=enabled), peek=PeekConfig(enabled=False))
    p = OAVATPipeline(cfg, proto_of(occl), SEG, DESC)
    sideways = []   # (aim's body y m, + = left; the command's v_lateral, + = right) at the command's pose
    orig = p._act

    def act(*a, **k):
        out = orig(*a, **k)
        aim = p.trail.aim()
        if aim is not None and p.phase in (Phase.TRACK, Phase.PREDICT):
            sideways.append((p.odometry.to_body(aim)[1], out[1]))
        return out

    p._act = act
    res = run(p, occl)
    assert len(p.trail) > 10   # the walker's ground points were kept as breadcrumbs
    moved = [(left, v) for left, v in sideways if abs(left) > 0.05]
    assert moved, "the target walked sideways: the aim point should lie off the drone's axis"
    if enabled:
        assert all(v == pytest.approx(-max(-1.0, min(1.0, 1.5 * left))) for left, v in moved)
    else:
        assert all(r.action[1] == 0.0 for r in res)


@pytest.mark.parametrize("enabled", [True, False])
def test_peek_slides_away_from_the_side_the_target_walked_behind(occl, enabled):
    """Lost behind the occluder (PREDICT), the drone slides at the peek's speed away from the side
    the world-frame filter has the target crossing toward (algorithms/control/peek.py); off, 0."""
    from algorithms.control.peek import PeekConfig, cross_speed

    cfg = PipelineConfig(camera_hfov_deg=70.2, peek=PeekConfig(enabled=enabled, speed_mps=0.7))
    p = OAVATPipeline(cfg, proto_of(occl), SEG, DESC)
    lost = []   # (the filter's cross speed, m/s + = right; the command's v_lateral, + = right) in PREDICT
    orig = p._act

    def act(*a, **k):
        out = orig(*a, **k)
        if p.phase == Phase.PREDICT:
            g = p.ground
            lost.append((cross_speed(g.position, g.velocity, np.array([p.odometry.x, p.odometry.y])), out[1]))
        return out

    p._act = act
    res = run(p, occl)
    moving = [(c, v) for c, v in lost if abs(c) >= cfg.peek.min_cross_mps]
    assert moving, "the target walked sideways behind the occluder: the filter should carry it across"
    if enabled:
        assert all(v == pytest.approx(-np.sign(c) * 0.7) for c, v in moving)
    else:
        assert all(r.action[1] == 0.0 for r in res)


def test_the_box_pids_start_afresh_after_the_planner_flew(occl):
    # the first command on re-acquisition is a fresh controller's on that box, not one carried
    # over from before the loss (integral, derivative over the whole gap, slew base)
    from algorithms.control.follow import FollowController

    cfg = PipelineConfig(state=StateMachineConfig(plan_after=8))
    pipe = OAVATPipeline(cfg, proto_of(occl), SEG, DESC, planner=lambda image, nbox: np.array([0.3, 0.0, 0.0, 0.1]))
    res = run(pipe, occl)
    phases = [r.phase for r in res]
    back = next(i for i in range(1, len(res)) if phases[i] == Phase.TRACK and phases[i - 1] == Phase.PLAN)
    fresh = FollowController(cfg.follow)
    h, w = occl.frames[back].shape[:2]
    expected = fresh.act(pipe.amodal(res[back].box), (w, h), 1 / 30.0)
    assert np.allclose(res[back].action[[0, 2, 3]], expected[[0, 2, 3]], atol=1e-9)
