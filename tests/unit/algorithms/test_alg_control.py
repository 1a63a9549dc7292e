"""PID and the box-following controller (signs per docs/CONVENTIONS.md)."""


import numpy as np
import pytest

from algorithms.control.follow import FollowConfig, FollowController
from algorithms.control.pid import PID, PIDConfig


def test_pid_terms_and_dt():
    pid = PID(PIDConfig(kp=2.0, ki=1.0, kd=0.5, output_limit=100, integral_limit=100))
    assert pid.update(1.0, 0.1) == pytest.approx(2.0 + 0.1)          # no derivative on the first step
    assert pid.update(1.5, 0.1) == pytest.approx(3.0 + 0.25 + 0.5 * 5.0)
    assert pid.update(1.5, 0.0) == pytest.approx(pid.output)            # dt 0: hold


def test_pid_antiwindup_output_and_slew():
    pid = PID(PIDConfig(kp=0.0, ki=1.0, output_limit=10, integral_limit=0.5))
    for _ in range(100):
        u = pid.update(1.0, 0.1)
    assert u == pytest.approx(0.5)                                      # clamped integral
    assert pid.update(-1.0, 0.1) == pytest.approx(0.4)                  # unwinds immediately
    pid = PID(PIDConfig(kp=10.0, output_limit=1.0, slew_limit=2.0))
    assert pid.update(1.0, 0.1) == pytest.approx(0.2)                   # 2/s * 0.1 s
    assert pid.update(1.0, 1.0) == pytest.approx(1.0)                   # output limit
    with pytest.raises(ValueError):
        pid.update(float("nan"), 0.1)


def test_follow_signs():
    fc = FollowController(FollowConfig(desired_height_frac=0.5, desired_cy_frac=0.5))
    size = (160, 120)
    # right of centre, small, above centre -> turn right (+yaw), forward (+), climb (+)
    a = fc.act(np.array([140.0, 20.0, 10.0, 20.0]), size, 0.05)
    assert a[0] > 0 and a[1] == 0 and a[2] > 0 and a[3] > 0
    fc.reset()
    # left, too big, below -> turn left, back off, descend
    a = fc.act(np.array([20.0, 100.0, 60.0, 110.0]), size, 0.05)
    assert a[0] < 0 and a[2] < 0 and a[3] < 0
    fc.reset()
    a = fc.act(np.array([80.0, 60.0, 30.0, 60.0]), size, 0.05)   # centred, desired size
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    np.testing.assert_array_equal(fc.act(None, size, 0.05), np.zeros(4))
    # the vertical set point: a box centred at 0.62 H holds altitude with desired_cy_frac=0.62
    fc2 = FollowController(FollowConfig(desired_height_frac=0.5, desired_cy_frac=0.62))
    assert fc2.act(np.array([80.0, 0.62 * 120, 30.0, 60.0]), size, 0.05)[2] == pytest.approx(0.0)
