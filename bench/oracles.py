"""Policies that steer on the simulator's ground truth (not trackers: they show what is
attainable): the oracle (`sim.OraclePolicy`), with the trail's or the peek's lateral speed on the
true positions. Blocking, cheap; they read ``info``'s truth.
"""
from __future__ import annotations

from typing import Optional

import numpy as np


class GroundTruthOracle:
    def __init__(self) -> None:
        from sim import OraclePolicy
        self.policy = OraclePolicy()

    def reset(self, world, obs, info) -> None:
        pass

    def act(self, obs, info) -> np.ndarray:
        return self.policy.act(obs, info)


class OracleTrail(GroundTruthOracle):
    """The oracle's forward / vertical / yaw commands, with the lateral speed of
    `algorithms.control.trail` on the ground-truth target positions and drone pose."""

    def reset(self, world, obs, info) -> None:
        from algorithms.control.trail import TrailConfig, TrailFollower
        self.trail = TrailFollower(TrailConfig(enabled=True, distance_m=self.policy.d_star))

    def act(self, obs, info) -> np.ndarray:
        a = self.policy.act(obs, info)
        a[1] = true_trail_lateral(self.trail, info)
        return a


class OraclePeek(GroundTruthOracle):
    """The oracle's forward / vertical / yaw commands, with the lateral speed of
    `algorithms.control.peek` on the ground truth: hidden is a visible fraction under the peek's
    ``max_visible``, the side from the target's true motion across the line of sight."""

    def reset(self, world, obs, info) -> None:
        from algorithms.control.peek import PeekConfig, PeekController
        self.peek = PeekController(PeekConfig(enabled=True))
        self._prev: Optional[np.ndarray] = None
        self._dt = float(world.config.dt)
        self.cross = 0.0   # the target's true speed across the line of sight at the last step, m/s

    def act(self, obs, info) -> np.ndarray:
        from algorithms.control.peek import cross_speed, hidden_side_from_motion
        a = self.policy.act(obs, info)
        target = np.asarray(info["target_pose"][:2], dtype=np.float64)
        side = None
        if self._prev is not None:
            hidden = float(info["visible_fraction"]) < self.peek.config.max_visible
            self.cross = cross_speed(target, (target - self._prev) / self._dt, np.asarray(info["drone_pose"][:2]))
            side = hidden_side_from_motion(hidden, self.cross, self.peek.config)
        self._prev = target
        a[1] = self.peek.update(side, self._dt)
        return a


def true_trail_lateral(trail, info: dict) -> float:
    """Add the ground-truth target position to ``trail`` (a `TrailFollower`); its lateral speed
    (m/s, + = right) at the true drone pose."""
    from algorithms.tracking.ground import Odometry
    trail.add(np.asarray(info["target_pose"][:2], dtype=np.float64))
    x, y, _, yaw = info["drone_pose"]
    return trail.lateral(Odometry(x, y, yaw))
