"""Paper metrics (Sec. 4.1): per-step reward, visibility, termination, AR / EL / SR.

Pure functions, no simulator state. Every simulator step counts: the reward is computed on every
step from the ground-truth relative pose, visible or not (it is not clipped).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

from sim.config import MetricsConfig


def step_reward(rho: float, theta: float, cfg: MetricsConfig) -> float:
    """r = 1 - |rho - d*| / rho_max - |theta| / theta_max.

    rho: planar camera-target distance, m. theta: bearing relative to the camera yaw, rad
    (+ = target to the right). theta_max is compared in radians.
    """
    return 1.0 - abs(rho - cfg.d_star) / cfg.rho_max - abs(theta) / cfg.theta_max


def is_visible(rho: float, theta: float, visible_fraction: float, visible_pixels: int, cfg: MetricsConfig) -> bool:
    """True when the target counts as visible.

    Needs rho <= rho_max (m), |theta| <= theta_max (rad), visible_fraction (visible target pixels /
    unoccluded target pixels, in [0, 1]) >= threshold and visible_pixels >= min_visible_pixels.
    """
    return (
        rho <= cfg.rho_max
        and abs(theta) <= cfg.theta_max
        and visible_fraction >= cfg.visible_fraction_threshold
        and visible_pixels >= cfg.min_visible_pixels
    )


def next_invisible_streak(streak: int, visible: bool) -> int:
    """Consecutive invisible steps after one more step."""
    return 0 if visible else streak + 1


def is_terminated(invisible_streak: int, cfg: MetricsConfig) -> bool:
    """Lost: the target was invisible for `lost_steps` consecutive steps (50 terminates, 49 not)."""
    return invisible_streak >= cfg.lost_steps


def is_truncated(steps: int, cfg: MetricsConfig) -> bool:
    """Time limit: `steps` (steps taken so far, 1-based count) reached `max_steps`."""
    return steps >= cfg.max_steps


@dataclass
class EpisodeStats:
    """Running statistics of one episode.

    reward_sum: AR contribution. length: steps taken (EL). visible_at_end: visibility on the last
    step. reached_max: the episode ran `max_steps` steps (truncated, not terminated).
    """

    reward_sum: float = 0.0
    length: int = 0
    visible_at_end: bool = False
    reached_max: bool = False
    collisions: int = 0

    def add(self, reward: float, visible: bool) -> None:
        """Record one step."""
        self.reward_sum += float(reward)
        self.length += 1
        self.visible_at_end = bool(visible)

    @property
    def success(self) -> bool:
        """Followed the target for the whole episode and still sees it at the end."""
        return self.reached_max and self.visible_at_end


def aggregate(episodes: Iterable[EpisodeStats]) -> dict[str, float]:
    """Mean AR (summed reward), mean EL (steps) and SR (success fraction) over episodes."""
    eps = list(episodes)
    if not eps:
        return {"AR": math.nan, "EL": math.nan, "SR": math.nan, "episodes": 0}
    n = len(eps)
    return {
        "AR": sum(e.reward_sum for e in eps) / n,
        "EL": sum(e.length for e in eps) / n,
        "SR": sum(1 for e in eps if e.success) / n,
        "episodes": n,
    }
