"""Category segmenter: every instance, image order, nothing that identifies the target."""

import itertools
import math

import numpy as np
import pytest

from sim.camera import CameraPose, Intrinsics
from sim.people import SHIRTS, TROUSERS, Appearance, humanoid_spec, colour_keys, walk_angles
from sim.render import BoxPart, Lighting, PyBulletRenderer
from sim.segmenter import CategorySegmenter, mask_box


def test_synthetic_order_and_min_pixels():
    seg = np.full((20, 30), -1, dtype=np.int32)
    seg[2:6, 20:25] = 7  # right
    seg[10:15, 3:6] = 3  # left
    seg[0:2, 10:12] = 9  # middle, 4 px
    seg[18, 0] = 5  # 1 px: dropped
    seg[5:8, 12:14] = 42  # not in the category
    inst, labels = CategorySegmenter(min_pixels=4).segment(seg, [7, 3, 9, 5])
    assert [tuple(b) for _, b in inst] == [(4.5, 12.5, 3, 5), (11.0, 1.0, 2, 2), (22.5, 4.0, 5, 4)]
    assert labels.dtype == np.uint8 and set(np.unique(labels)) == {0, 1, 2, 3}
    for k, (m, _) in enumerate(inst, start=1):
        assert np.array_equal(labels == k, m)
    assert not labels[seg == 42].any()
    assert mask_box(seg == 3).tolist() == [4.5, 12.5, 3, 5]


@pytest.fixture(scope="module")
def three_people():
    r = PyBulletRenderer()
    r.add_box(BoxPart((6, 6, 0.01)), (0, 0, -0.01))
    apps = [Appearance(SHIRTS[0], TROUSERS[0], (0.9, 0.8, 0.7), (0.1, 0.1, 0.1)),
            Appearance(SHIRTS[0], TROUSERS[3], (0.9, 0.8, 0.7), (0.1, 0.1, 0.1)),  # look-alike
            Appearance(SHIRTS[2], TROUSERS[1], (0.6, 0.4, 0.3), (0.5, 0.3, 0.1))]
    places = [(4.0, 1.2, 3.0), (5.0, -0.3, 0.2), (3.5, -1.3, 1.5)]
    hs = []
    for app, (x, y, yaw) in zip(apps, places):
        h = r.add_articulated(humanoid_spec(app), (x, y, 0.0), yaw)
        r.set_joint_angles(h, walk_angles(1.0, 1.0))
        hs.append(h)
    yield r, hs, apps
    r.close()


def _render(r):
    return r.render(CameraPose(0.0, 0.0, 1.5, 0.0, math.radians(-8)), Intrinsics(160, 120, 82.6), Lighting())


def test_real_render_every_instance_any_handle_order(three_people):
    r, hs, _ = three_people
    seg = _render(r).seg
    seg_ = CategorySegmenter(4)
    ref, ref_labels = seg_.segment(seg, hs)
    assert len(ref) == 3
    union = np.isin(seg, hs)
    assert np.array_equal(ref_labels > 0, union)
    lefts = [b[0] - b[2] / 2 for _, b in ref]
    assert lefts == sorted(lefts)
    for perm in itertools.permutations(hs):
        inst, labels = seg_.segment(seg, perm)
        assert np.array_equal(labels, ref_labels)
        assert all(np.array_equal(m, m0) and np.array_equal(b, b0) for (m, b), (m0, b0) in zip(inst, ref))


def test_swapping_identity_changes_nothing(three_people):
    """Swap the appearances of two people (who is 'the target'): masks and labels stay the same."""
    r, hs, apps = three_people
    seg_ = CategorySegmenter(4)
    _, before = seg_.segment(_render(r).seg, hs)
    for h, app in ((hs[0], apps[1]), (hs[1], apps[0])):
        for part, key in enumerate(colour_keys()):
            r.set_color(h, part - 1, (*getattr(app, key), 1.0))
    _, after = seg_.segment(_render(r).seg, hs)
    assert np.array_equal(before, after)
