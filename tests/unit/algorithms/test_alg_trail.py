"""Trail following (algorithms/control/trail.py): the aim point along the breadcrumbs and the
lateral speed toward it, hand-computed."""

import math

import numpy as np
import pytest

from algorithms.control.trail import TrailConfig, TrailFollower
from algorithms.tracking.ground import Odometry


def _walk(trail: TrailFollower, points: list[tuple[float, float]], step: float = 0.05) -> None:
    """Feed the straight legs between ``points`` every ``step`` m."""
    for (ax, ay), (bx, by) in zip(points, points[1:]):
        n = max(1, int(round(math.hypot(bx - ax, by - ay) / step)))
        for k in range(n + 1):
            trail.add(np.array([ax + (bx - ax) * k / n, ay + (by - ay) * k / n]))


def test_aim_is_the_follow_distance_back_along_the_path_round_a_corner() -> None:
    trail = TrailFollower(TrailConfig(distance_m=2.5, spacing_m=0.01))
    _walk(trail, [(0.0, 0.0), (4.0, 0.0), (4.0, 1.5)])   # 4 m east, then 1.5 m north
    aim = trail.aim()
    # 1.5 m back up the north leg, 1.0 m more along the east leg: (3, 0), not the chord's point
    np.testing.assert_allclose(aim, [3.0, 0.0], atol=1e-6)


def test_no_aim_until_the_path_is_long_enough_and_no_duplicate_crumbs() -> None:
    trail = TrailFollower(TrailConfig(distance_m=2.5, spacing_m=0.1))
    assert trail.aim() is None and trail.lateral(Odometry()) == 0.0
    for _ in range(10):
        trail.add(np.array([1.0, 1.0]))     # a standing walker leaves one crumb
    assert len(trail) == 1
    _walk(trail, [(1.0, 1.0), (3.0, 1.0)])
    assert trail.aim() is None              # 2 m of path < 2.5 m
    trail.clear()
    assert len(trail) == 0


def test_a_jump_starts_a_new_path() -> None:
    trail = TrailFollower(TrailConfig(distance_m=2.5, spacing_m=0.01, max_gap_m=1.0))
    _walk(trail, [(0.0, 0.0), (5.0, 0.0)])
    assert trail.aim() is not None
    trail.add(np.array([5.0, 3.0]))   # re-acquired 3 m away: no path through what lies between
    assert len(trail) == 1 and trail.aim() is None
    _walk(trail, [(5.0, 3.0), (5.0, 6.0)])
    np.testing.assert_allclose(trail.aim(), [5.0, 3.5], atol=1e-6)


def test_lateral_speed_points_to_the_aim_side_and_is_capped() -> None:
    cfg = TrailConfig(enabled=True, distance_m=2.5, gain=1.5, max_lateral_mps=1.0, spacing_m=0.01)
    trail = TrailFollower(cfg)
    _walk(trail, [(0.0, 0.0), (5.0, 0.0)])  # aim (2.5, 0)
    # drone at (0, 0.4) facing east: the aim is 0.4 m to its right -> +0.6 m/s (+ = right)
    assert trail.lateral(Odometry(0.0, 0.4, 0.0)) == pytest.approx(0.6, abs=0.02)
    # facing north from (2.5, -2): the aim is 2 m ahead, on the axis -> 0
    assert trail.lateral(Odometry(2.5, -2.0, math.pi / 2)) == pytest.approx(0.0, abs=1e-6)
    # 1 m to the left of the path facing east: 1.5 m/s capped at 1.0, toward the left (-)
    assert trail.lateral(Odometry(0.0, -1.0, 0.0)) == pytest.approx(-1.0)
    off = TrailFollower(TrailConfig(enabled=False))
    _walk(off, [(0.0, 0.0), (5.0, 0.0)])
    assert off.lateral(Odometry(0.0, 0.4, 0.0)) == 0.0


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [1.0], [1.0, 2.0, 3.0]])
def test_bad_positions_are_refused(bad) -> None:
    with pytest.raises(ValueError, match="trail position"):
        TrailFollower().add(np.array(bad))


@pytest.mark.parametrize("kw", [{"distance_m": 0.0}, {"spacing_m": -1.0}, {"gain": -1.0}, {"max_points": 1}, {"max_gap_m": 0.0}])
def test_bad_config_is_refused(kw) -> None:
    with pytest.raises(ValueError, match="TrailConfig"):
        TrailConfig(**kw)
