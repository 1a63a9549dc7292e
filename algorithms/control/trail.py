"""Trail following: keep the drone on the target's own path instead of cutting its corners.

Why: the box PID flies along the line of sight and only turns (lateral speed 0, the paper's PID).
When a walker turns round the corner of a car or a shelf, a drone 2.5 m behind it cuts the corner
on that pursuit curve and the obstacle comes between them. The walker's own path is free space, so
a drone that stays on it, ``distance_m`` behind the walker along the path, looks down a corridor
the walker has just walked through. This adds only the lateral speed that brings the drone
sideways onto that point of the path; the box PID keeps the heading, the range and the altitude.

The path is the world-frame filter's target position (``GroundTracker.position``, odometry frame)
at confident sightings, kept as breadcrumbs ``spacing_m`` apart; a point more than ``max_gap_m``
from the last starts a new path. Pure, microseconds per call.

Measured (session 26, distractor maps, `oavat bench track --maps parking_lot,urban_city,
complex_room --episodes 10 --seed S --jobs 2 --failures --json`, S = 1000, 2000, 3000, 4000, 6000,
7000): on ground truth it is worth a lot, the oracle 161 -> 173 of 180 (`--tracker oracle-trail`;
`hidden` failures 19 -> 7), but the pipeline with it (`--tracker oavat-trail`) scored 148 against
155, with more `hidden` failures (20 against 15), so it is off by default (algorithms/README.md,
twenty-sixth round). With the ground truth's trail in place of its own (`--tracker
oavat-true-trail`, session 27) the pipeline scored 149: the estimate is not what is missing.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from algorithms.tracking.ground import Odometry

__all__ = ["TrailConfig", "TrailFollower"]


@dataclass(frozen=True)
class TrailConfig:
    enabled: bool = False            # off by default: 148 vs 155 of 180 for the pipeline (session 26)
    distance_m: float = 2.5          # path length behind the walker to aim at (the follow distance)
    gain: float = 1.5                # 1/s: lateral speed per metre the aim point lies to the side
    max_lateral_mps: float = 1.0     # cap of the added lateral speed (m/s)
    spacing_m: float = 0.1           # breadcrumb spacing along the path (m)
    max_points: int = 300            # breadcrumbs kept (300 x 0.1 m: 30 m of path)
    max_gap_m: float = 2.0           # a point this far from the last one starts a new path: the target
    #                                  was re-acquired elsewhere (after a loss, or on someone else), and
    #                                  the straight line between may cross the obstacle it went behind

    def __post_init__(self) -> None:
        for name in ("distance_m", "spacing_m", "max_gap_m"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"TrailConfig.{name} must be finite and > 0, got {v!r}")
        if not (self.gain >= 0 and self.max_lateral_mps >= 0):
            raise ValueError(f"TrailConfig.gain / max_lateral_mps must be >= 0, got {self.gain}, {self.max_lateral_mps}")
        if self.max_points < 2:
            raise ValueError(f"TrailConfig.max_points must be >= 2, got {self.max_points}")


class TrailFollower:
    """Breadcrumbs of the target's ground point and the lateral speed that keeps the drone on them.

    ``add(p)`` with each confident odometry-frame position (2,) m; ``lateral(odom)`` -> v_lateral
    m/s (+ = right, docs/CONVENTIONS.md), 0 while the path is shorter than ``distance_m``;
    ``clear()`` when the target is given up.
    """

    def __init__(self, config: TrailConfig | None = None) -> None:
        self.config = config or TrailConfig()
        self._points: deque[tuple[float, float]] = deque(maxlen=self.config.max_points)

    def __len__(self) -> int:
        return len(self._points)

    def clear(self) -> None:
        self._points.clear()

    def add(self, position: np.ndarray) -> None:
        """Append the target's ground point (2,) m if it moved ``spacing_m`` from the last one (a
        standing walker leaves one crumb); one more than ``max_gap_m`` away starts a new path."""
        p = np.asarray(position, dtype=np.float64).reshape(-1)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"trail position must be 2 finite values (m), got {position!r}")
        if self._points:
            qx, qy = self._points[-1]
            gap = math.hypot(p[0] - qx, p[1] - qy)
            if gap < self.config.spacing_m:
                return
            if gap > self.config.max_gap_m:
                self._points.clear()
        self._points.append((float(p[0]), float(p[1])))

    def aim(self) -> np.ndarray | None:
        """(2,) odometry-frame point ``distance_m`` back along the path from its newest point, or
        None while the path is shorter than that."""
        if len(self._points) < 2:
            return None
        need = self.config.distance_m
        px, py = self._points[-1]
        for qx, qy in reversed(self._points):
            seg = math.hypot(px - qx, py - qy)
            if seg >= need:
                f = need / seg
                return np.array([px + (qx - px) * f, py + (qy - py) * f])
            need -= seg
            px, py = qx, qy
        return None

    def lateral(self, odom: Odometry) -> float:
        """v_lateral (m/s, + = right) toward the aim point's side, capped; 0 without one."""
        aim = self.aim() if self.config.enabled else None
        if aim is None:
            return 0.0
        left = float(odom.to_body(aim)[1])   # body y: + = left
        v = self.config.gain * left
        cap = self.config.max_lateral_mps
        return -max(-cap, min(cap, v))
