"""Pure-pursuit path follower: body-frame waypoints -> velocity actions.

The path is given in the body frame at plan time and stored in an odometry frame anchored at the
pose passed to ``reset``. With a ``look_at`` point (where the box says the hidden target is) the
follower flies the path holonomically -- forward and lateral velocity towards the pursuit point --
while it yaws to keep the camera on that point, so the target is in view the moment a line of
sight opens, and it keeps facing it once the path ends; without one it is a unicycle pure pursuit
(yaw along the path, no lateral velocity). Each step updates the pose each ``step`` updates the pose (from odometry, from a body-frame pose
delta, or by integrating the previously commanded velocities over ``dt``) and re-expresses the path
in the current body frame. Left and right turns use the same gains and limits (no asymmetry).

Action (docs/CONVENTIONS.md): ``[v_forward m/s, v_lateral m/s (+ right), v_vertical m/s (+ up),
yaw_rate rad/s (+ clockwise)]``; this follower commands v_vertical = 0.
Pure computation, never blocks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from algorithms.planning.geometry import body_to_world, wrap_angle, world_to_body

if TYPE_CHECKING:
    from algorithms.planning.planner import Path


@dataclass(frozen=True)
class FollowerConfig:
    """Pure-pursuit settings.

    Attributes:
        lookahead_m: distance along the path of the pursuit point.
        max_speed: forward speed limit (m/s).
        min_speed: speed floor while the goal is ahead and roughly in front (m/s), so the end is reached.
        max_yaw_rate: |yaw rate| limit (rad/s).
        slowdown_m: speed ramps down linearly within this distance of the end.
        goal_tolerance_m: done when the end is closer than this.
        turn_in_place_rad: when the pursuit point is more than this off the nose, v = 0 and only yaw
            (unicycle mode only).
        look_yaw_gain: yaw rate (rad/s) per radian of bearing to the ``look_at`` point.
    """

    lookahead_m: float = 0.6
    max_speed: float = 0.8
    min_speed: float = 0.1
    max_yaw_rate: float = 1.2
    slowdown_m: float = 0.8
    goal_tolerance_m: float = 0.15
    turn_in_place_rad: float = math.radians(75.0)
    look_yaw_gain: float = 2.0

    def __post_init__(self) -> None:
        for name in ("lookahead_m", "max_speed", "max_yaw_rate", "slowdown_m", "goal_tolerance_m", "turn_in_place_rad",
                     "look_yaw_gain"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FollowerConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.min_speed <= self.max_speed:
            raise ValueError(f"FollowerConfig.min_speed must be in [0, max_speed], got {self.min_speed}")


def action_from_body_velocity(v_x: float, v_y: float, v_z: float, omega: float) -> np.ndarray:
    """Body velocities (x fwd, y left, z up, omega CCW) -> action [v_f, v_l(+right), v_v(+up), yaw_rate(+cw)]."""
    return np.array([v_x, -v_y, v_z, -omega], dtype=np.float64)


def body_velocity_from_action(action: np.ndarray) -> tuple[float, float, float, float]:
    """Inverse of :func:`action_from_body_velocity`."""
    a = np.asarray(action, dtype=np.float64).reshape(4)
    return float(a[0]), float(-a[1]), float(a[2]), float(-a[3])


def integrate_pose(pose: np.ndarray, action: np.ndarray, dt: float) -> np.ndarray:
    """Dead-reckon (x, y, yaw) by applying ``action`` for ``dt`` seconds (exact for constant velocity)."""
    vx, vy, _, om = body_velocity_from_action(action)
    x, y, yaw = (float(v) for v in pose)
    if abs(om) < 1e-9:
        dx, dy = vx * dt, vy * dt
    else:  # exact arc for constant body velocity and yaw rate
        s, c = math.sin(om * dt), 1.0 - math.cos(om * dt)
        dx, dy = (vx * s - vy * c) / om, (vx * c + vy * s) / om
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([x + cy * dx - sy * dy, y + sy * dx + cy * dy, float(wrap_angle(yaw + om * dt))])


class PathFollower:
    """Pure pursuit over a body-frame path. Use: ``reset(path, pose)``, then ``step(dt, ...)`` each tick."""

    def __init__(self, config: FollowerConfig | None = None) -> None:
        self.config = config or FollowerConfig()
        self._path = np.zeros((1, 2))
        self._cum = np.zeros(1)
        self._pose = np.zeros(3)
        self._last = np.zeros(4)
        self._progress = 0.0
        self._done = True
        self._look: np.ndarray | None = None

    # ------------------------------------------------------------------ state
    @property
    def done(self) -> bool:
        """True once the end of the path was reached (or no path was set)."""
        return self._done

    @property
    def pose(self) -> np.ndarray:
        """Current (x, y, yaw) estimate in the odometry frame of ``reset``."""
        return self._pose.copy()

    def remaining_body(self) -> np.ndarray:
        """(M, 2) rest of the path (from the pursuit projection to the end) in the current body frame."""
        pts = self._path[np.searchsorted(self._cum, self._progress, side="right"):]
        start = self._point_at(self._progress)[None]
        return world_to_body(np.vstack([start, pts]), self._pose)

    def reset(self, path: Path | np.ndarray, pose: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
              look_at: np.ndarray | tuple[float, float] | None = None) -> None:
        """Start following ``path``.

        Args:
            path: a ``planner.Path`` or an (T, 2) array of body-frame waypoints (m) at ``pose``;
                the start (0, 0) is implied.
            pose: (x, y, yaw) of the drone in the odometry frame when the path was planned.
            look_at: (2,) body-frame point (m) at ``pose`` to keep the camera on (holonomic mode);
                None = unicycle pure pursuit.
        """
        wp = np.asarray(getattr(path, "waypoints", path), dtype=np.float64)
        if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) == 0 or not np.all(np.isfinite(wp)):
            raise ValueError(f"path must be finite (T, 2) waypoints, got shape {np.shape(wp)}")
        self._pose = np.asarray(pose, dtype=np.float64).reshape(3).copy()
        world = body_to_world(np.vstack([np.zeros((1, 2)), wp]), self._pose)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(world, axis=0), axis=1) > 1e-9])
        self._path = world[keep]
        self._cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self._path, axis=0), axis=1))])
        self._progress = 0.0
        self._last = np.zeros(4)
        self._done = self._cum[-1] < self.config.goal_tolerance_m
        self._look = None
        if look_at is not None:
            la = np.asarray(look_at, dtype=np.float64).reshape(2)
            if not np.all(np.isfinite(la)):
                raise ValueError(f"look_at must be 2 finite values, got {look_at!r}")
            self._look = body_to_world(la[None], self._pose)[0]

    # ------------------------------------------------------------------ geometry helpers
    def _point_at(self, s: float) -> np.ndarray:
        s = float(np.clip(s, 0.0, self._cum[-1]))
        return np.array([np.interp(s, self._cum, self._path[:, 0]), np.interp(s, self._cum, self._path[:, 1])])

    def _project(self, xy: np.ndarray) -> float:
        """Arc length of the closest path point to ``xy``, searched forward of the current progress."""
        best_s, best_d = self._progress, math.inf
        window = self._progress + 2.0 * self.config.lookahead_m + 0.5
        for i in range(len(self._path) - 1):
            if self._cum[i + 1] < self._progress or self._cum[i] > window:
                continue
            a, b = self._path[i], self._path[i + 1]
            ab = b - a
            t = float(np.clip(np.dot(xy - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0))
            s = max(self._cum[i] + t * (self._cum[i + 1] - self._cum[i]), self._progress)
            d = float(np.linalg.norm(self._point_at(s) - xy))
            if d < best_d:
                best_s, best_d = s, d
        return best_s

    # ------------------------------------------------------------------ control
    def step(self, dt: float, odometry: np.ndarray | tuple[float, float, float] | None = None,
             pose_delta: np.ndarray | tuple[float, float, float] | None = None,
             look_at: np.ndarray | tuple[float, float] | None = None) -> np.ndarray:
        """Advance one control tick.

        Args:
            dt: seconds since the previous step (> 0); used to integrate the previous command when
                neither ``odometry`` nor ``pose_delta`` is given.
            odometry: absolute (x, y, yaw) in the odometry frame of ``reset``.
            pose_delta: motion (dx, dy, dyaw) since the previous step, in the previous body frame.
            look_at: (holonomic mode) a new look-at point, (2,) m in the body frame *now*, e.g.
                a hidden target's prediction that walks on; None keeps the previous one.
        Returns:
            (4,) action [v_f, v_l, v_v, yaw_rate] per CONVENTIONS.md; zeros once ``done``.
        """
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a finite positive number of seconds, got {dt}")
        if odometry is not None and pose_delta is not None:
            raise ValueError("give either odometry or pose_delta, not both")
        if odometry is not None:
            self._pose = np.asarray(odometry, dtype=np.float64).reshape(3).copy()
        elif pose_delta is not None:
            d = np.asarray(pose_delta, dtype=np.float64).reshape(3)
            xy = body_to_world(d[None, :2], self._pose)[0]
            self._pose = np.array([xy[0], xy[1], float(wrap_angle(self._pose[2] + d[2]))])
        else:
            self._pose = integrate_pose(self._pose, self._last, dt)
        if look_at is not None and self._look is not None:
            la = np.asarray(look_at, dtype=np.float64).reshape(2)
            if not np.all(np.isfinite(la)):
                raise ValueError(f"look_at must be 2 finite values, got {look_at!r}")
            self._look = body_to_world(la[None], self._pose)[0]
        if self._done:
            self._last = self._hold()
            return self._last.copy()

        cfg = self.config
        xy = self._pose[:2]
        self._progress = self._project(xy)
        end = self._path[-1]
        dist_end = float(np.linalg.norm(end - xy))
        if dist_end < cfg.goal_tolerance_m or (self._cum[-1] - self._progress < 1e-6 and dist_end < cfg.lookahead_m
                                                 and self._behind(end)):
            self._done = True
            self._last = self._hold()
            return self._last.copy()

        target = self._point_at(self._progress + cfg.lookahead_m)
        if self._cum[-1] - self._progress < cfg.lookahead_m:
            target = end
        local = world_to_body(target[None], self._pose)[0]
        dist = float(np.linalg.norm(local))
        alpha = math.atan2(local[1], local[0])
        if self._look is not None:  # holonomic: translate towards the pursuit point, yaw at the target
            remaining = self._cum[-1] - self._progress + float(np.linalg.norm(self._point_at(self._progress) - xy))
            v = min(cfg.max_speed, max(cfg.max_speed * min(1.0, remaining / cfg.slowdown_m), cfg.min_speed))
            self._last = action_from_body_velocity(v * math.cos(alpha), v * math.sin(alpha), 0.0, self._look_rate())
            return self._last.copy()
        if abs(alpha) > cfg.turn_in_place_rad:
            v, omega = 0.0, math.copysign(cfg.max_yaw_rate, alpha)
        else:
            remaining = self._cum[-1] - self._progress + float(np.linalg.norm(self._point_at(self._progress) - xy))
            v = cfg.max_speed * min(1.0, remaining / cfg.slowdown_m)
            v = max(v, cfg.min_speed)
            curvature = 2.0 * math.sin(alpha) / max(dist, 1e-6)
            omega = v * curvature
            if abs(omega) > cfg.max_yaw_rate:  # curvature-limited: slow down rather than exceed the yaw limit
                omega = math.copysign(cfg.max_yaw_rate, omega)
                v = min(v, cfg.max_yaw_rate / max(abs(curvature), 1e-9))
            v = min(v, cfg.max_speed)
        self._last = action_from_body_velocity(v, 0.0, 0.0, omega)
        return self._last.copy()

    def _look_rate(self) -> float:
        """Yaw rate (rad/s, + counter-clockwise) turning the camera towards the look-at point."""
        if self._look is None:
            return 0.0
        loc = world_to_body(self._look[None], self._pose)[0]
        if float(np.linalg.norm(loc)) < 0.3:   # on top of it: no meaningful bearing
            return 0.0
        bearing = math.atan2(loc[1], loc[0])
        return float(np.clip(self.config.look_yaw_gain * bearing, -self.config.max_yaw_rate, self.config.max_yaw_rate))

    def _hold(self) -> np.ndarray:
        """At the end of the path: hover, still turning towards the look-at point (if any)."""
        return action_from_body_velocity(0.0, 0.0, 0.0, self._look_rate())

    def _behind(self, point: np.ndarray) -> bool:
        """True when ``point`` lies behind the drone (body x <= 0), i.e. it was passed."""
        return bool(world_to_body(point[None], self._pose)[0, 0] <= 0.0)
