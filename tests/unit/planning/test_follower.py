"""Pure-pursuit follower: limits, reaching the end of straight and curved paths, symmetry, odometry."""
import math

import numpy as np
import pytest

from algorithms.planning.follower import FollowerConfig, PathFollower, integrate_pose
from algorithms.planning.geometry import body_to_world

CFG = FollowerConfig(max_speed=0.7, max_yaw_rate=0.9)


def _run(path, pose=(0.0, 0.0, 0.0), dt=0.05, steps=3000, cfg=CFG):
    f = PathFollower(cfg)
    f.reset(path, pose)
    actions = []
    while not f.done and len(actions) < steps:
        actions.append(f.step(dt))
    return f, np.array(actions)


def _arc(sign):
    a = np.linspace(0.25, math.pi, 8)
    return np.c_[2 * np.sin(a), sign * (2 - 2 * np.cos(a))]


@pytest.mark.parametrize("name,path", [
    ("straight", np.c_[np.linspace(0.5, 4.0, 8), np.zeros(8)]),
    ("curve_left", _arc(1.0)),
    ("curve_right", _arc(-1.0)),
    ("behind", np.c_[-np.linspace(0.4, 3.0, 8), np.linspace(0.1, 1.5, 8)]),
])
def test_reaches_end_within_limits(name, path):
    pose = (1.0, -2.0, 0.7)
    f, acts = _run(path, pose)
    assert f.done, name
    end = body_to_world(path[-1:], pose)[0]
    assert np.linalg.norm(f.pose[:2] - end) <= CFG.goal_tolerance_m + 0.02
    assert np.all(np.abs(acts[:, 0]) <= CFG.max_speed + 1e-9)
    assert np.all(np.abs(acts[:, 3]) <= CFG.max_yaw_rate + 1e-9)
    assert np.all(acts[:, 1] == 0) and np.all(acts[:, 2] == 0)
    assert np.all(acts[:, 0] >= 0)
    np.testing.assert_array_equal(f.step(0.05), np.zeros(4))  # done -> hover


def test_left_right_symmetric_and_sign_convention():
    _, left = _run(_arc(1.0))
    _, right = _run(_arc(-1.0))
    assert left.shape == right.shape
    np.testing.assert_allclose(left[:, 0], right[:, 0], atol=1e-9)
    np.testing.assert_allclose(left[:, 3], -right[:, 3], atol=1e-9)
    assert left[5, 3] < 0  # turning left (CCW) is a negative (counter-clockwise) yaw command


def test_random_paths_never_exceed_limits():
    rng = np.random.default_rng(0)
    for _ in range(20):
        wp = np.cumsum(rng.normal(size=(8, 2)) * 0.6, axis=0)
        _, acts = _run(wp, steps=800)
        assert np.all(np.abs(acts[:, 0]) <= CFG.max_speed + 1e-9)
        assert np.all(np.abs(acts[:, 3]) <= CFG.max_yaw_rate + 1e-9)


def test_path_is_re_expressed_in_the_current_body_frame():
    f = PathFollower(CFG)
    f.reset(np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]), (5.0, 5.0, math.pi))
    f.step(0.1, odometry=(4.0, 5.0, math.pi))  # moved 1 m forward (west)
    rem = f.remaining_body()
    np.testing.assert_allclose(rem[-1], [2.0, 0.0], atol=1e-9)
    f.step(0.1, pose_delta=(0.5, 0.0, math.pi / 2))  # 0.5 m forward, then turned left 90 deg
    np.testing.assert_allclose(f.remaining_body()[-1], [0.0, -1.5], atol=1e-9)


def test_dead_reckoning_matches_commands():
    pose = integrate_pose(np.zeros(3), np.array([1.0, 0.0, 0.0, -math.pi / 2]), 1.0)  # quarter circle left
    np.testing.assert_allclose(pose, [2 / math.pi, 2 / math.pi, math.pi / 2], atol=1e-9)
    pose = integrate_pose(np.zeros(3), np.array([0.0, 1.0, 0.0, 0.0]), 2.0)  # lateral + = right = -y
    np.testing.assert_allclose(pose, [0.0, -2.0, 0.0], atol=1e-12)


def test_bad_inputs():
    f = PathFollower()
    with pytest.raises(ValueError, match="dt"):
        f.step(0.0)
    with pytest.raises(ValueError, match="path"):
        f.reset(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="max_speed"):
        FollowerConfig(max_speed=-1.0)


def _fly(f, n=400, dt=0.05):
    pose = np.zeros(3)
    acts = []
    for _ in range(n):
        a = f.step(dt, odometry=pose)
        acts.append(a)
        pose = integrate_pose(pose, a, dt)
    return pose, np.array(acts)


def test_look_at_mode_flies_the_path_while_facing_the_target():
    cfg = FollowerConfig()
    path = np.stack([np.linspace(0.25, 2.0, 8), np.zeros(8)], axis=1)   # straight ahead, 2 m
    look = np.array([2.0, 2.0])                                          # target ahead-left, behind a wall
    f = PathFollower(cfg)
    f.reset(path, look_at=look)
    pose, acts = _fly(f)
    assert f.done
    assert np.linalg.norm(pose[:2] - [2.0, 0.0]) < 0.25                 # the path, not a turn towards the target
    assert abs(math.atan2(look[1] - pose[1], look[0] - pose[0]) - pose[2]) < 0.1   # camera on the target
    speeds = np.hypot(acts[:, 0], acts[:, 1])
    assert speeds.max() <= cfg.max_speed + 1e-9 and np.abs(acts[:, 3]).max() <= cfg.max_yaw_rate + 1e-9
    assert acts[0, 3] < 0                                                # target on the left: turn left (yaw_rate < 0)
    assert np.abs(acts[:, 1]).max() > 0.1                                # ... so the path is flown sideways


def test_look_at_mode_keeps_turning_to_the_target_once_done():
    f = PathFollower()
    f.reset(np.array([[0.05, 0.0]]), look_at=np.array([0.0, -3.0]))    # path shorter than the tolerance
    assert f.done
    a = f.step(0.1, odometry=np.zeros(3))
    assert a[0] == 0 and a[1] == 0 and a[3] > 0                         # target on the right: turn right
    with pytest.raises(ValueError, match="look_at"):
        f.reset(np.array([[1.0, 0.0]]), look_at=np.array([np.nan, 0.0]))


def test_look_at_point_moves_with_each_step_in_the_current_body_frame():
    f = PathFollower()
    f.reset(np.array([[0.05, 0.0]]), look_at=np.array([3.0, 0.0]))     # done at once: hover and face it
    assert f.step(0.1, odometry=np.zeros(3))[3] == pytest.approx(0.0)
    # the hidden target is now predicted to the right of the (unmoved) drone: turn right
    assert f.step(0.1, odometry=np.zeros(3), look_at=np.array([3.0, -2.0]))[3] > 0
    # ... and the point stays where it was put in the world once the drone turns towards it
    a = f.step(0.1, odometry=np.array([0.0, 0.0, math.atan2(-2.0, 3.0)]))
    assert a[3] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="look_at"):
        f.step(0.1, look_at=np.array([np.inf, 0.0]))
