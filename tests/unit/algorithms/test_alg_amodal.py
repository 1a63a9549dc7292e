"""Amodal box size (a narrowing / shortening box is restored from the learnt aspect) and the
per-descriptor similarity calibration."""
import math

import cv2
import numpy as np
import pytest

from algo_synth import make_sequence
from algorithms.perception.descriptor import HSVStripeConfig, HSVStripeDescriptor
from algorithms.perception.prototype import build_prototype
from algorithms.perception.segmenter import LabelImageSegmenter
from algorithms.perception.stage import Detections
from algorithms.pipeline import OAVATPipeline
from algorithms.pipeline_config import PipelineConfig, appearance_sim_low, calibrated_config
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
    legs_hidden = np.zeros((120, 160), bool)
    legs_hidden[30:60, 60:87] = True                            # inside the image, overlaps nobody, but a
    det = Detections([Candidate(np.array([73.5, 45.0, 27.0, 30.0]), legs_hidden)],   # car hides the legs
                     np.zeros((1, DESC.dim), np.float32))
    p._learn_aspect(det, 0, (160, 120))
    assert np.isclose(p.aspect, 21.0 / 60.0), "a view 2.6x wider than the learnt aspect is not a whole body"
    turned = Detections([Candidate(np.array([70.0, 60.0, 24.0, 60.0]), mask)], np.zeros((1, DESC.dim), np.float32))
    p._learn_aspect(turned, 0, (160, 120))                      # within 1.35x: the walker's own change
    assert np.isclose(p.aspect, 24.0 / 60.0)
    ungated = _pipeline(amodal_aspect_rate=1.0, amodal_aspect_gated=False)
    ungated._learn_aspect(det, 0, (160, 120))
    assert np.isclose(ungated.aspect, 27.0 / 30.0)


def test_similarity_thresholds_follow_the_descriptor():
    base = PipelineConfig()
    assert base.eta_s == 0.5                                    # the paper's value (DINOv3 features)
    hsv = calibrated_config(base, HSVStripeDescriptor().name)
    assert hsv.eta_s == 0.7 and hsv.ema.min_similarity == 0.7 and hsv.ema.min_anchor_similarity == 0.65
    assert hsv.ema.beta == base.ema.beta and hsv.kalman == base.kalman
    # the tracker's appearance term: the generic 0.5..0.85 saturates on HSV stripes (on- and
    # off-target boxes alike score > 0.85); calibrated, a box as similar as eta_s is at eta_c
    assert (hsv.tracker.sim_low, hsv.tracker.sim_high) == (0.607, 0.98)
    assert (base.tracker.sim_low, base.tracker.sim_high) == (0.5, 0.85)
    t = hsv.tracker
    assert math.sqrt((hsv.eta_s - t.sim_low) / (t.sim_high - t.sim_low)) == pytest.approx(hsv.eta_c, abs=1e-3)
    assert appearance_sim_low(hsv.eta_s, hsv.eta_c, t.sim_high) == pytest.approx(t.sim_low, abs=1e-3)
    with pytest.raises(ValueError, match="eta_c"):
        appearance_sim_low(0.7, 1.0, 0.98)
    assert calibrated_config(base, HSVStripeDescriptor(HSVStripeConfig(soft=False)).name) == base
    assert calibrated_config(base, "dinov3_d1024_l24_384_masked_mean") == base


def _approaching_sequence(n: int = 30):
    """The make_sequence target walking at the camera: its sprite grows from 24x64 to 48x128 px
    in place (the correlation filter's scale search follows a few per cent a frame at most)."""
    from algo_synth import background, person
    w, h = 320, 240
    bg = background(w, h, 3)
    sprite, mask = person(24, 64, (200, 40, 40), (40, 50, 160), 1)
    frames, labels, heights = [], [], []
    for i in range(n):
        s = 1.0 + i / (n - 1)
        tw, th = int(round(24 * s)), int(round(64 * s))
        im = cv2.resize(sprite, (tw, th), interpolation=cv2.INTER_NEAREST)
        mk = cv2.resize(mask.astype(np.uint8), (tw, th), interpolation=cv2.INTER_NEAREST).astype(bool)
        frame, lab = bg.copy(), np.zeros((h, w), np.uint8)
        x0, y0 = 160 - tw // 2, 230 - th                          # feet stay on the same row
        frame[y0:y0 + th, x0:x0 + tw][mk] = im[mk]
        lab[y0:y0 + th, x0:x0 + tw][mk] = 1
        frames.append(frame), labels.append(lab), heights.append(float(mk.any(axis=1).sum()))
    return frames, labels, heights


def test_the_tracked_box_takes_its_size_from_the_segmented_instance():
    frames, labels, heights = _approaching_sequence()
    seq = make_sequence(5)
    proto = build_prototype(seq.reference, SEG, DESC, aux=seq.reference_labels)
    errors = {}
    for on in (True, False):
        p = OAVATPipeline(calibrated_config(PipelineConfig(size_from_instance=on), DESC.name), proto, SEG, DESC)
        for k, (f, lab) in enumerate(zip(frames, labels)):
            res = p.step(f, 0.1 * k, aux=lab)
        assert res.box is not None
        errors[on] = abs(res.box[3] - heights[-1])
    assert errors[True] < 5.0 < errors[False]   # without it the box lags the approach by tens of px


def _standing_scene(n: int, bg_seed: int, draw):
    """``n`` 320x240 frames of the make_sequence target sprite (24x64 px) standing on a fixed
    background; ``draw(i, frame, labels, sprite, mask)`` pastes what frame ``i`` shows."""
    from algo_synth import background, person
    bg = background(320, 240, bg_seed)
    sprite, mask = person(24, 64, (200, 40, 40), (40, 50, 160), 1)
    frames, labels = [], []
    for i in range(n):
        frame, lab = bg.copy(), np.zeros((240, 320), np.uint8)
        draw(i, frame, lab, sprite, mask)
        frames.append(frame), labels.append(lab)
    return frames, labels


def _paste(frame, lab, sprite, mask, x0, y0=150):
    frame[y0:y0 + 64, x0:x0 + 24][mask] = sprite[mask]
    lab[y0:y0 + 64, x0:x0 + 24][mask] = 1


def _vanish_and_look_alike(i, frame, lab, sprite, mask):
    """The target stands at the image centre until frame 10; from then on it is gone and the same
    sprite (a look-alike) stands far to the right (~3 m aside at ~6 m range)."""
    _paste(frame, lab, sprite, mask, (160 if i < 10 else 280) - 12)


def _hidden_then_half_hidden(i, frame, lab, sprite, mask):
    """The target stands at the centre (frames 0-9), is hidden behind a wall (10-14), then stands
    behind a car that hides all but its top 40 % (15 on): only that part is segmented."""
    if 10 <= i < 15:
        frame[100:230, 120:200] = (120, 110, 100)                  # wall
        return
    visible = mask.copy()
    if i >= 15:
        visible[int(0.4 * 64):] = False
    _paste(frame, lab, sprite, visible, 148)
    if i >= 15:
        frame[150 + int(0.4 * 64):220, 110:210] = (90, 90, 95)     # car body


def _reference_prototype():
    seq = make_sequence(5)
    return build_prototype(seq.reference, SEG, DESC, aux=seq.reference_labels)


def test_a_look_alike_too_far_from_the_last_sighting_is_not_re_acquired_at_once():
    frames, labels = _standing_scene(40, 5, _vanish_and_look_alike)
    proto = _reference_prototype()
    look_alike = np.array([280.0, 182.0, 24.0, 64.0])
    first = {}
    for speed in (2.0, float("inf")):
        cfg = calibrated_config(PipelineConfig(camera_hfov_deg=70.2, reach_speed_mps=speed), DESC.name)
        p = OAVATPipeline(cfg, proto, SEG, DESC)
        first[speed] = None
        for k, (f, lab) in enumerate(zip(frames, labels)):
            res = p.step(f, 0.1 * k, aux=lab, executed_action=np.zeros(4))
            if k < 10:
                assert res.box is not None and abs(res.box[0] - 160) < 5
            elif res.box is not None and abs(res.box[0] - look_alike[0]) < 10 and first[speed] is None:
                first[speed] = k
    # without the gate the look-alike is taken as soon as the target is missed; with it, only once
    # the target could have walked there at 2 m/s (3.2 m aside at 6.1 m: ~1.3 s)
    assert first[float("inf")] is not None and first[float("inf")] <= 13
    assert first[2.0] is not None and first[2.0] - first[float("inf")] >= 8
    with pytest.raises(ValueError, match="reach_speed_mps"):
        PipelineConfig(reach_speed_mps=0.0)


def _phases_after_the_wall(bg_seed: int, draw) -> dict[bool, list[str]]:
    """{amodal_features on / off: the phases from frame 15 on} of a 30-frame ``_standing_scene``
    whose target is tracked (frames 0-9) and hidden behind a wall (10-14) before ``draw`` shows it
    partly."""
    frames, labels = _standing_scene(30, bg_seed, draw)
    proto = _reference_prototype()
    reacquired = {}
    for on in (True, False):
        cfg = calibrated_config(PipelineConfig(camera_hfov_deg=70.2, amodal_features=on), DESC.name)
        p = OAVATPipeline(cfg, proto, SEG, DESC)
        phases = [p.step(f, 0.1 * k, aux=lab, executed_action=np.zeros(4)).phase.name for k, (f, lab)
                  in enumerate(zip(frames, labels))]
        assert phases[9] == "TRACK" and phases[14] != "TRACK"
        reacquired[on] = phases[15:]
    return reacquired


def test_a_target_half_hidden_by_a_car_is_re_acquired_on_its_visible_part():
    reacquired = _phases_after_the_wall(6, _hidden_then_half_hidden)
    # the fragment's own stripes put the shirt where the trousers belong; described on its box
    # extended down to the learnt aspect (the car's pixels masked out) it matches at once, and the
    # tracker's appearance term, judged the same way, keeps it (for as long as the aspect, which
    # learns from this box too, stays near the person's)
    assert reacquired[True][:5] == ["TRACK"] * 5
    assert "TRACK" not in reacquired[False]


def _hidden_then_cut_by_the_bottom(i, frame, lab, sprite, mask):
    """The target stands at the centre (frames 0-9), is hidden behind a wall (10-14), then stands
    lower in the view (15 on), cut by the image's bottom edge: the top 26 of its 64 rows show."""
    if 10 <= i < 15:
        frame[100:230, 120:200] = (120, 110, 100)                  # wall
        return
    if i < 10:
        _paste(frame, lab, sprite, mask, 148)
        return
    frame[214:240, 148:172][mask[:26]] = sprite[:26][mask[:26]]
    lab[214:240, 148:172][mask[:26]] = 1


def test_a_target_cut_by_the_image_bottom_is_re_acquired_on_its_whole_box():
    reacquired = _phases_after_the_wall(7, _hidden_then_cut_by_the_bottom)
    # described on its own box, the visible part's stripes put the shirt where the trousers
    # belong; extended down to the learnt aspect, past the image's edge, the stripes line up
    assert reacquired[True][:5] == ["TRACK"] * 5
    assert "TRACK" not in reacquired[False]


def _hidden_then_merged(i, frame, lab, sprite, mask):
    """The target stands at the centre (frames 0-9), is hidden behind a wall (10-14), then stands
    beside a look-alike whom the segmenter merges with it into one instance (15 on): a box twice
    a person's width, whose height restored from that width would put both at half the range."""
    if 10 <= i < 15:
        frame[100:230, 120:200] = (120, 110, 100)                  # wall
        return
    _paste(frame, lab, sprite, mask, 148)
    if i >= 15:
        _paste(frame, lab, sprite, mask, 172)


def test_a_merged_box_re_acquires_the_target_without_halving_its_range():
    frames, labels = _standing_scene(22, 8, _hidden_then_merged)
    proto = _reference_prototype()
    got = {}
    for mode in ("height", "bearing"):
        cfg = calibrated_config(PipelineConfig(camera_hfov_deg=70.2, wide_box_range=mode), DESC.name)
        p = OAVATPipeline(cfg, proto, SEG, DESC)
        for k, (f, lab) in enumerate(zip(frames, labels)):
            res = p.step(f, 0.1 * k, aux=lab, executed_action=np.zeros(4))
            if k == 9:
                before = float(np.hypot(*(p.ground.position - [p.odometry.x, p.odometry.y])))
        assert res.phase.name == "TRACK" and res.box[2] > 40      # re-acquired on the merged box
        got[mode] = (float(np.hypot(*(p.ground.position - [p.odometry.x, p.odometry.y]))), res.action[0])
    # "height": the 48 x 64 px box is read as a person 128 px tall at half the range, and the drone
    # (approaching the far target at full speed) slows down as if it were near; "bearing": that
    # height is 2x the prediction's, so only the box's bearing counts and the approach goes on
    assert got["height"][0] < 0.6 * before
    assert got["bearing"][0] == pytest.approx(before, rel=0.1)
    assert got["bearing"][1] == pytest.approx(2.0) and got["height"][1] < 1.5
    with pytest.raises(ValueError, match="wide_box_range"):
        PipelineConfig(wide_box_range="width")
    with pytest.raises(ValueError, match="wide_box_max_scale"):
        PipelineConfig(wide_box_max_scale=0.5)
