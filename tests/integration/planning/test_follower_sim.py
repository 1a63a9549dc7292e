"""The follower drives the simulator's drone kinematics (sim.drone) along a planned path.

Checks the action sign conventions end to end: commands from PathFollower, integrated by
sim.drone.step_drone, bring the drone to the path's end; dead reckoning agrees with the sim.
"""
import math

import numpy as np

from algorithms.planning.follower import FollowerConfig, PathFollower, integrate_pose
from algorithms.planning.geometry import body_to_world
from sim.drone import DroneLimits, DronePose, step_drone


def _fly(path, pose0, use_odometry, dt=0.1, steps=600):
    lim = DroneLimits()
    boxes = np.zeros((0, 5))
    f = PathFollower(FollowerConfig())
    f.reset(path, pose0)
    pose = DronePose(pose0[0], pose0[1], 1.6, pose0[2])
    for _ in range(steps):
        odo = (pose.x, pose.y, pose.yaw) if use_odometry else None
        a = f.step(dt, odometry=odo)
        if f.done:
            break
        pose, hit, _ = step_drone(pose, a, dt, lim, boxes)
        assert not hit
    return f, pose


def test_follower_reaches_the_end_in_the_sim_kinematics():
    a = np.linspace(0.3, math.pi / 2, 8)
    for sign in (1.0, -1.0):
        path = np.c_[2.5 * np.sin(a), sign * 2.5 * (1 - np.cos(a))]  # quarter circle left / right
        pose0 = (2.0, -1.0, 0.4)
        end = body_to_world(path[-1:], pose0)[0]
        for odo in (True, False):
            f, pose = _fly(path, pose0, odo)
            assert f.done
            assert math.hypot(pose.x - end[0], pose.y - end[1]) < 0.3, (sign, odo, pose, end)


def test_dead_reckoning_matches_sim_drone():
    lim = DroneLimits()
    pose = DronePose(0.0, 0.0, 1.6, 0.3)
    est = np.array([0.0, 0.0, 0.3])
    rng = np.random.default_rng(0)
    for _ in range(50):
        act = np.array([rng.uniform(0, 0.8), rng.uniform(-0.3, 0.3), 0.0, rng.uniform(-1, 1)])
        pose, _, _ = step_drone(pose, act, 0.02, lim, np.zeros((0, 5)))
        est = integrate_pose(est, act, 0.02)
    assert math.hypot(pose.x - est[0], pose.y - est[1]) < 0.02
    assert abs((pose.yaw - est[2] + math.pi) % (2 * math.pi) - math.pi) < 1e-6
