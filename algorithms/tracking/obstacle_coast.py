"""Coasting along obstacles: a constant-velocity step that turns along an obstacle instead of
entering it (people walk round what they vanish behind, their paths hugging its edge).

Pure: the obstacle map comes in as a predicate ``is_free(x, y) -> bool`` in the frame of the
state (metres), e.g. `sim.OccupancyGrid.is_free` of a grid inflated by a person's radius. No map
source exists in the pipeline yet; the simulator's own grid feeds it in the diagnoses
(`oavat bench coasting`'s ``slide`` predictor, `--tracker oavat-map-slide`;
algorithms/README.md, thirty-fifth round).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

IsFree = Callable[[float, float], bool]


def slide_step(position: np.ndarray, velocity: np.ndarray, dt: float, is_free: IsFree,
               turn_step_deg: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """One step of ``dt`` s from ``position`` (2,) m with ``velocity`` (2,) m/s.

    Where ``position + velocity * dt`` is free (or the velocity is zero, or the start itself is
    not free: nothing to slide along), that step. Otherwise the velocity turns, at the same speed,
    by the smallest multiple of ``turn_step_deg`` (either way, left first on a tie) whose step is
    free; if none up to 180 deg is, the point stays. Returns (new position, new velocity), both
    (2,) float64; never modifies its inputs.
    """
    if not dt > 0 or not turn_step_deg > 0:
        raise ValueError(f"dt and turn_step_deg must be > 0, got {dt!r}, {turn_step_deg!r}")
    p = np.asarray(position, dtype=np.float64).reshape(2)
    v = np.asarray(velocity, dtype=np.float64).reshape(2)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise ValueError(f"position and velocity must be finite, got {p!r}, {v!r}")
    ahead = p + v * dt
    speed = float(np.hypot(*v))
    if speed < 1e-9 or is_free(*ahead) or not is_free(*p):
        return ahead, v.copy()
    heading = math.atan2(v[1], v[0])
    n = int(math.floor(180.0 / turn_step_deg + 1e-9))
    for k in range(1, n + 1):
        for sign in (1.0, -1.0):
            a = heading + sign * math.radians(k * turn_step_deg)
            turned = speed * np.array([math.cos(a), math.sin(a)])
            if is_free(*(p + turned * dt)):
                return p + turned * dt, turned
    return p.copy(), np.zeros(2)


def slide_path(position: np.ndarray, velocity: np.ndarray, times_s: np.ndarray, is_free: IsFree,
               tau_s: float = math.inf, step_s: float = 0.05) -> np.ndarray:
    """(K, 2) positions at the increasing ``times_s`` (K,) s after the start, integrating
    `slide_step` at ``step_s`` with the velocity decaying at time constant ``tau_s`` (inf: none),
    like the world-frame filter's coasting (`GroundTracker.predict(coasting=True)`)."""
    times = np.asarray(times_s, dtype=np.float64).reshape(-1)
    if len(times) and (times[0] < 0 or np.any(np.diff(times) < 0)):
        raise ValueError("times_s must be increasing and >= 0")
    if not tau_s > 0 or not step_s > 0:
        raise ValueError(f"tau_s and step_s must be > 0, got {tau_s!r}, {step_s!r}")
    p = np.asarray(position, dtype=np.float64).reshape(2).copy()
    v = np.asarray(velocity, dtype=np.float64).reshape(2).copy()
    out, t = np.empty((len(times), 2)), 0.0
    for i, t_end in enumerate(times):
        while t < t_end - 1e-9:
            h = min(step_s, t_end - t)
            p, v = slide_step(p, v, h, is_free)
            if math.isfinite(tau_s):
                v = v * math.exp(-h / tau_s)
            t += h
        out[i] = p
    return out
