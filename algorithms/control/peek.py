"""Peek: while the target is partly or wholly hidden, slide sideways away from the side it went behind.

Why: a walker who turns round the end of a shelf or a wall goes behind its edge leading side
first, while the box PID flies along the line of sight (lateral speed 0, the paper's PID) and
lets the edge come between them. Sliding the drone the other way swings the line of sight off
that edge: with the edge at distance d and the target at D, a sideways step s moves the line of
sight at the edge by s (1 - d / D). The side comes from the target's motion across the line of
sight (the world-frame filter's velocity, ``cross_speed``): it walks behind the obstacle on the
side it walks toward. "Hidden" is the target's instance box narrower or shorter than
``max_visible`` x the box the filter expects (``partly_hidden``), no instance under the tracker,
or the target lost (PREDICT).

Measured (algorithms/README.md, thirty-third and thirty-eighth rounds): on ground truth it is worth
a lot (``--tracker oracle-peek``: 180 of 180 distractor episodes against the oracle's 161). The
pipeline with it gained nothing on two distractor seed sets in session 33 and was left off; at
session 38's pipeline it scores 156 of 180 on the distractor maps against 151 without it and 204
of 270 on the occlusion maps against 156, so it is on by default (``--tracker oavat-no-peek`` is
the pipeline without it). Cues read from the mask alone (which side of the silhouette an edge
cuts; the mask's centroid against the expected box) agreed with the truth on 25 % and 7 % of the
frames where a side was hidden, and were dropped. Pure, microseconds per call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PeekConfig", "PeekController", "partly_hidden", "cross_speed", "hidden_side_from_motion"]


@dataclass(frozen=True)
class PeekConfig:
    enabled: bool = True           # on by default since session 38 (algorithms/README.md, thirty-eighth round)
    speed_mps: float = 1.0         # lateral speed while the target is hidden on one side (m/s)
    min_cross_mps: float = 0.2     # slower across the line of sight than this: no side, no slide
    max_visible: float = 0.8       # an instance box narrower or shorter than this x the expected one is partly hidden
    memory_s: float = 1.0          # with nothing new to look at (no detection this frame), keep the last slide (s)

    def __post_init__(self) -> None:
        if not (self.speed_mps >= 0 and math.isfinite(self.speed_mps)):
            raise ValueError(f"PeekConfig.speed_mps must be finite and >= 0, got {self.speed_mps!r}")
        if not (self.min_cross_mps >= 0.0 and math.isfinite(self.min_cross_mps)):
            raise ValueError(f"PeekConfig.min_cross_mps must be finite and >= 0, got {self.min_cross_mps!r}")
        if not 0.0 < self.max_visible <= 1.0:
            raise ValueError(f"PeekConfig.max_visible must be in (0, 1], got {self.max_visible!r}")
        if not self.memory_s >= 0.0:
            raise ValueError(f"PeekConfig.memory_s must be >= 0, got {self.memory_s!r}")


def partly_hidden(box: np.ndarray, expected: np.ndarray, config: PeekConfig | None = None) -> bool:
    """Whether the target's visible instance box (4,) [cx, cy, w, h] px is narrower or shorter
    than ``max_visible`` x the expected whole box (4,) (an obstacle cuts a side, or the legs).
    Boxes only, so it works for segmenters with masks and detectors without alike."""
    cfg = config or PeekConfig()
    b, e = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (box, expected))
    for name, v in (("box", b), ("expected", e)):
        if v.shape != (4,) or not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be a finite [cx, cy, w, h] box, got {v!r}")
    return bool(b[2] < cfg.max_visible * e[2] or b[3] < cfg.max_visible * e[3])


def cross_speed(position: np.ndarray, velocity: np.ndarray, drone_xy: np.ndarray) -> float:
    """The target's speed across the line of sight, m/s, + = to the right of a drone looking at it.

    position, velocity: (2,) the target's planar position (m) and velocity (m/s); drone_xy: (2,)
    the drone's position (m); one world frame, x and y counter-clockwise. 0 when they coincide.
    """
    los = np.asarray(position, dtype=np.float64) - np.asarray(drone_xy, dtype=np.float64)
    n = float(np.hypot(*los))
    if n < 1e-6:
        return 0.0
    right = np.array([los[1], -los[0]]) / n
    return float(np.dot(np.asarray(velocity, dtype=np.float64), right))


def hidden_side_from_motion(hidden: bool, cross_mps: float, config: PeekConfig | None = None) -> int:
    """The side an obstacle hides the target from: the one it walks toward (it goes behind the
    obstacle leading side first, round the corner it turns). -1 left, +1 right, 0 none."""
    cfg = config or PeekConfig()
    if not hidden or abs(cross_mps) < max(cfg.min_cross_mps, 1e-9):
        return 0
    return 1 if cross_mps > 0 else -1


class PeekController:
    """``update(side | None, dt) -> v_lateral`` m/s (+ = right, docs/CONVENTIONS.md): away from
    the hidden side; ``side`` None (nothing new this frame) keeps the last slide for ``memory_s``."""

    def __init__(self, config: PeekConfig | None = None) -> None:
        self.config = config or PeekConfig()
        self.reset()

    def reset(self) -> None:
        self._last, self._since = 0.0, math.inf

    def update(self, side: int | None, dt: float) -> float:
        """v_lateral (m/s, + = right) for this frame given the hidden side (-1 left, +1 right,
        0 none), or None when there was nothing new to judge it by (no detection ran)."""
        cfg = self.config
        if not cfg.enabled:
            return 0.0
        if side is not None:
            # hidden on the left (-1): the obstacle is left of the line of sight -> slide right (+)
            self._last = -float(np.sign(side)) * cfg.speed_mps
            self._since = 0.0
            return self._last
        self._since += max(0.0, float(dt))
        return self._last if self._since <= cfg.memory_s else 0.0
