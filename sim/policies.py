"""Reference policies: `OraclePolicy` (ground truth P controller) and `IdlePolicy` (hover).

A policy maps (observation, info) to a command (4,) float64 [v_f, v_l, v_z, yaw_rate]
(docs/CONVENTIONS.md signs). The oracle reads the ground truth in `info`, so it shows that the
metric is attainable; it is not a tracker.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class OraclePolicy:
    """P controller on ground-truth rho / theta: forward speed k_rho * (rho - d_star), yaw rate
    k_theta * theta (theta + = right, yaw_rate + = turn right), altitude held at z_ref."""

    d_star: float = 2.5
    k_rho: float = 1.5
    k_theta: float = 3.0
    k_z: float = 1.0
    z_ref: float = 1.8  # above car roofs (1.5 m + drone radius)

    def __post_init__(self) -> None:
        for name in ("d_star", "k_rho", "k_theta", "k_z", "z_ref"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"{name} must be > 0, got {v!r}")

    def act(self, obs: object, info: dict) -> np.ndarray:
        """Command (4,) from info['rho'] (m), info['theta'] (rad) and info['drone_pose'][2] (m)."""
        rho, theta = float(info["rho"]), float(info["theta"])
        z = float(info["drone_pose"][2])
        return np.array([self.k_rho * (rho - self.d_star), 0.0, self.k_z * (self.z_ref - z), self.k_theta * theta])

    __call__ = act


class IdlePolicy:
    """Always zeros (hover in place)."""

    def act(self, obs: object, info: dict) -> np.ndarray:
        return np.zeros(4, dtype=np.float64)

    __call__ = act
