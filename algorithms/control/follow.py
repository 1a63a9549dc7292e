"""Box-following controller: normalised image errors -> velocity command.

Action (docs/CONVENTIONS.md): ``[v_forward m/s, v_lateral m/s (+right),
v_vertical m/s (+up), yaw_rate rad/s (+clockwise = turn right)]``.

- horizontal offset ex = (cx - W/2) / (W/2) in [-1, 1]; target right of centre
  (ex > 0) -> turn right -> yaw_rate > 0.
- size error es = (desired_h - h/H) / desired_h; target too small -> fly forward.
- vertical offset ey = (desired_cy * H - cy) / (H/2); target above the set point -> climb (+).
- lateral is always 0 (the paper's PID baseline). No box -> hover (zeros) and
  the PIDs are reset so no stale integral survives a loss.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from algorithms.control.pid import PID, PIDConfig
from algorithms.types import validate_box

__all__ = ["FollowConfig", "FollowController"]


@dataclass(frozen=True)
class FollowConfig:
    desired_height_frac: float = 0.65   # box height / image height to hold (0.65: ~2.5 m with the Tello-like sim camera)
    desired_cy_frac: float = 0.62       # box centre row / image height to hold (a standing person seen level)
    yaw: PIDConfig = field(default_factory=lambda: PIDConfig(kp=2.0, ki=0.2, kd=0.05, output_limit=1.75,
                                                             integral_limit=0.4, slew_limit=8.0))
    forward: PIDConfig = field(default_factory=lambda: PIDConfig(kp=4.0, ki=0.3, kd=0.0, output_limit=2.0,
                                                                 integral_limit=0.5, slew_limit=4.0))
    vertical: PIDConfig = field(default_factory=lambda: PIDConfig(kp=0.5, ki=0.0, kd=0.0, output_limit=0.5,
                                                                  slew_limit=3.0))

    def __post_init__(self) -> None:
        if not 0.0 < self.desired_height_frac <= 1.0:
            raise ValueError(f"FollowConfig.desired_height_frac must be in (0, 1], got {self.desired_height_frac}")
        if not 0.0 < self.desired_cy_frac < 1.0:
            raise ValueError(f"FollowConfig.desired_cy_frac must be in (0, 1), got {self.desired_cy_frac}")


class FollowController:
    """``act(box | None, image_size (W, H), dt) -> action (4,) float64``. Pure, microseconds."""

    def __init__(self, config: FollowConfig | None = None) -> None:
        self.config = config or FollowConfig()
        self._yaw = PID(self.config.yaw)
        self._fwd = PID(self.config.forward)
        self._vert = PID(self.config.vertical)

    def reset(self) -> None:
        for p in (self._yaw, self._fwd, self._vert):
            p.reset()

    @staticmethod
    def errors(box: np.ndarray, image_size: tuple[int, int], desired_height_frac: float,
               desired_cy_frac: float = 0.5) -> np.ndarray:
        """(ex, es, ey) as defined in the module docstring, unitless."""
        w_img, h_img = image_size
        b = validate_box(box)
        ex = (b[0] - w_img / 2.0) / (w_img / 2.0)
        es = (desired_height_frac - b[3] / h_img) / desired_height_frac
        ey = (desired_cy_frac * h_img - b[1]) / (h_img / 2.0)
        return np.array([ex, es, ey])

    def act(self, box: np.ndarray | None, image_size: tuple[int, int], dt: float) -> np.ndarray:
        w_img, h_img = image_size
        if w_img <= 0 or h_img <= 0:
            raise ValueError(f"image_size must be positive (W, H), got {image_size}")
        if box is None:
            self.reset()
            return np.zeros(4)
        ex, es, ey = self.errors(box, image_size, self.config.desired_height_frac, self.config.desired_cy_frac)
        ex, es, ey = (max(-1.0, min(1.0, v)) if math.isfinite(v) else 0.0 for v in (ex, es, ey))
        return np.array([self._fwd.update(es, dt), 0.0, self._vert.update(ey, dt), self._yaw.update(ex, dt)])
