"""Gymnasium wrapper of `TrackingWorld`; registers `oavat/<Map>-v0` ids on import.

Observation: the RGB image, Box(0, 255, (H, W, 3), uint8). Action: Box float64 (4,)
[v_forward, v_lateral, v_vertical, yaw_rate] within the config limits (out-of-range actions are
clipped by the world). `info` carries the ground truth (see `sim.world`) plus `labels` (uint8
(H, W) anonymous category labels) and `instances` (the segmenter list).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sim.config import WorldConfig
from sim.maps import MAPS
from sim.world import TrackingWorld


class TrackingEnv(gym.Env):
    """One `TrackingWorld` as a `gymnasium.Env`. render_mode "rgb_array" returns the last frame."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, map_name: str = "simple_room", render_mode: str | None = None, **config: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = WorldConfig(map_name=map_name, **config)
        self.metadata = dict(self.metadata, render_fps=int(round(1 / self.config.dt)))
        self.render_mode = render_mode
        self.world = TrackingWorld(self.config)
        c = self.config
        self.observation_space = spaces.Box(0, 255, (c.image_height, c.image_width, 3), dtype=np.uint8)
        hi = np.array([c.max_v_xy, c.max_v_xy, c.max_v_z, c.max_yaw_rate], dtype=np.float64)
        self.action_space = spaces.Box(-hi, hi, dtype=np.float64)
        self._last: np.ndarray | None = None

    def _pack(self, obs: Any, info: dict) -> tuple[np.ndarray, dict]:
        info = dict(info, labels=obs.labels, instances=obs.instances, stamp=obs.stamp)
        self._last = obs.rgb
        return obs.rgb, info

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is None and self.world._rng is None:  # first reset without seed: gym's seeding
            seed = int(self.np_random.integers(2**31 - 1))
        obs, info = self.world.reset(seed)
        return self._pack(obs, info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.world.step(np.asarray(action, dtype=np.float64))
        rgb, info = self._pack(obs, info)
        return rgb, float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray | None:
        return None if self.render_mode is None or self._last is None else self._last.copy()

    def close(self) -> None:
        self.world.close()


def _register() -> None:
    for name, spec in MAPS.items():
        if spec.env_id not in gym.registry:
            gym.register(id=spec.env_id, entry_point="sim.env:TrackingEnv", kwargs={"map_name": name},
                         max_episode_steps=None)


_register()
