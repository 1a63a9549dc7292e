"""The simulator as the emulated Tello's camera: renders `sim.TrackingWorld` from the drone's pose.

Each call advances the world's people by the time since the previous call (the world's own drone
is not used: the emulator flies its drone from `rc`), renders at `render_size` with pybullet's
TinyRenderer and upscales to the stream size. Blocking, ~5-15 ms per frame at 320x240 on one core.
"""
from __future__ import annotations

import math
from typing import Optional

import cv2
import numpy as np

from sim.tello.drone import DroneState


class WorldCamera:
    def __init__(self, width: int, height: int, map_name: str = "complex_room", seed: int = 0,
                 render_size: tuple[int, int] = (320, 240)) -> None:
        from sim import TrackingWorld, WorldConfig

        rw, rh = render_size
        self.width, self.height = width, height
        self.world = TrackingWorld(WorldConfig(map_name=map_name, seed=seed, image_width=rw, image_height=rh,
                                               dt=1.0 / 30.0, max_steps=10 ** 9))
        self.world.reset(seed)
        start = self.world.state.drone
        self.origin = (start.x, start.y, start.yaw)  # the emulator's (0, 0, 0) is the world's start pose
        self._last_t: Optional[float] = None

    def world_pose(self, s: DroneState) -> tuple[float, float, float, float]:
        """Emulator pose (relative to take-off) -> world (x, y, yaw, z)."""
        ox, oy, oyaw = self.origin
        c, si = math.cos(oyaw), math.sin(oyaw)
        return (ox + c * s.x - si * s.y, oy + si * s.x + c * s.y, oyaw + s.yaw, max(s.z, 0.3))

    def __call__(self, s: DroneState) -> np.ndarray:
        dt = self.world.config.dt
        if self._last_t is None:
            self._last_t = s.t
        else:
            # people walk on in real time, however slowly frames come (no render per step)
            n = int((s.t - self._last_t) / dt)
            self.world.walk(min(n, 300))  # a gap of more than 10 s is walked as 10 s
            self._last_t += n * dt
        rgb, _, _ = self.world.render_from(self.world_pose(s))
        if rgb.shape[1] != self.width or rgb.shape[0] != self.height:
            rgb = cv2.resize(rgb, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        return np.ascontiguousarray(rgb)
