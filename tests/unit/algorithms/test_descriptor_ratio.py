"""HSV stripes v3: the stripes' brightness ratios tell a light from a dark version of one hue
(beige from khaki trousers under the same shirt) and survive a global lighting change."""
import numpy as np
import pytest

from algorithms.perception.descriptor import HSVStripeConfig, HSVStripeDescriptor
from algorithms.types import Candidate

BEIGE, KHAKI, PURPLE = (204, 191, 153), (115, 102, 77), (153, 51, 178)   # sim/people.py palettes x 255


def _person(trousers, light=1.0):
    img = np.zeros((60, 20, 3), dtype=np.uint8)
    img[:12] = np.clip(np.array((40, 30, 20)) * light, 0, 255)
    img[12:33] = np.clip(np.array(PURPLE) * light, 0, 255)
    img[33:] = np.clip(np.array(trousers) * light, 0, 255)
    return img, Candidate(np.array([10.0, 30.0, 20.0, 60.0]), None)


def _sim(desc, a, b):
    return float(desc.describe(a[0], [a[1]])[0] @ desc.describe(b[0], [b[1]])[0])


def test_ratio_blocks_separate_beige_from_khaki_where_v2_does_not():
    v2 = HSVStripeDescriptor()
    v3 = HSVStripeDescriptor(HSVStripeConfig(ratio_bins=6))
    assert v3.name == "hsv_stripes_v3" and v3.dim == v2.dim + 2 * 6
    beige, khaki = _person(BEIGE), _person(KHAKI)
    assert _sim(v2, beige, khaki) > 0.9                     # one hue, same saturation bins
    assert _sim(v3, beige, khaki) < _sim(v2, beige, khaki) - 0.05


def test_ratio_blocks_survive_a_global_lighting_change():
    v2 = HSVStripeDescriptor()
    v3 = HSVStripeDescriptor(HSVStripeConfig(ratio_bins=6))
    n2 = v2.dim
    for light in (0.6, 0.8, 1.2):
        a, b = _person(BEIGE), _person(BEIGE, light=light)
        fa, fb = v3.describe(a[0], [a[1]])[0], v3.describe(b[0], [b[1]])[0]
        # the ratio blocks of a person under another light are those of the same person
        assert np.allclose(fa[n2:], fb[n2:], atol=0.02)   # up to uint8 rounding
        assert _sim(v3, a, b) >= _sim(v2, a, b) - 1e-6
        assert _sim(v3, _person(BEIGE, light), _person(KHAKI, light)) < _sim(v2, _person(BEIGE, light),
                                                                           _person(KHAKI, light)) - 0.05


def test_features_stay_unit_norm_and_an_empty_stripe_gives_empty_ratio_blocks():
    v3 = HSVStripeDescriptor(HSVStripeConfig(ratio_bins=6))
    img, cand = _person(BEIGE)
    f = v3.describe(img, [cand])[0]
    assert np.isclose(np.linalg.norm(f), 1.0, atol=1e-5)
    mask = np.zeros((60, 20), bool)
    mask[:33] = True                                          # legs masked out: no lower stripe
    g = v3.describe(img, [Candidate(cand.box, mask)])[0]
    assert np.isclose(np.linalg.norm(g), 1.0, atol=1e-5)
    assert np.all(g[-6:] == 0.0) and np.any(g[-12:-6] != 0.0)   # shirt/legs ratio empty, head/shirt kept


def test_v2_is_unchanged_by_the_new_fields():
    img, cand = _person(BEIGE)
    assert np.array_equal(HSVStripeDescriptor().describe(img, [cand]),
                          HSVStripeDescriptor(HSVStripeConfig(ratio_bins=0, ratio_weight=3.0)).describe(img, [cand]))


@pytest.mark.parametrize("kw", [{"ratio_bins": -1}, {"ratio_bins": 6, "ratio_range": 0.0},
                                {"ratio_bins": 6, "ratio_weight": 0.0}])
def test_bad_ratio_settings_are_refused(kw):
    with pytest.raises(ValueError, match="ratio"):
        HSVStripeConfig(**kw)
