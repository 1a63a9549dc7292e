"""Mapping of physical velocity commands to Tello `rc a b c d` integers."""
from __future__ import annotations

import numpy as np

from service.config import RcConfig


def to_rc(action: np.ndarray, cfg: RcConfig) -> tuple[int, int, int, int]:
    """[v_forward, v_lateral, v_vertical, yaw_rate] (m/s, m/s, m/s, rad/s) -> (a, b, c, d).

    Tello order: a = lateral (+ right), b = forward, c = vertical (+ up), d = yaw (+ clockwise),
    each clipped to [-100, 100]. Non-finite inputs are refused (ValueError): never fly on NaN.
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (4,) or not np.all(np.isfinite(a)):
        raise ValueError(f"action must be 4 finite numbers, got {action!r}")
    scaled = np.array([a[1] / cfg.full_scale_v, a[0] / cfg.full_scale_v,
                       a[2] / cfg.full_scale_vz, a[3] / cfg.full_scale_yaw]) * 100.0
    lat, fwd, vert, yaw = (int(v) for v in np.clip(np.rint(scaled), -100, 100))
    return lat, fwd, vert, yaw


def rc_to_action(rc: tuple[int, int, int, int], cfg: RcConfig) -> np.ndarray:
    """Inverse of `to_rc`: (a, b, c, d) -> [v_forward, v_lateral, v_vertical, yaw_rate] (what a Tello
    does with the integers)."""
    lat, fwd, vert, yaw = rc
    return np.array([fwd * cfg.full_scale_v, lat * cfg.full_scale_v, vert * cfg.full_scale_vz,
                     yaw * cfg.full_scale_yaw]) / 100.0
