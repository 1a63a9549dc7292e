"""Coasting along obstacles (algorithms/tracking/obstacle_coast.py), hand-computed on a wall."""

import math

import numpy as np
import pytest

from algorithms.tracking.obstacle_coast import slide_path, slide_step


def _wall(x: float, y: float) -> bool:
    """Free everywhere except the half-plane x >= 2 m (a wall across the walker's way)."""
    return x < 2.0


def test_a_free_step_is_the_constant_velocity_step() -> None:
    p, v = slide_step(np.array([0.0, 0.0]), np.array([1.0, 0.5]), 0.1, _wall)
    np.testing.assert_allclose(p, [0.1, 0.05])
    np.testing.assert_allclose(v, [1.0, 0.5])


def test_a_step_into_the_wall_turns_along_it_at_the_same_speed() -> None:
    # heading 30 deg left of the wall's normal, 0.08 m short of it: 0.0866 m ahead is in the wall
    heading = math.radians(30.0)
    v0 = np.array([math.cos(heading), math.sin(heading)])
    p, v = slide_step(np.array([1.92, 0.0]), v0, 0.1, _wall)
    assert math.hypot(*v) == pytest.approx(1.0)
    assert p[0] < 2.0                                            # stayed out of the wall
    # the smallest turn in 10 deg steps whose step is free: +10 deg (0.0766 m across), not -10
    assert math.degrees(math.atan2(v[1], v[0])) == pytest.approx(40.0)
    np.testing.assert_allclose(p, [1.92 + 0.1 * math.cos(math.radians(40)), 0.1 * math.sin(math.radians(40))])


def test_head_on_the_tie_turns_left_first() -> None:
    _, v = slide_step(np.array([1.99, 0.0]), np.array([1.0, 0.0]), 0.1, _wall)
    assert v[1] > 0 and abs(v[0]) < 1e-9 + math.cos(math.radians(80))


def test_no_free_direction_stops_the_point_and_nothing_to_slide_along_keeps_the_step() -> None:
    p, v = slide_step(np.array([0.0, 0.0]), np.array([1.0, 0.0]), 0.1, lambda x, y: x == 0.0 and y == 0.0)
    np.testing.assert_allclose(p, [0.0, 0.0])
    np.testing.assert_allclose(v, [0.0, 0.0])
    inside = np.array([3.0, 0.0])                                 # already in the wall: plain step
    p, _ = slide_step(inside, np.array([1.0, 0.0]), 0.1, _wall)
    np.testing.assert_allclose(p, [3.1, 0.0])


def test_a_path_runs_along_the_wall_and_decays_like_the_filter() -> None:
    times = np.array([0.5, 1.0, 2.0, 4.0])
    heading = math.radians(20.0)
    path = slide_path(np.array([1.0, 0.0]), np.array([math.cos(heading), math.sin(heading)]), times, _wall)
    assert np.all(path[:, 0] < 2.0)
    assert np.all(np.diff(path[:, 1]) > 0)                         # on along the wall, not stuck
    free = slide_path(np.zeros(2), np.array([1.0, 0.0]), np.array([1.0, 3.0]), lambda x, y: True, tau_s=3.0)
    q = math.exp(-0.05 / 3.0)   # step, then decay, every 0.05 s: a geometric sum of the steps
    np.testing.assert_allclose(free[:, 0], [0.05 * (1 - q ** n) / (1 - q) for n in (20, 60)], atol=1e-9)


def test_bad_inputs_get_clear_errors() -> None:
    with pytest.raises(ValueError, match="dt"):
        slide_step(np.zeros(2), np.ones(2), 0.0, _wall)
    with pytest.raises(ValueError, match="finite"):
        slide_step(np.array([np.nan, 0.0]), np.ones(2), 0.1, _wall)
    with pytest.raises(ValueError, match="increasing"):
        slide_path(np.zeros(2), np.ones(2), np.array([1.0, 0.5]), _wall)
    with pytest.raises(ValueError, match="tau_s"):
        slide_path(np.zeros(2), np.ones(2), np.array([1.0]), _wall, tau_s=0.0)
