"""The tracker drone: command clipping, body <-> world conversions, kinematic integration.

Command (docs/CONVENTIONS.md): [v_forward m/s, v_lateral m/s (+ = right), v_vertical m/s (+ = up),
yaw_rate rad/s (+ = clockwise seen from above)]. World: x east, y north, z up, yaw CCW from +x.
Body: x forward, y left. So lateral + right = -y_body and yaw_rate + = -d(yaw)/dt.
The drone is kinematic: the clipped command is the velocity over the whole step (Tello's own
velocity loop is fast compared with dt = 0.1 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.camera import wrap_angle
from sim.collision import limit_descent, move_circle


@dataclass(frozen=True)
class DroneLimits:
    """Clip limits: planar speed norm (m/s), vertical speed (m/s), yaw rate (rad/s); altitude (m)."""

    max_v_xy: float = 2.0
    max_v_z: float = 1.0
    max_yaw_rate: float = 1.75
    z_min: float = 0.5
    z_max: float = 3.0
    radius: float = 0.15


@dataclass(frozen=True)
class DronePose:
    """World pose: position m, yaw rad (CCW from +x)."""

    x: float
    y: float
    z: float
    yaw: float


def clip_action(action: np.ndarray, lim: DroneLimits) -> np.ndarray:
    """Validate and clip a command (4,) -> float64 (4,): planar norm <= max_v_xy (direction kept),
    |v_z| <= max_v_z, |yaw_rate| <= max_yaw_rate."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (4,):
        raise ValueError(f"action must have 4 values [v_forward, v_lateral, v_vertical, yaw_rate], got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    out = a.copy()
    n = math.hypot(a[0], a[1])
    if n > lim.max_v_xy:
        out[:2] *= lim.max_v_xy / n
    out[2] = min(max(a[2], -lim.max_v_z), lim.max_v_z)
    out[3] = min(max(a[3], -lim.max_yaw_rate), lim.max_yaw_rate)
    return out


def body_to_world(bx: float, by: float, yaw: float) -> tuple[float, float]:
    """Planar body vector (x forward, y left) -> world (x east, y north)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return bx * c - by * s, bx * s + by * c


def world_to_body(wx: float, wy: float, yaw: float) -> tuple[float, float]:
    """Planar world vector -> body (x forward, y left)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return wx * c + wy * s, -wx * s + wy * c


def command_to_world(action: np.ndarray, yaw: float) -> tuple[float, float, float, float]:
    """Command (4,) -> world rates (vx, vy, vz m/s, d(yaw)/dt rad/s)."""
    vx, vy = body_to_world(float(action[0]), -float(action[1]), yaw)
    return vx, vy, float(action[2]), -float(action[3])


def world_to_command(vx: float, vy: float, vz: float, yaw_dot: float, yaw: float) -> np.ndarray:
    """World rates -> command (4,) float64 (inverse of `command_to_world`)."""
    bx, by = world_to_body(vx, vy, yaw)
    return np.array([bx, -by, vz, -yaw_dot], dtype=np.float64)


def step_drone(pose: DronePose, action: np.ndarray, dt: float, lim: DroneLimits,
               boxes: np.ndarray) -> tuple[DronePose, bool, np.ndarray]:
    """Integrate one step of dt s. boxes: (N, 5) obstacle array (`sim.collision.obstacle_array`).

    Returns (new pose, collided, clipped command). Obstacles are never entered: the motion is
    resolved against their footprints in substeps and slides along them; the altitude is clamped
    to [z_min, z_max] and stops on top of boxes below the drone.
    """
    a = clip_action(action, lim)
    vx, vy, vz, yaw_dot = command_to_world(a, pose.yaw)
    z = min(max(pose.z + vz * dt, lim.z_min), lim.z_max)
    z, hit_z = limit_descent(pose.x, pose.y, pose.z, z, lim.radius, boxes)
    x, y, hit_xy = move_circle(pose.x, pose.y, z, vx * dt, vy * dt, lim.radius, boxes)
    return DronePose(x, y, z, wrap_angle(pose.yaw + yaw_dot * dt)), bool(hit_z or hit_xy), a
