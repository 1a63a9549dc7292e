"""LookScan: the sweep of the point a recovery path faces (pure geometry), in the lock-step hook
and in the service's merge alike."""
import math

import numpy as np
import pytest

from algorithms.planning.recovery import LookScan


def test_the_scan_swings_the_point_about_the_drone_by_a_sine_of_time():
    scan = LookScan(amplitude_deg=35.0, period_s=2.5, delay_s=0.0)
    p = np.array([2.0, 0.0])                                           # 2 m straight ahead
    assert np.allclose(scan.swing(p, 0.0), p)
    left = scan.swing(p, 2.5 / 4)                                      # a quarter period: 35 deg left
    assert np.allclose(left, [2 * math.cos(math.radians(35)), 2 * math.sin(math.radians(35))])
    right = scan.swing(p, 3 * 2.5 / 4)
    assert np.allclose(right, [left[0], -left[1]])
    assert np.isclose(np.linalg.norm(scan.swing(np.array([1.0, 3.0]), 0.3)), math.hypot(1.0, 3.0))  # range kept
    assert np.allclose(LookScan(0.0).swing(p, 0.7), p)                 # off
    late = LookScan(35.0, 2.5, delay_s=1.0)                            # the default waits 1 s
    assert late.angle(0.99) == 0.0 and np.isclose(late.angle(1.0 + 2.5 / 4), math.radians(35))


def test_bad_scan_settings_are_refused():
    for amp, period, delay in ((-1.0, 2.5, 1.0), (90.0, 2.5, 1.0), (35.0, 0.0, 1.0), (35.0, 2.5, -0.1)):
        with pytest.raises(ValueError, match="LookScan"):
            LookScan(amp, period, delay)


def test_the_recovery_hook_sweeps_the_camera_while_it_follows_a_path():
    from algorithms.planning.planner import Path
    from algorithms.planning.recovery import PlanSchedule, RecoveryController

    class LongPath:   # a real Planner interface: 8 m straight ahead
        def plan(self, image, box_norm, seed=None):
            return Path(np.array([[float(k), 0.0] for k in range(1, 9)]))

    img, box = np.zeros((120, 160, 3), np.uint8), np.array([0.5, 0.55, 0.15, 0.5])   # target ahead
    yaw = {}
    for amp in (35.0, 0.0):
        hook = RecoveryController(LongPath(), dt=0.1, schedule=PlanSchedule(replan_every=1000, max_plans=1),
                                  direct_when_clear=False, scan=LookScan(amp))
        yaw[amp] = [hook(img, box)[3] for _ in range(35)]
    # facing a point straight ahead the camera holds still; swept (after the 1 s delay), it turns
    # left (yaw < 0) in the first half period and right (yaw > 0) in the second
    assert max(abs(y) for y in yaw[0.0]) < 1e-6 and max(abs(y) for y in yaw[35.0][:10]) < 1e-6
    assert min(yaw[35.0][10:20]) < -0.3 and max(yaw[35.0][22:35]) > 0.3
    hook.reset()
    assert hook._t == 0.0                                              # a new loss starts a new sweep
