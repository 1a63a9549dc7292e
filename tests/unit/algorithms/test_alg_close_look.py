"""Close look (algorithms/control/close_look.py): pick and follow a person come close while lost, back off."""

import numpy as np
import pytest

from algo_synth import make_sequence, person
from algorithms.control.close_look import CloseLook, CloseLookConfig, is_close
from algorithms.perception.descriptor import HSVStripeDescriptor
from algorithms.perception.prototype import build_prototype
from algorithms.perception.segmenter import LabelImageSegmenter
from algorithms.pipeline import OAVATPipeline
from algorithms.pipeline_config import PipelineConfig
from algorithms.tracking.state_machine import Phase, StateMachineConfig

SIZE = (160, 120)


def test_is_close_needs_the_bottom_edge_and_the_height():
    boxes = np.array([[80, 90, 30, 60],      # bottom at 120, half the image tall: close
                      [80, 80, 30, 60],      # feet inside the image: not
                      [80, 110, 30, 20],     # at the bottom edge but small (a child far off, a fragment)
                      [80, 89.5, 30, 59]])   # within the 1.5 px margin
    np.testing.assert_array_equal(is_close(boxes, SIZE, CloseLookConfig()), [True, False, False, True])


ON = CloseLookConfig(enabled=True)


def test_picks_the_best_allowed_match_above_the_floor():
    look = CloseLook(ON)
    boxes = np.array([[30, 90, 30, 60], [120, 90, 30, 60], [80, 60, 20, 50]])
    # the best similarity (box 2) is not close; box 1 is refused by the caller
    assert look.update(boxes, np.array([0.5, 0.6, 0.9]), np.array([True, False, True]), SIZE) is not None
    np.testing.assert_array_equal(look.box, boxes[0])
    look.reset()
    assert look.update(boxes, np.array([0.3, 0.35, 0.9]), None, SIZE) is None   # nobody close matches 0.4
    assert look.steps == 0


def test_keeps_its_person_when_a_better_look_alike_crosses_and_shifts_with_the_yaw():
    look = CloseLook(ON)
    look.update(np.array([[40, 90, 30, 60]]), np.array([0.45]), None, SIZE)
    # next frame: the drone turned left (the image moved right by 20 px); a look-alike that
    # matches better stands where the person was before the shift
    boxes = np.array([[40, 90, 30, 60], [62, 90, 30, 60]])
    box = look.update(boxes, np.array([0.9, 0.3]), None, SIZE, shift_px=20.0)
    np.testing.assert_array_equal(box, boxes[1])
    # it steps back out of reach (feet inside the image again): the look ends
    assert look.update(np.array([[62, 70, 20, 50]]), np.array([0.95]), None, SIZE) is None


def test_back_off_caps_the_forward_speed_only():
    cfg = ON
    look = CloseLook(cfg)
    with pytest.raises(RuntimeError):
        look.back_off(np.zeros(4))
    look.update(np.array([[10, 90, 20, 60]]), np.array([0.5]), None, SIZE)
    np.testing.assert_array_equal(look.back_off(np.array([1.0, 0.3, -0.1, 0.7])), [-cfg.retreat_speed, 0.3, -0.1, 0.7])
    np.testing.assert_array_equal(look.back_off(np.array([-1.5, 0, 0, 0])), [-1.5, 0, 0, 0])   # already faster


def test_bounded_per_loss_and_reset():
    look = CloseLook(CloseLookConfig(enabled=True, max_steps=3))
    boxes, sims = np.array([[80, 90, 30, 60]]), np.array([0.5])
    assert [look.update(boxes, sims, None, SIZE) is not None for _ in range(5)] == [True, True, True, False, False]
    look.reset()
    assert look.update(boxes, sims, None, SIZE) is not None
    with pytest.raises(ValueError):
        CloseLookConfig(min_height_frac=0.0)


def _close_frame(seq, i, left: bool):
    """Frame i of ``seq`` with the target's sprite pasted 3x as large at the bottom edge (chest-up)."""
    frame, labels = seq.frames[i].copy(), np.zeros_like(seq.labels[i])
    img, mask = person(72, 192, (200, 40, 40), (40, 50, 160), 1)
    h, w = frame.shape[:2]
    x0, y0 = (20 if left else w - 92), h - 110
    sub_i, sub_m = img[:110], mask[:110]
    frame[y0:, x0:x0 + 72][sub_m] = sub_i[sub_m]
    labels[y0:, x0:x0 + 72][sub_m] = 5
    return frame, labels


@pytest.mark.parametrize("left", [True, False])
def test_pipeline_backs_away_from_a_close_look_alike_of_the_target_while_lost(left):
    seq = make_sequence(70, occlude=(40, 70))
    seg, desc = LabelImageSegmenter(), HSVStripeDescriptor()
    proto = build_prototype(seq.reference, seg, desc, aux=seq.reference_labels)
    # eta_s 0.95: the chest-up view is not matched, only looked at
    cfg = PipelineConfig(eta_s=0.95, state=StateMachineConfig(plan_after=100), close_look=ON)
    pipe = OAVATPipeline(cfg, proto, seg, desc)
    for i in range(45):
        r = pipe.step(seq.frames[i], i / 30.0, seq.labels[i])
    assert r.phase == Phase.PREDICT and pipe.close_look.box is None
    f, lab = _close_frame(seq, 45, left)
    r = pipe.step(f, 45 / 30.0, lab)
    assert r.phase == Phase.PREDICT and r.box is None and pipe.close_look.box is not None
    assert r.action[0] == -cfg.close_look.retreat_speed
    # the heading stays with the prediction (right of the image's centre here), not the close person
    assert np.sign(r.action[3]) == np.sign(r.predicted_box[0] - 160)
    # nobody in view any more: the close look stops and the prediction is followed again
    r = pipe.step(seq.frames[46], 46 / 30.0, seq.labels[46])
    assert pipe.close_look.box is None and r.action[0] >= 0
    # switched off (the default): the same frame is ignored
    pipe2 = OAVATPipeline(PipelineConfig(eta_s=0.95, state=StateMachineConfig(plan_after=100)), proto, seg, desc)
    for i in range(45):
        pipe2.step(seq.frames[i], i / 30.0, seq.labels[i])
    r2 = pipe2.step(f, 45 / 30.0, lab)
    assert pipe2.close_look.box is None and r2.action[0] >= 0
