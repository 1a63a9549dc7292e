"""Drone command conversions, clipping and collision resolution."""

import math

import numpy as np
import pytest

from sim.camera import Intrinsics, bearing_and_range
from sim.collision import move_circle
from sim.drone import DroneLimits, DronePose, clip_action, command_to_world, step_drone, world_to_command

LIM = DroneLimits()


def test_signs_follow_conventions():
    # facing north (yaw = pi/2): forward = +y, lateral right = +x, yaw_rate + = clockwise (yaw decreases)
    vx, vy, vz, yd = command_to_world(np.array([1.0, 0.0, 0.0, 0.0]), math.pi / 2)
    assert vx == pytest.approx(0.0, abs=1e-12) and vy == pytest.approx(1.0)
    vx, vy, _, _ = command_to_world(np.array([0.0, 1.0, 0.0, 0.0]), math.pi / 2)
    assert vx == pytest.approx(1.0) and vy == pytest.approx(0.0, abs=1e-12)
    assert command_to_world(np.array([0.0, 0.0, 0.5, 1.0]), 0.3)[2:] == (0.5, -1.0)
    a = np.array([0.3, -0.7, 0.2, 0.9])
    assert np.allclose(world_to_command(*command_to_world(a, 1.1), 1.1), a)


def test_bearing_positive_to_the_right():
    rho, theta = bearing_and_range(0.0, 0.0, math.pi / 2, 1.0, 1.0)  # facing north, target north-east
    assert rho == pytest.approx(math.sqrt(2)) and theta == pytest.approx(math.pi / 4)


def test_fov_from_diagonal():
    intr = Intrinsics(160, 120, 82.6)
    t = math.tan(math.radians(41.3))
    assert math.tan(intr.hfov / 2) == pytest.approx(t * 0.8)
    assert math.tan(intr.vfov / 2) == pytest.approx(t * 0.6)
    assert intr.fx == pytest.approx(intr.fy)


def test_clip_limits():
    a = clip_action(np.array([3.0, 4.0, -5.0, 9.0]), LIM)
    assert math.hypot(a[0], a[1]) == pytest.approx(2.0) and a[0] / a[1] == pytest.approx(0.75)
    assert a[2] == -1.0 and a[3] == 1.75
    with pytest.raises(ValueError, match="action"):
        clip_action(np.array([np.nan, 0, 0, 0]), LIM)
    with pytest.raises(ValueError, match="action"):
        clip_action(np.zeros(3), LIM)


def test_no_tunnelling_through_thin_wall_and_sliding():
    wall = np.array([[1.0, 0.0, 0.05, 5.0, 3.6]])  # thin wall at x = 1
    x, y, hit = move_circle(0.0, 0.0, 1.5, 5.0, 1.0, 0.15, wall)  # huge step diagonally into it
    assert hit and x <= 1.0 - 0.05 - 0.15 + 1e-9 and y == pytest.approx(1.0)  # slid along
    x, y, hit = move_circle(0.0, 0.0, 1.5, 0.5, 0.0, 0.15, wall)
    assert not hit and x == pytest.approx(0.5)


def test_fly_over_low_box_and_land_on_it():
    car = np.array([[1.0, 0.0, 0.5, 0.5, 1.5]])
    x, _, hit = move_circle(0.0, 0.0, 2.0, 2.0, 0.0, 0.15, car)
    assert not hit and x == pytest.approx(2.0)
    pose, hit, _ = step_drone(DronePose(1.0, 0.0, 1.7, 0.0), np.array([0, 0, -1.0, 0]), 0.5, LIM, car)
    assert hit and pose.z == pytest.approx(1.65)


def test_altitude_clamp():
    boxes = np.zeros((0, 5))
    pose, _, _ = step_drone(DronePose(0, 0, 2.95, 0), np.array([0, 0, 1.0, 0]), 1.0, LIM, boxes)
    assert pose.z == 3.0
    pose, _, _ = step_drone(DronePose(0, 0, 0.6, 0), np.array([0, 0, -1.0, 0]), 1.0, LIM, boxes)
    assert pose.z == 0.5
    pose, _, _ = step_drone(DronePose(0, 0, 1.0, 0), np.array([0, 0, 0, 1.0]), 0.5, LIM, boxes)
    assert pose.yaw == pytest.approx(-0.5)
