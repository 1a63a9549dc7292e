"""Walking behaviour of people: A* to random goals on the inflated grid, speed changes, sudden
turns, short stops; distractors pick goals that cross the target's path.

A person moves exactly along its (string-pulled) A* path, whose straight pieces stay in free cells
of the grid inflated by the body radius, so nobody walks through an obstacle. People may pass
through each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.astar import astar, simplify
from sim.camera import wrap_angle
from sim.occupancy import OccupancyGrid

TURN_RATE = 5.0  # rad/s, how fast the body turns towards its walking direction
STRIDE = 1.3  # m per gait cycle


@dataclass
class WalkerState:
    """Planar pose (x, y m, yaw rad), walking speed m/s, gait phase rad, remaining waypoints (K, 2) m."""

    x: float
    y: float
    yaw: float
    speed: float = 1.0
    cruise: float = 1.0
    phase: float = 0.0
    waypoints: list[tuple[float, float]] = field(default_factory=list)
    timer: float = 0.0  # s until the next speed change
    pause: float = 0.0  # s still standing


class Walker:
    """Moves one person on `grid` (already inflated by the body radius).

    crossing: pick goals on the far side of `other` (the target) so the path crosses it.
    All randomness comes from the generator passed to `reset`/`step`, so episodes replay exactly.
    """

    def __init__(self, grid: OccupancyGrid, speed_range: tuple[float, float], crossing: bool = False,
                 turn_prob: float = 0.012, pause_prob: float = 0.004) -> None:
        self.grid = grid
        self.speed_range = speed_range
        self.crossing = crossing
        self.turn_prob = turn_prob
        self.pause_prob = pause_prob
        self._free = np.argwhere(~grid.occupied)
        self.state = WalkerState(0.0, 0.0, 0.0)

    def random_free_point(self, rng: np.random.Generator) -> tuple[float, float]:
        """Centre of a random free cell, m."""
        r, c = self._free[int(rng.integers(len(self._free)))]
        return self.grid.cell_to_world(int(r), int(c))

    def reset(self, rng: np.random.Generator, x: float, y: float, yaw: float) -> None:
        """Place the walker at a free point (x, y) m with heading yaw rad and plan a first path."""
        cruise = float(rng.uniform(*self.speed_range))
        self.state = WalkerState(x, y, yaw, speed=cruise, cruise=cruise, phase=float(rng.uniform(0, 2 * math.pi)),
                                 timer=float(rng.uniform(2, 5)))
        self._new_goal(rng, None, ahead=True)

    def _plan(self, goal: tuple[float, float]) -> bool:
        s = self.state
        start = self.grid.world_to_cell(s.x, s.y)
        cells = astar(self.grid.occupied, start, self.grid.world_to_cell(*goal))
        if cells is None or len(cells) < 2:
            return False
        cells = simplify(self.grid.occupied, cells)
        s.waypoints = [self.grid.cell_to_world(r, c) for r, c in cells[1:]]
        return True

    def _new_goal(self, rng: np.random.Generator, other: tuple[float, float] | None, ahead: bool = False) -> None:
        s = self.state
        for _ in range(8):
            if self.crossing and other is not None and rng.random() < 0.7:
                # aim past the target, on the far side from here: the path crosses the target's
                dx, dy = other[0] - s.x, other[1] - s.y
                n = math.hypot(dx, dy) + 1e-9
                k = float(rng.uniform(2.0, 5.0))
                goal = (other[0] + dx / n * k + float(rng.normal(0, 1.0)), other[1] + dy / n * k + float(rng.normal(0, 1.0)))
                if not self.grid.is_free(*goal):
                    continue
            else:
                goal = self.random_free_point(rng)
                if math.hypot(goal[0] - s.x, goal[1] - s.y) < 3.0:
                    continue
                if ahead:  # first goal roughly ahead so the start view is a back view
                    if math.cos(math.atan2(goal[1] - s.y, goal[0] - s.x) - s.yaw) < 0.3:
                        continue
            if self._plan(goal):
                return
        # fall back: any reachable goal
        for _ in range(20):
            if self._plan(self.random_free_point(rng)):
                return
        s.waypoints = []

    def step(self, dt: float, rng: np.random.Generator, other: tuple[float, float] | None = None) -> float:
        """Advance dt s; returns the distance walked, m. `other`: target position for crossing."""
        s = self.state
        s.timer -= dt
        if s.timer <= 0:  # speed change
            s.cruise = float(rng.uniform(*self.speed_range))
            s.timer = float(rng.uniform(2, 6))
        if s.pause > 0:
            s.pause -= dt
            s.speed = 0.0
            return 0.0
        if rng.random() < self.pause_prob:
            s.pause = float(rng.uniform(0.5, 1.5))
        if not s.waypoints or rng.random() < self.turn_prob:  # goal reached, or a sudden turn
            self._new_goal(rng, other)
        s.speed += float(np.clip(s.cruise - s.speed, -4.0 * dt, 4.0 * dt))  # 4 m/s^2
        budget = s.speed * dt
        walked = 0.0
        heading = s.yaw
        while budget > 1e-9 and s.waypoints:
            wx, wy = s.waypoints[0]
            d = math.hypot(wx - s.x, wy - s.y)
            if d > 1e-9:
                heading = math.atan2(wy - s.y, wx - s.x)
            if d <= budget:
                s.x, s.y = wx, wy
                s.waypoints.pop(0)
                budget -= d
                walked += d
            else:
                s.x += (wx - s.x) / d * budget
                s.y += (wy - s.y) / d * budget
                walked += budget
                budget = 0.0
        turn = wrap_angle(heading - s.yaw)
        s.yaw = wrap_angle(s.yaw + float(np.clip(turn, -TURN_RATE * dt, TURN_RATE * dt)))
        s.phase = (s.phase + 2 * math.pi * walked / STRIDE) % (2 * math.pi)
        return walked
