"""The distractor memory: look-alikes seen beside the confidently tracked target are not taken
for it once it is hidden (algorithms/perception/distractors.py and its use by the pipeline)."""
import dataclasses

import numpy as np
import pytest

from algo_synth import background, make_sequence, person
from algorithms.perception.descriptor import HSVStripeDescriptor
from algorithms.perception.distractors import DistractorConfig, DistractorMemory
from algorithms.perception.prototype import build_prototype
from algorithms.perception.segmenter import LabelImageSegmenter
from algorithms.perception.stage import Detections, DetectionStage
from algorithms.pipeline import OAVATPipeline
from algorithms.pipeline_config import PipelineConfig, calibrated_config
from algorithms.tracking.state_machine import Phase
from algorithms.types import Candidate, box_from_mask

SEG, DESC = LabelImageSegmenter(), HSVStripeDescriptor()
TARGET = ((200, 40, 40), (40, 50, 160))       # the make_sequence target: red shirt, blue trousers
LOOK_ALIKE = ((200, 40, 40), (40, 120, 160))  # same shirt, bluish-green trousers (cosine ~0.77)


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def test_memory_teaches_merges_evicts_and_forgets():
    m = DistractorMemory(3, DistractorConfig(capacity=2, merge_similarity=0.95, max_age_s=10.0))
    a, b, c = _unit([1, 0, 0]), _unit([0, 1, 0]), _unit([0, 0, 1])
    assert len(m) == 0 and np.all(m.similarity(np.stack([a, b])) == -np.inf)
    assert m.teach(a[None], 0.0) == 1
    assert m.teach(_unit([1, 0.05, 0])[None], 1.0) == 0        # the same person again: refined in place
    assert len(m) == 1 and m.similarity(a)[0] > 0.99
    assert m.teach(np.stack([b, c]), 2.0) == 2                   # capacity 2: the least recently seen goes
    assert len(m) == 2 and m.similarity(a)[0] < 0.1 and m.similarity(c)[0] == pytest.approx(1.0)
    m.expire(11.9)                                               # last seen at 2.0: kept (age 9.9 s)
    assert len(m) == 2
    m.expire(12.5)
    assert len(m) == 0


def test_a_candidate_is_explained_only_when_it_is_more_like_a_distractor_than_the_target():
    m = DistractorMemory(3)
    m.teach(_unit([1, 0, 0])[None], 0.0)
    feats = np.stack([_unit([1, 0.1, 0]), _unit([1, 1, 0])])
    # cosines to the memory: 0.995 and 0.707; the default margin is 0.1
    assert m.explains(feats, [0.8, 0.8]).tolist() == [True, False]
    assert m.explains(feats, [0.9, 0.9]).tolist() == [False, False]   # a near tie is no evidence
    loose = DistractorMemory(3, DistractorConfig(margin=0.0))
    loose.teach(_unit([1, 0, 0])[None], 0.0)
    assert loose.explains(feats, [0.9, 0.9]).tolist() == [True, False]
    off = DistractorMemory(3, DistractorConfig(enabled=False))
    assert off.teach(feats, 0.0) == 0 and off.explains(feats, [0.0, 0.0]).tolist() == [False, False]


def test_bad_inputs_get_clear_errors():
    m = DistractorMemory(3)
    with pytest.raises(ValueError, match=r"features must be \(N, 3\)"):
        m.teach(np.zeros((2, 4)), 0.0)
    with pytest.raises(ValueError, match="finite"):
        m.similarity(np.array([[np.nan, 0, 1]]))
    with pytest.raises(ValueError, match="2 values for 1 features"):
        m.explains(np.ones((1, 3)), [0.5, 0.5])
    for kw in ({"capacity": 0}, {"min_gap": -0.1}, {"rate": 0.0}, {"max_age_s": 0.0}, {"margin": float("nan")}):
        with pytest.raises(ValueError, match="DistractorConfig." + next(iter(kw))):
            DistractorConfig(**kw)
    with pytest.raises(ValueError, match="dim"):
        DistractorMemory(0)


def _describe(shirt, trousers, seed):
    sprite, mask = person(24, 64, shirt, trousers, seed)
    return DESC.describe(sprite, [Candidate(box_from_mask(mask), mask)])[0]


def _stage():
    seq = make_sequence(5)
    proto = build_prototype(seq.reference, SEG, DESC, aux=seq.reference_labels)
    cfg = calibrated_config(PipelineConfig(), DESC.name)
    return DetectionStage(SEG, DESC, proto, cfg.eta_s, cfg.ema, cfg.distractors)


def _dets(features, boxes):
    return Detections([Candidate(np.asarray(b, dtype=np.float64)) for b in boxes], np.stack(features).astype(np.float32))


def test_only_clean_clearly_worse_people_beside_the_target_are_taught():
    st = _stage()
    tgt, alike, other = _describe(*TARGET, 2), _describe(*LOOK_ALIKE, 3), _describe((40, 160, 40), (30, 30, 30), 4)
    far = [[60, 100, 24, 64], [200, 100, 24, 64], [280, 100, 24, 64]]
    assert st.similarity(tgt) > 0.95 and 0.7 < st.similarity(alike) < 0.85 and st.similarity(other) < 0.5
    # the target's own box overlapping someone: nothing is learnt (who is who could be mixed up)
    assert st.learn_distractors(_dets([tgt, alike], [[60, 100, 24, 64], [70, 100, 24, 64]]), 0, 0.0) == 0
    # a look-alike as good as the target is not "someone else" (no gap): not taught
    assert st.learn_distractors(_dets([tgt, _describe(*TARGET, 5)], far[:2]), 0, 0.0) == 0
    # the clearly worse look-alike is; the person who resembles nobody is below the floor
    assert st.learn_distractors(_dets([tgt, alike, other], far), 0, 0.0) == 1
    known = st.known_distractors(_dets([tgt, alike, other], far))
    assert known[:2].tolist() == [False, True]   # (the third, below eta_s anyway, may be either)
    # ... and the prototype is never enhanced from it
    d = st.enhance(alike, _dets([alike], far[:1]), np.array(far[0], float), 0)
    assert not d.applied and d.reason == "known_distractor"


def _two_people_then_the_target_hidden(n=30, hidden=(12, 22)):
    """Target (left, x 100) and look-alike (right, x 220) stand side by side; during frames
    ``hidden`` a wall hides the target. Returns frames, label images, target box, look-alike box."""
    bg = background(320, 240, 7)
    t_sprite, t_mask = person(24, 64, *TARGET, 1)
    a_sprite, a_mask = person(24, 64, *LOOK_ALIKE, 3)
    frames, labels = [], []
    for i in range(n):
        frame, lab = bg.copy(), np.zeros((240, 320), np.uint8)
        if hidden[0] <= i < hidden[1]:
            frame[120:230, 80:140] = (120, 110, 100)                 # wall
        else:
            frame[150:214, 88:112][t_mask] = t_sprite[t_mask]
            lab[150:214, 88:112][t_mask] = 1
        frame[150:214, 208:232][a_mask] = a_sprite[a_mask]
        lab[150:214, 208:232][a_mask] = 2
        frames.append(frame), labels.append(lab)
    return frames, labels, np.array([100.0, 182.0]), np.array([220.0, 182.0])


@pytest.mark.parametrize("enabled", [True, False])
def test_a_look_alike_seen_beside_the_target_is_not_taken_for_it_when_it_hides(enabled):
    frames, labels, at_target, at_alike = _two_people_then_the_target_hidden()
    seq = make_sequence(5)
    proto = build_prototype(seq.reference, SEG, DESC, aux=seq.reference_labels)
    base = calibrated_config(PipelineConfig(), DESC.name)
    cfg = dataclasses.replace(base, distractors=dataclasses.replace(base.distractors, enabled=enabled))
    p = OAVATPipeline(cfg, proto, SEG, DESC)
    on_alike, back_on_target = [], []
    for k, (f, lab) in enumerate(zip(frames, labels)):
        r = p.step(f, 0.1 * k, aux=lab)
        if k < 12:
            assert r.phase == Phase.TRACK and np.linalg.norm(r.box[:2] - at_target) < 5
        elif r.box is not None:
            (on_alike if np.linalg.norm(r.box[:2] - at_alike) < 10 else back_on_target).append(k)
    if enabled:
        # remembered from the frames it stood beside the target: never re-acquired, and the
        # target is taken back as soon as the wall is gone
        assert len(p.detection.distractors) == 1
        assert on_alike == [] and back_on_target and back_on_target[0] == 22
    else:
        assert on_alike and on_alike[0] <= 14     # the best match left once the target is hidden


def test_whole_views_are_inside_the_image_and_of_a_plausible_aspect():
    from algorithms.perception.stage import whole_views
    boxes = np.array([[80.0, 60.0, 20.0, 60.0],    # whole, aspect 0.33
                      [5.0, 60.0, 20.0, 60.0],     # cut by the left border
                      [80.0, 100.0, 20.0, 60.0],   # cut by the bottom (120 px image)
                      [80.0, 60.0, 40.0, 40.0],    # legs hidden: aspect 1.0
                      [80.0, 60.0, 30.0, 60.0]])   # mid-stride: aspect 0.5
    assert whole_views(boxes, (160, 120)).tolist() == [True, False, False, True, True]
    assert whole_views(boxes, (160, 120), aspect=0.35, tolerance=2.0).tolist() == [True, False, False, False, True]
    assert whole_views(boxes, (160, 120), aspect=0.35, tolerance=1.35).tolist() == [True, False, False, False, False]
