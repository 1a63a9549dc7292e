"""Soft-binned HSV stripes: a colour on a bin edge, under a small lighting change, keeps its descriptor."""
import numpy as np

from algorithms.perception.descriptor import HSVStripeConfig, HSVStripeDescriptor
from algorithms.types import Candidate


def _person(shirt_rgb, trousers_rgb, scale=1.0):
    img = np.zeros((60, 20, 3), dtype=np.uint8)
    img[:, :] = np.clip(np.array(shirt_rgb) * scale, 0, 255)
    img[33:, :] = np.clip(np.array(trousers_rgb) * scale, 0, 255)
    return img, Candidate(np.array([10.0, 30.0, 20.0, 60.0]), None)


def test_soft_bins_are_robust_to_a_lighting_change_across_a_value_edge():
    grey = (128, 128, 128)   # achromatic, value 128: on an edge of the 6 value bins (v * 6 // 256)
    hard = HSVStripeDescriptor(HSVStripeConfig(soft=False))
    soft = HSVStripeDescriptor(HSVStripeConfig(soft=True))
    assert hard.name == "hsv_stripes_v1" and soft.name == "hsv_stripes_v2"
    a, ca = _person((200, 30, 30), grey, 1.0)
    b, cb = _person((200, 30, 30), grey, 0.97)   # 3 % darker
    s_hard = float(hard.describe(a, [ca])[0] @ hard.describe(b, [cb])[0])
    s_soft = float(soft.describe(a, [ca])[0] @ soft.describe(b, [cb])[0])
    assert s_soft > 0.95 and s_soft > s_hard + 0.1


def test_soft_histograms_are_unit_norm_and_still_separate_colours():
    soft = HSVStripeDescriptor(HSVStripeConfig(soft=True))
    a, ca = _person((200, 30, 30), (30, 30, 160))
    b, cb = _person((30, 160, 30), (30, 30, 160))
    fa, fb = soft.describe(a, [ca])[0], soft.describe(b, [cb])[0]
    assert np.isclose(np.linalg.norm(fa), 1.0, atol=1e-5) and np.isclose(np.linalg.norm(fb), 1.0, atol=1e-5)
    assert float(fa @ fb) < 0.8          # the shirts differ: only the trousers stripe agrees
    assert float(fa @ fa) > 0.999


def _three_colour_person():
    """A 20x60 px person on a 20x100 image: hair 0-11, shirt 12-32, trousers 33-59 (rows)."""
    img = np.zeros((100, 20, 3), dtype=np.uint8)
    img[:12] = (40, 30, 20)
    img[12:33] = (200, 30, 30)
    img[33:60] = (30, 30, 160)
    mask = np.zeros((100, 20), bool)
    mask[:60] = True
    return img, mask, np.array([10.0, 30.0, 20.0, 60.0])


def test_stripes_follow_a_box_that_runs_past_the_image_bottom():
    desc = HSVStripeDescriptor()
    img, mask, box = _three_colour_person()
    whole = desc.describe(img, [Candidate(box, mask)])[0]
    # seen from close by the image ends at row 40: the trousers are mostly below it
    cut_img, cut_mask = img[:40], mask[:40]
    extended = desc.describe(cut_img, [Candidate(box, cut_mask)])[0]             # the whole person's box
    visible = desc.describe(cut_img, [Candidate(np.array([10.0, 20.0, 20.0, 40.0]), cut_mask)])[0]
    per = desc.dim // 3
    # head and shirt stripes land where the whole view has them; the legs' stripe holds the 7
    # visible trouser rows only (its histogram is normalised: the same colour as the whole view)
    assert np.allclose(extended[:per] / np.linalg.norm(extended[:per]), whole[:per] / np.linalg.norm(whole[:per]))
    assert float(extended @ whole) > 0.99
    # the box of the visible part alone stretches the stripes over it: shirt in the legs' stripe
    assert float(visible @ whole) < float(extended @ whole) - 0.15


def test_a_box_inside_the_image_is_described_as_its_own_crop():
    desc = HSVStripeDescriptor()
    img, mask, box = _three_colour_person()
    inside = desc.describe(img, [Candidate(box, mask)])[0]
    alone = desc.describe(img[:60].copy(), [Candidate(box, mask[:60])])[0]
    assert np.array_equal(inside, alone)
    past_top = desc.describe(img[20:].copy(), [Candidate(box - np.array([0.0, 20.0, 0.0, 0.0]), mask[20:])])[0]
    # a box starting 20 rows above the image: no head stripe, the shirt stripe partly
    assert not past_top[:desc.dim // 3].any() and float(past_top @ inside) > 0.7
