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
