"""Amodal box size (a narrowing / shortening box is restored from the learnt aspect) and the
per-descriptor similarity calibration."""
import numpy as np

from algo_synth import make_sequence
from algorithms.perception.descriptor import HSVStripeConfig, HSVStripeDescriptor
from algorithms.perception.prototype import build_prototype
from algorithms.perception.segmenter import LabelImageSegmenter
from algorithms.pipeline import Detections, OAVATPipeline, PipelineConfig, calibrated_config
from algorithms.types import Candidate

SEG, DESC = LabelImageSegmenter(), HSVStripeDescriptor()


def _pipeline(**kw):
    seq = make_sequence(5)
    proto = build_prototype(seq.reference, SEG, DESC, aux=seq.reference_labels)
    return OAVATPipeline(PipelineConfig(**kw), proto, SEG, DESC)


def test_a_narrowed_or_shortened_box_gets_its_aspect_back():
    p = _pipeline()
    p.aspect = 0.35
    sliver = p.amodal(np.array([74.0, 85.0, 2.0, 53.0]))        # behind a wall: 2 px wide
    assert np.allclose(sliver, [74.0, 85.0, 0.35 * 53.0, 53.0])
    legs_hidden = p.amodal(np.array([80.0, 50.0, 30.0, 40.0]))  # behind a car: too short
    assert np.allclose(legs_hidden, [80.0, 50.0, 30.0, 30.0 / 0.35])
    whole = np.array([80.0, 60.0, 0.36 * 70.0, 70.0])           # a plausible box is left alone
    assert np.allclose(p.amodal(whole), whole)
    assert p.amodal(None) is None
    off = _pipeline(amodal_size=False)
    assert np.allclose(off.amodal(np.array([74.0, 85.0, 2.0, 53.0])), [74.0, 85.0, 2.0, 53.0])


def test_the_aspect_is_learnt_only_from_clean_instance_boxes():
    p = _pipeline(amodal_aspect_rate=1.0)
    mask = np.zeros((120, 160), bool)
    mask[30:90, 60:81] = True                                   # 21 x 60 px, inside the image
    det = Detections([Candidate(np.array([70.5, 60.0, 21.0, 60.0]), mask)], np.zeros((1, DESC.dim), np.float32))
    p._learn_aspect(det, 0, (160, 120))
    assert np.isclose(p.aspect, 21.0 / 60.0)
    cut = np.zeros((120, 160), bool)
    cut[60:120, 60:90] = True                                   # cut by the bottom edge: not the whole person
    det = Detections([Candidate(np.array([75.0, 90.0, 30.0, 60.0]), cut)], np.zeros((1, DESC.dim), np.float32))
    p._learn_aspect(det, 0, (160, 120))
    assert np.isclose(p.aspect, 21.0 / 60.0)


def test_similarity_thresholds_follow_the_descriptor():
    base = PipelineConfig()
    assert base.eta_s == 0.5                                    # the paper's value (DINOv3 features)
    hsv = calibrated_config(base, HSVStripeDescriptor().name)
    assert hsv.eta_s == 0.7 and hsv.ema.min_similarity == 0.7 and hsv.ema.min_anchor_similarity == 0.65
    assert hsv.ema.beta == base.ema.beta and hsv.kalman == base.kalman
    assert calibrated_config(base, HSVStripeDescriptor(HSVStripeConfig(soft=False)).name) == base
    assert calibrated_config(base, "dinov3_d1024_l24_384_masked_mean") == base
