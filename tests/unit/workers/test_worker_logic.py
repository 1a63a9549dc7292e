"""The workers' pure logic (no Zenoh, no processes): what `step()` and `on_query()` return."""
import cv2
import numpy as np
import pytest

from algorithms.planning.planner import StraightLinePlanner
from algorithms.planning.recovery import PlanSchedule
from algorithms.types import scale_box_size
from protocol import CategoryLabels, FrameHeader, Keys, TrackState
from workers.detection import DetectionLogic
from workers.planner import PlannerLogic
from workers.tracking import TrackingLogic

KEYS = Keys("t")
W, H = 160, 120


def _frame(seq, img, stamp=None):
    hdr = FrameHeader(vehicle="t", wall=0.0, width=img.shape[1], height=img.shape[0], seq=seq,
                      stamp=seq / 15 if stamp is None else stamp, frame_seq=seq)
    return hdr, img


def _scene(cx, colour=(200, 40, 40), bg=(90, 110, 90)):
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = bg
    labels = np.zeros((H, W), np.uint8)
    for k, (x, col) in enumerate([(cx, colour), (30, (40, 40, 200))], start=1):
        img[40:100, x - 8:x + 8] = col
        img[40:70, x - 8:x + 8] = tuple(min(255, c + 40) for c in col)
        labels[40:100, x - 8:x + 8] = k
    return img, labels


def _cutout(colour=(200, 40, 40)):
    img = np.zeros((128, 64, 4), np.uint8)
    img[14:114, 18:46, :3] = colour[::-1]
    img[14:64, 18:46, :3] = tuple(min(255, c + 40) for c in colour[::-1])
    img[14:114, 18:46, 3] = 255
    return cv2.imencode(".png", img)[1].tobytes()


def test_detection_refuses_bad_reference_and_matches_the_target():
    d = DetectionLogic("sim", "hsv").bind(KEYS)
    ok, msg, _ = d.on_query("target", b"not an image", 0.0)
    assert not ok and b"could not be decoded" in msg
    jpeg = cv2.imencode(".jpg", np.zeros((64, 64, 3), np.uint8))[1].tobytes()
    ok, msg, _ = d.on_query("target", jpeg, 0.0)
    assert not ok and b"cut-out PNG" in msg  # the simulator's segmenter cannot segment a plain image
    ok, msg, outs = d.on_query("target", _cutout(), 0.0)
    assert ok and outs[0][0] == KEYS.prototype and outs[0][1].source == "offline"
    img, labels = _scene(110)
    frame = _frame(1, img)
    lab = CategoryLabels(width=W, height=H, data=labels.tobytes(), frame_seq=1)
    (key, det), = d.step(lab, {"frame": frame}, 0.1)
    assert key == KEYS.detections and len(det.candidates) == 2
    best = det.candidates[det.best]
    assert abs(best.box[0] - 110) < 2, "the red person, not the blue one"
    assert best.similarity > max(c.similarity for i, c in enumerate(det.candidates) if i != det.best)


def _detections(d: DetectionLogic, seq: int, img, labels):
    lab = CategoryLabels(width=W, height=H, data=labels.tobytes(), frame_seq=seq)
    (_, det), = [o for o in d.step(lab, {"frame": _frame(seq, img)}, seq / 15) if o[0] == KEYS.detections]
    return det


def test_tracking_runs_the_pipeline_on_the_detection_workers_candidates():
    d = DetectionLogic("sim", "hsv").bind(KEYS)
    ok, _, outs = d.on_query("target", _cutout(), 0.0)
    proto_msg = outs[0][1]
    t = TrackingLogic().bind(KEYS)
    img, labels = _scene(100)
    (key, st), = t.step(_frame(1, img), {}, 0.0)
    assert key == KEYS.track_state and st.phase == "detect" and st.box is None  # no target yet
    t.on_event("prototype", proto_msg, 0.0)
    states = []
    for seq in range(2, 14):
        img, labels = _scene(96 + 2 * seq)
        latest = {"detections": _detections(d, seq, img, labels)} if seq % 2 == 0 else {}  # detector at half rate
        (_, st), = t.step(_frame(seq, img), latest, seq / 15)
        states.append(st)
    assert states[0].events and states[0].events[0].startswith("detect->track")
    assert all(s.phase == "track" for s in states)
    assert st.kalman is not None and len(st.kalman) == 8
    assert abs(st.box[0] - (96 + 2 * 13)) < 4, "on the red person, not the blue one at x=30"
    assert st.kalman[4] > 0, "moving right: positive x velocity"


def test_tracking_publishes_the_world_frame_prediction_while_the_target_is_hidden():
    from protocol import VelocityCommand
    d = DetectionLogic("sim", "hsv").bind(KEYS)
    _, _, outs = d.on_query("target", _cutout(), 0.0)
    from algorithms.pipeline_config import PipelineConfig
    t = TrackingLogic(PipelineConfig(camera_hfov_deg=70.2)).bind(KEYS)   # the worker CLI's default
    t.on_event("prototype", outs[0][1], 0.0)
    for seq in range(1, 13):            # the red person walks right, seen by a hovering drone
        img, labels = _scene(70 + 3 * seq)
        t.step(_frame(seq, img), {"detections": _detections(d, seq, img, labels)}, seq / 15)
    assert t.pipeline.ground is not None and t.pipeline.ground.initialized
    blank = np.full((H, W, 3), (90, 110, 90), np.uint8)
    turn = VelocityCommand(v_forward=0.0, v_lateral=0.0, v_vertical=0.0, yaw_rate=0.8, source="track")
    boxes = []
    for seq in range(13, 25):           # gone (nobody segmented) while the drone turns right
        (_, st), = t.step(_frame(seq, blank), {"command": turn}, seq / 15)
        boxes.append(st.box)
    assert st.phase in ("predict", "plan")
    assert st.kalman is not None and st.kalman[4:] == (0.0, 0.0, 0.0, 0.0)  # no image velocity to extrapolate
    assert np.allclose(st.box, t.pipeline.amodal(t.pipeline.ground.box(t.pipeline.odometry, t.pipeline.aspect)))
    assert boxes[-1][0] < boxes[0][0] - 20   # the drone turned right: the hidden target drifts left in the image
    pipe = t.pipeline   # the planner's box: halfway from the last sighting to the prediction (plan_box_lead),
    g = pipe.ground     # its size times plan_box_scale
    plan_box = scale_box_size(g.box(pipe.odometry, pipe.aspect, g.toward_prediction(0.5)), pipe.config.plan_box_scale)
    assert np.allclose(st.plan_box, pipe.amodal(plan_box))
    assert abs(st.plan_box[0] - st.box[0]) > 2, "the prediction walked on from the last sighting"


def test_tracking_dead_reckons_on_the_motion_the_vehicle_reports_not_the_command():
    from protocol import VelocityCommand
    d = DetectionLogic("sim", "hsv").bind(KEYS)
    _, _, outs = d.on_query("target", _cutout(), 0.0)
    from algorithms.pipeline_config import PipelineConfig
    t = TrackingLogic(PipelineConfig(camera_hfov_deg=70.2)).bind(KEYS)
    t.on_event("prototype", outs[0][1], 0.0)
    for seq in range(1, 13):
        img, labels = _scene(70 + 3 * seq)
        t.step(_frame(seq, img), {"detections": _detections(d, seq, img, labels)}, seq / 15)
    blank = np.full((H, W, 3), (90, 110, 90), np.uint8)
    # told to turn right and fly forward, but it reports hovering (e.g. pressed against a wall)
    stuck = VelocityCommand(v_forward=0.5, v_lateral=0.0, v_vertical=0.0, yaw_rate=0.8, source="track",
                            flown=(0.0, 0.0, 0.0, 0.0))
    x0 = None
    for seq in range(13, 25):
        (_, st), = t.step(_frame(seq, blank), {"command": stuck}, seq / 15)
        x0 = st.box[0] if x0 is None else x0
    odo = t.pipeline.odometry
    assert (odo.x, odo.y, odo.yaw) == (0.0, 0.0, 0.0), "dead reckoning followed the reported motion"
    # no turn was flown: only the target's own walk (rightward) moves its prediction; the same
    # scene with the turn flown drifts it left (test above)
    assert st.box[0] > x0 + 5


def test_detections_with_features_of_another_size_are_refused():
    d = DetectionLogic("sim", "hsv").bind(KEYS)
    _, _, outs = d.on_query("target", _cutout(), 0.0)
    t = TrackingLogic().bind(KEYS)
    t.on_event("prototype", outs[0][1], 0.0)
    img, labels = _scene(100)
    det = _detections(d, 1, img, labels)
    import msgspec
    bad = msgspec.structs.replace(det, feature_dims=det.feature_dims + 1)
    with pytest.raises(ValueError, match="features"):
        t.step(_frame(2, img), {"detections": bad}, 0.1)


def test_new_offline_prototype_resets_tracking():
    d = DetectionLogic("sim", "hsv").bind(KEYS)
    _, _, outs = d.on_query("target", _cutout(), 0.0)
    t = TrackingLogic().bind(KEYS)
    t.on_event("prototype", outs[0][1], 0.0)
    first = t.pipeline
    img, labels = _scene(100)
    t.step(_frame(1, img), {"detections": _detections(d, 1, img, labels)}, 0.1)
    assert t.pipeline.phase.value == "track"
    t.on_event("prototype", outs[0][1], 0.15)  # the same target republished: nothing restarts
    assert t.pipeline is first
    _, _, outs2 = d.on_query("target", _cutout((40, 200, 40)), 0.2)  # set-target again: version 2
    t.on_event("prototype", outs2[0][1], 0.2)
    assert t.pipeline is not first and t.pipeline.phase.value == "detect"


def test_planner_plans_replans_gives_up_and_abandons():
    p = PlannerLogic(StraightLinePlanner(), replan_every=3, max_plans=2).bind(KEYS)
    img, _ = _scene(80)
    out = []
    for seq in range(1, 12):
        st = TrackState(phase="plan", frame_width=W, frame_height=H, box=(80, 60, 16, 50), frame_seq=seq)
        out += [m for _, m in p.step(st, {"frame": _frame(seq, img)}, seq / 15)]
    assert [m.status for m in out] == ["active", "active", "gave_up"]
    assert len(out[0].waypoints) == 8 and out[0].waypoints[-1][0] > 0, "goes forward, toward the target"
    back = p.step(TrackState(phase="track", frame_width=W, frame_height=H, frame_seq=12), {"frame": _frame(12, img)}, 1.0)
    assert back[0][1].status == "abandoned" and "re-acquired" in back[0][1].reason


def test_planner_hands_a_clear_line_to_the_service_as_direct():
    class ClearStraight(StraightLinePlanner):   # the critic's answer scripted: nothing in the way
        def line_clear(self, image, goal):
            return True

    img, _ = _scene(80)
    for direct, expected in ((True, ["direct", "direct", "gave_up"]), (False, ["active", "active", "gave_up"])):
        p = PlannerLogic(ClearStraight(), replan_every=3, max_plans=2, direct_when_clear=direct).bind(KEYS)
        out = []
        for seq in range(1, 12):
            st = TrackState(phase="plan", frame_width=W, frame_height=H, box=(80, 60, 16, 50), frame_seq=seq)
            out += [m for _, m in p.step(st, {"frame": _frame(seq, img)}, seq / 15)]
        assert [m.status for m in out] == expected
        if direct:
            assert out[0].waypoints == [] and out[0].look_at[0] > 0 and "clear" in out[0].reason


def test_plan_schedule():
    s = PlanSchedule(replan_every=2, max_plans=2)
    assert [s.tick() for _ in range(6)] == ["plan", None, "plan", None, "give_up", None]
    s.reset()
    assert s.tick() == "plan"
    with pytest.raises(ValueError):
        PlanSchedule(replan_every=0)


def test_planner_plans_on_the_plan_box_and_faces_the_predicted_box():
    p = PlannerLogic(StraightLinePlanner(), replan_every=3, max_plans=2).bind(KEYS)
    img, _ = _scene(80)
    st = TrackState(phase="plan", frame_width=W, frame_height=H, box=(130, 60, 16, 50), plan_box=(30, 60, 16, 50),
                    frame_seq=1)
    (_, msg), = p.step(st, {"frame": _frame(1, img)}, 0.1)
    assert msg.status == "active"
    assert msg.waypoints[-1][1] > 0.3, "planned toward the plan box, left of centre (+y)"
    assert msg.look_at[1] < -0.3, "facing the predicted box, right of centre (-y)"


def _two_people(people):
    """(x, upper colour, lower colour) per person, 16 x 60 px each; image and label image."""
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = (90, 110, 90)
    labels = np.zeros((H, W), np.uint8)
    for k, (x, upper, lower) in enumerate(people, start=1):
        img[40:100, x - 8:x + 8] = lower
        img[40:70, x - 8:x + 8] = upper
        labels[40:100, x - 8:x + 8] = k
    return img, labels


def test_the_detection_worker_remembers_a_look_alike_seen_beside_the_tracked_target():
    target, look_alike = (50, (240, 80, 80), (200, 40, 40)), (120, (240, 80, 80), (200, 120, 40))
    best = {}
    for taught in (True, False):
        d = DetectionLogic("sim", "hsv").bind(KEYS)
        d.on_query("target", _cutout(), 0.0)
        for seq in range(1, 6):   # both in view, the tracking worker confidently on the target
            img, labels = _two_people([target, look_alike])
            track = TrackState(phase="track", frame_width=W, frame_height=H, box=(50.0, 70.0, 16.0, 60.0),
                               confidence=1.0, frame_seq=seq - 1, seq=seq - 1, stamp=(seq - 1) / 15) \
                if taught and seq > 1 else None
            lab = CategoryLabels(width=W, height=H, data=labels.tobytes(), frame_seq=seq)
            d.step(lab, {"frame": _frame(seq, img), "track": track}, seq / 15)
        img, labels = _two_people([look_alike])   # the target has gone behind something
        det = _detections(d, 6, img, labels)
        assert det.candidates[0].similarity > d.eta_s      # a match to the prototype all the same
        best[taught] = det.best
    assert len(d.stage.distractors) == 0
    assert best == {True: None, False: 0}


def test_planner_worker_guidance_flag_loads_a_guided_planner_and_refuses_a_bad_one():
    import argparse

    import pytest

    from algorithms.planning.planner import GuidanceConfig
    from workers import planner as planner_worker
    p = argparse.ArgumentParser()
    planner_worker._args(p)
    assert p.parse_args([]).guidance == ""                                   # off by default
    guided = planner_worker.load_planner("", guidance=p.parse_args(["--guidance", "0.15x2"]).guidance)
    assert guided.guidance == GuidanceConfig(step_m2=0.15, iterations=2) and guided.critic is not None
    assert planner_worker.load_planner("").guidance is None
    with pytest.raises(ValueError, match="STEPxITERATIONS"):
        planner_worker.load_planner("", guidance="fast")
    with pytest.raises(ValueError, match="needs a critic"):
        planner_worker.load_planner("", critic="none", guidance="0.1")


def test_workers_outlive_a_restarted_service():
    """A remote worker keeps running while the service restarts: frame numbers begin again at 1
    and the new service's clock may be behind the old one."""
    d = DetectionLogic("sim", "hsv").bind(KEYS)
    _, _, outs = d.on_query("target", _cutout(), 0.0)
    t = TrackingLogic().bind(KEYS)
    t.on_event("prototype", outs[0][1], 0.0)
    for seq in range(5000, 5004):
        img, labels = _scene(100)
        (_, st), = t.step(_frame(seq, img, stamp=100 + seq / 15), {"detections": _detections(d, seq, img, labels)},
                          seq / 15)
    assert st.phase == "track"
    used = []
    for seq in range(1, 5):   # the restarted service: seq from 1, stamps from 0
        img, labels = _scene(100)
        det = _detections(d, seq, img, labels)
        used.append(det.frame_seq)
        (_, st), = t.step(_frame(seq, img, stamp=seq / 15), {"detections": det}, 400 + seq / 15)
    assert st.phase == "track" and abs(st.box[0] - 100) < 4     # no "stamp went backwards", detections used
    assert t._used_det == 4
    p = PlannerLogic(StraightLinePlanner(), replan_every=3, max_plans=2).bind(KEYS)
    img, _ = _scene(80)
    for seq in (700, 701):
        p.step(TrackState(phase="plan", frame_width=W, frame_height=H, box=(80, 60, 16, 50), frame_seq=seq),
               {"frame": _frame(seq, img)}, seq / 15)
    out = p.step(TrackState(phase="plan", frame_width=W, frame_height=H, box=(80, 60, 16, 50), frame_seq=1),
                 {"frame": _frame(1, img)}, 60.0)
    assert [m.status for _, m in out] == ["active"]   # a fresh loss, planned at once


@pytest.mark.parametrize("peek", [True, False])
def test_tracking_publishes_the_peek_s_slide_for_the_merge(peek):
    # the red person walks right across the view, then is gone: the pipeline slides left (away
    # from the side it walked toward, algorithms/control/peek.py) and the worker says so
    import dataclasses

    from algorithms.pipeline_config import PipelineConfig
    d = DetectionLogic("sim", "hsv").bind(KEYS)
    _, _, outs = d.on_query("target", _cutout(), 0.0)
    base = PipelineConfig(camera_hfov_deg=70.2)
    t = TrackingLogic(dataclasses.replace(base, peek=dataclasses.replace(base.peek, enabled=peek))).bind(KEYS)
    t.on_event("prototype", outs[0][1], 0.0)
    seen = []
    for seq in range(1, 13):
        img, labels = _scene(70 + 3 * seq)
        (_, st), = t.step(_frame(seq, img), {"detections": _detections(d, seq, img, labels)}, seq / 15)
        seen.append(st)
    # in full view, once the world-frame filter has settled (its first frames may misjudge the size)
    assert all(s.phase == "track" for s in seen[1:]) and all(s.lateral == 0.0 for s in seen[-6:])
    blank = np.full((H, W, 3), (90, 110, 90), np.uint8)
    (_, st), = t.step(_frame(13, blank), {}, 13 / 15)
    assert st.phase in ("track", "predict")
    for seq in range(14, 18):
        (_, st), = t.step(_frame(seq, blank), {}, seq / 15)
    assert st.phase == "predict"
    if peek:
        assert st.lateral == pytest.approx(-t.config.peek.speed_mps)   # walked right: slide left
    else:
        assert st.lateral == 0.0
