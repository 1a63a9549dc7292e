"""Peek (algorithms/control/peek.py): when the target counts as partly hidden, the side it walked
behind, and the lateral speed away from it with its memory, hand-computed."""

import numpy as np
import pytest

from algorithms.control.peek import PeekConfig, PeekController, cross_speed, hidden_side_from_motion, partly_hidden
from algorithms.types import box_from_mask


def _person(h: int = 70, top: int = 20, cx: int = 80) -> np.ndarray:
    """(120, 160) mask of a standing person ``h`` px tall: head, torso and legs ``0.3 h`` wide,
    thin arms outside them (a silhouette's outer columns are sparse)."""
    m = np.zeros((120, 160), dtype=bool)
    half = int(0.15 * h)
    m[top:top + int(0.15 * h), cx - half // 2:cx + half // 2] = True          # head
    m[top + int(0.15 * h):top + h, cx - half:cx + half] = True                 # torso and legs
    arm = slice(top + int(0.2 * h), top + int(0.6 * h))
    m[arm, cx - half - 3:cx - half] = True
    m[arm, cx + half:cx + half + 3] = True
    return m


def test_partly_hidden_compares_the_instance_box_with_the_expected_box() -> None:
    expected = np.array([80.0, 55.0, 25.0, 70.0])
    assert not partly_hidden(box_from_mask(_person()), expected)
    legs = _person()
    legs[60:, :] = False                     # a car hides the legs: shorter than 0.8 x 70 px
    assert partly_hidden(box_from_mask(legs), expected)
    side = _person()
    side[:, :84] = False                     # narrower than 0.8 x 25 px
    assert partly_hidden(box_from_mask(side), expected)
    with pytest.raises(ValueError, match="box"):
        partly_hidden(np.zeros(3), expected)
    with pytest.raises(ValueError, match="expected"):
        partly_hidden(box_from_mask(_person()), np.array([80.0, np.nan, 25.0, 70.0]))


def test_cross_speed_and_the_side_the_target_walks_behind() -> None:
    # drone at the origin looking along +x at a target 3 m ahead walking +y (to the drone's left)
    v = cross_speed(np.array([3.0, 0.0]), np.array([0.0, 1.0]), np.array([0.0, 0.0]))
    assert v == pytest.approx(-1.0)
    assert cross_speed(np.array([3.0, 0.0]), np.array([1.0, 0.0]), np.zeros(2)) == pytest.approx(0.0)
    assert cross_speed(np.zeros(2), np.ones(2), np.zeros(2)) == 0.0
    cfg = PeekConfig(min_cross_mps=0.2)
    assert hidden_side_from_motion(True, v, cfg) == -1      # walks left behind it: hidden left first
    assert hidden_side_from_motion(True, 0.5, cfg) == 1
    assert hidden_side_from_motion(True, 0.1, cfg) == 0     # too slow across to tell
    assert hidden_side_from_motion(False, v, cfg) == 0      # in full view: no slide


def test_slides_away_from_the_hidden_side_and_remembers_it_for_memory_s() -> None:
    peek = PeekController(PeekConfig(enabled=True, speed_mps=0.8, memory_s=1.0))
    assert peek.update(-1, 0.1) == pytest.approx(0.8)   # hidden on the left -> slide right (+)
    # nothing new to look at: keep sliding for 1 s, then stop
    assert [peek.update(None, 0.25) for _ in range(5)] == pytest.approx([0.8] * 4 + [0.0])
    assert peek.update(1, 0.1) == pytest.approx(-0.8)
    assert peek.update(0, 0.1) == 0.0                   # nothing hidden: no slide, and none remembered
    assert peek.update(None, 0.1) == 0.0
    peek.update(1, 0.1)
    peek.reset()
    assert peek.update(None, 0.1) == 0.0


def test_disabled_slides_never_and_on_is_the_default() -> None:
    assert PeekController(PeekConfig(enabled=False)).update(-1, 0.1) == 0.0
    assert PeekConfig().enabled   # on by default since session 38


@pytest.mark.parametrize("kw", [{"speed_mps": -1.0}, {"memory_s": -0.1}, {"min_cross_mps": -1.0},
                                {"max_visible": 0.0}, {"max_visible": 1.5}])
def test_bad_config_is_refused(kw) -> None:
    with pytest.raises(ValueError, match="PeekConfig"):
        PeekConfig(**kw)
