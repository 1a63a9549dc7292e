"""Re-identification while tracking, the re-detection size gate, coasting and the helpers behind them."""

import math

import numpy as np
import pytest

from algo_synth import make_sequence
from algorithms.perception.descriptor import HSVStripeDescriptor
from algorithms.perception.ema import EMAConfig, PrototypeUpdater
from algorithms.perception.prototype import build_prototype
from algorithms.perception.segmenter import LabelImageSegmenter
from algorithms.pipeline import OAVATPipeline
from algorithms.pipeline_config import PipelineConfig
from algorithms.types import max_overlap_either, scale_ok
from algorithms.tracking.kalman import ConfidenceKalman
from algorithms.tracking.sot import DCFTracker
from algorithms.tracking.state_machine import Phase
from algorithms.types import iou

SEG, DESC = LabelImageSegmenter(), HSVStripeDescriptor()


@pytest.fixture(scope="module")
def seq():
    return make_sequence(40, distractor=True)


def _pipe(seq, **kw):
    proto = build_prototype(seq.reference, SEG, DESC, aux=seq.reference_labels)
    return OAVATPipeline(PipelineConfig(**kw), proto, SEG, DESC)


def _hijack(p, seq, i):
    """Put the tracker (and Kalman) on the distractor while the state machine says TRACK."""
    p.tracking.acquire(seq.frames[i], seq.distractor_boxes[i])


def test_tracker_on_a_distractor_switches_back_to_the_clearly_better_match(seq):
    p = _pipe(seq)
    for i in range(5):
        p.step(seq.frames[i], i / 30.0, seq.labels[i])
    assert p.phase == Phase.TRACK
    _hijack(p, seq, 5)
    r = p.step(seq.frames[6], 6 / 30.0, seq.labels[6])
    assert r.snapped and r.box is not None and iou(r.box, seq.boxes[6]) > 0.5
    assert iou(p.tracking.tracker.box, seq.boxes[6]) > 0.5


def test_switching_off_leaves_the_tracker_where_it_is(seq):
    p = _pipe(seq, switch_margin=math.inf, snap=False)
    for i in range(5):
        p.step(seq.frames[i], i / 30.0, seq.labels[i])
    _hijack(p, seq, 5)
    p.step(seq.frames[6], 6 / 30.0, seq.labels[6])
    assert iou(p.tracking.tracker.box, seq.boxes[6]) < 0.3


def test_scale_gate_and_overlap_helpers():
    ref = np.array([50.0, 50.0, 20.0, 60.0])
    assert scale_ok(np.array([50, 50, 10, 35.0]), ref, 2.0)
    assert not scale_ok(np.array([50, 50, 10, 25.0]), ref, 2.0)      # a fragment: < half the height
    assert not scale_ok(np.array([50, 50, 40, 130.0]), ref, 2.0)
    assert scale_ok(np.array([50, 50, 10, 5.0]), ref, math.inf)
    small_inside = np.array([[52.0, 50.0, 6.0, 20.0]])
    assert max_overlap_either(ref, small_inside) == pytest.approx(1.0)
    assert max_overlap_either(ref, np.array([[150.0, 50.0, 20.0, 60.0]])) == 0.0


def test_config_validation_of_the_new_fields():
    for kw in ({"switch_margin": 0.0}, {"redetect_max_scale": 0.5}, {"coast_velocity_tau_s": 0.0},
               {"camera_hfov_deg": 200.0}):
        with pytest.raises(ValueError, match="PipelineConfig." + next(iter(kw))):
            PipelineConfig(**kw)
    with pytest.raises(ValueError, match="EMAConfig.min_anchor_similarity"):
        EMAConfig(min_anchor_similarity=2.0)


def test_kalman_shift_and_velocity_damping():
    kf = ConfidenceKalman()
    kf.reset(np.array([50.0, 40.0, 10.0, 30.0]))
    kf.predict(0.1)
    kf.update(np.array([52.0, 40.0, 10.0, 30.0]), 1.0)
    v = kf.velocity.copy()
    kf.shift(-5.0, 1.0)
    assert kf.box[0] == pytest.approx(52.0 - 5.0, abs=0.5) and np.allclose(kf.velocity, v)
    kf.damp_velocity(0.5)
    np.testing.assert_allclose(kf.velocity, 0.5 * v)
    with pytest.raises(ValueError):
        kf.damp_velocity(1.5)


def test_dcf_relocate_moves_the_box_without_retraining(seq):
    t = DCFTracker()
    with pytest.raises(RuntimeError):
        t.relocate(seq.boxes[0])
    t.init(seq.frames[0], seq.boxes[0])
    a = t._a.copy()
    t.relocate(seq.boxes[1] + np.array([1.0, 0.0, 2.0, 2.0]))
    np.testing.assert_allclose(t.box, seq.boxes[1] + np.array([1.0, 0.0, 2.0, 2.0]))
    np.testing.assert_array_equal(t._a, a)


def test_anchor_gate_refuses_features_far_from_the_offline_prototype():
    up = PrototypeUpdater(np.array([1.0, 0.0, 0.0]), EMAConfig(min_similarity=-1.0, min_anchor_similarity=0.7))
    d = up.propose(np.array([0.5, 0.866, 0.0]))         # cos 0.5 to the anchor
    assert not d.applied and d.reason == "off_anchor"
    assert up.propose(np.array([0.9, 0.436, 0.0])).applied
    np.testing.assert_allclose(up.anchor, [1.0, 0.0, 0.0])
    assert PrototypeUpdater(np.array([1.0, 0.0, 0.0])).propose(np.array([0.5, 0.866, 0.0])).reason != "off_anchor"


def _poisoned(seq, **kw):
    """A pipeline tracking the distractor whose live prototype has learnt it (the EMA followed
    the tracker onto a look-alike), so the live switch sees nothing better."""
    p = _pipe(seq, **kw)
    for i in range(5):
        p.step(seq.frames[i], i / 30.0, seq.labels[i])
    _hijack(p, seq, 5)
    det = p.detection.detect(seq.frames[5], seq.labels[5])
    j = int(np.argmax([iou(b, seq.distractor_boxes[5]) for b in det.boxes]))
    p.detection.updater.set_vector(det.features[j])
    return p


def test_anchor_switch_reacquires_the_target_and_resets_a_poisoned_prototype(seq):
    p = _poisoned(seq, anchor_switch_margin=0.1)
    anchor = p.detection.updater.anchor
    assert float(p.detection.prototype @ anchor) < 0.95
    r = p.step(seq.frames[6], 6 / 30.0, seq.labels[6])
    assert r.snapped and r.box is not None and iou(r.box, seq.boxes[6]) > 0.5
    assert float(p.detection.prototype @ anchor) > 0.95


def test_without_the_anchor_switch_a_poisoned_prototype_keeps_the_look_alike(seq):
    p = _poisoned(seq)   # anchor_switch_margin inf by default
    r = p.step(seq.frames[6], 6 / 30.0, seq.labels[6])
    assert r.box is None or iou(r.box, seq.boxes[6]) < 0.3
    with pytest.raises(ValueError, match="anchor_switch_margin"):
        PipelineConfig(anchor_switch_margin=0.0)


def _ema_reasons(seq, **kw):
    p = _pipe(seq, **kw)
    return [None if r.ema is None else r.ema.reason
            for r in (p.step(seq.frames[i], i / 30.0, seq.labels[i]) for i in range(len(seq.frames)))]


def test_the_enhancement_waits_after_a_crossing():
    seq = make_sequence(80, distractor=True)   # the two walkers' boxes overlap around frames 56-72
    plain = _ema_reasons(seq)
    held = _ema_reasons(seq, ema_hold_after_crossing_s=0.2)
    # off: only the frames the distractor covers the target are refused; on: the refusal starts on
    # the same frame and outlasts the overlap by 0.2 s (6 frames), then the enhancement resumes
    first = plain.index("occluded")
    last = len(plain) - 1 - plain[::-1].index("occluded")
    assert "crossing" not in plain and plain[last + 1:last + 4] == ["updated"] * 3
    assert held[:first] == plain[:first] and held[first] == "crossing"
    assert all(r == "crossing" for r in held[first:last + 5])
    assert all(r == "updated" for r in held[last + 8:])
    with pytest.raises(ValueError, match="ema_hold_after_crossing_s"):
        PipelineConfig(ema_hold_after_crossing_s=-1.0)
