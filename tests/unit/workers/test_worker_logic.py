"""The workers' pure logic (no Zenoh, no processes): what `step()` and `on_query()` return."""
import cv2
import numpy as np
import pytest

from algorithms.planning.planner import StraightLinePlanner
from algorithms.planning.recovery import PlanSchedule
from protocol import CandidateMsg, CategoryLabels, Detections, FrameHeader, Keys, TrackState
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


def test_tracking_acquires_on_the_detection_frame_and_tracks():
    t = TrackingLogic().bind(KEYS)
    img, _ = _scene(100)
    (key, st), = t.step(_frame(1, img), {}, 0.0)
    assert st.phase == "detect" and st.box is None
    det = Detections(frame_width=W, frame_height=H, candidates=[CandidateMsg(box=(100, 70, 16, 60), similarity=0.9)],
                     best=0, frame_seq=1)
    for seq in range(2, 12):
        img, _ = _scene(100 + seq)
        (_, st), = t.step(_frame(seq, img), {"detections": det}, seq / 15)
    assert st.phase == "track" and st.kalman is not None and len(st.kalman) == 8
    assert abs(st.box[0] - 111) < 4
    assert st.kalman[4] > 0, "moving right: positive x velocity"


def test_new_offline_prototype_resets_tracking():
    t = TrackingLogic().bind(KEYS)
    t.sm.step(matched=True)
    assert t.sm.phase.value == "track"
    from protocol import PrototypeUpdate
    t.on_event("prototype", PrototypeUpdate(version=2, dims=1, vector=b"\0\0\0\0", source="offline"), 0.0)
    assert t.sm.phase.value == "detect"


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


def test_plan_schedule():
    s = PlanSchedule(replan_every=2, max_plans=2)
    assert [s.tick() for _ in range(6)] == ["plan", None, "plan", None, "give_up", None]
    s.reset()
    assert s.tick() == "plan"
    with pytest.raises(ValueError):
        PlanSchedule(replan_every=0)
