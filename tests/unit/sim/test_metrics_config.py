"""Metrics (hand-computed rewards, visibility, termination) and config validation."""

import math

import pytest

from sim.config import MetricsConfig, WorldConfig
from sim.maps import MAP_NAMES
from sim.metrics import (EpisodeStats, aggregate, is_terminated, is_truncated, is_visible, next_invisible_streak,
                         step_reward)

CFG = MetricsConfig()


@pytest.mark.parametrize("rho,theta,expected", [
    (2.5, 0.0, 1.0),
    (5.0, math.pi / 8, 1.0 - 2.5 / 7.5 - 0.5),
    (0.0, -math.pi / 4, 1.0 - 2.5 / 7.5 - 1.0),
    (10.0, math.pi / 2, 1.0 - 1.0 - 2.0),
])
def test_reward_hand_computed(rho, theta, expected):
    assert step_reward(rho, theta, CFG) == pytest.approx(expected, abs=1e-12)


def test_visibility_rule():
    assert is_visible(3.0, 0.1, 0.5, 100, CFG)
    assert not is_visible(7.51, 0.0, 1.0, 100, CFG)  # out of range
    assert not is_visible(3.0, math.radians(45.1), 1.0, 100, CFG)  # out of the angle
    assert not is_visible(3.0, 0.0, 0.19, 100, CFG)  # occluded
    assert not is_visible(3.0, 0.0, 1.0, 3, CFG)  # too few pixels
    assert is_visible(7.5, math.radians(45.0), 0.2, 4, CFG)  # limits are inclusive


def test_fifty_invisible_steps_terminate_fortynine_do_not():
    streak = 0
    for _ in range(49):
        streak = next_invisible_streak(streak, False)
    assert streak == 49 and not is_terminated(streak, CFG)
    assert is_terminated(next_invisible_streak(streak, False), CFG)
    assert next_invisible_streak(streak, True) == 0
    assert not is_truncated(499, CFG) and is_truncated(500, CFG)


def test_aggregate():
    a = EpisodeStats()
    for _ in range(3):
        a.add(0.5, True)
    a.reached_max = True
    b = EpisodeStats()
    b.add(-1.0, False)
    agg = aggregate([a, b])
    assert agg["AR"] == pytest.approx((1.5 - 1.0) / 2)
    assert agg["EL"] == pytest.approx(2.0)
    assert agg["SR"] == pytest.approx(0.5)
    c = EpisodeStats(reached_max=True, visible_at_end=False)
    assert not c.success


def test_unknown_map_lists_known_maps():
    with pytest.raises(ValueError) as e:
        WorldConfig(map_name="moon_base")
    assert "moon_base" in str(e.value)
    for name in MAP_NAMES:
        assert name in str(e.value)


@pytest.mark.parametrize("field,value", [
    ("image_width", -160), ("image_height", 0), ("dt", -0.1), ("n_distractors", -1), ("max_v_xy", -2.0),
    ("max_steps", 0), ("lost_steps", -5), ("visible_fraction_threshold", 1.5), ("fov_diag_deg", -1.0),
])
def test_bad_field_is_named(field, value):
    with pytest.raises(ValueError, match=field):
        WorldConfig(**{field: value})


def test_altitude_range_checked():
    with pytest.raises(ValueError, match="z_min"):
        WorldConfig(z_min=3.0, z_max=1.0)
