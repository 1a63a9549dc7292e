"""Close look: back away from a person come within reach of the drone while the target is lost.

Why: a walker who turns round behind an obstacle and comes back past the drone re-appears at about
1 m, cut by the image's bottom edge (and often its side). Described chest-up, it matches the
prototype at 0.4-0.7 against eta_s 0.7, so the PREDICT/PLAN re-detection refuses it, the drone
keeps closing on a prediction that is going the other way, and the walker leaves the view sideways
(4 of the 25 failures of the distractor maps in session 22, algorithms/README.md). Backing off
while such a person is close lets the matcher decide on a fuller view.

Measured (session 24, `--tracker oavat-close-look`): identity failures 8 -> 3 of 180 episodes, but
`hidden` ones 15 -> 20, for 156 against 155 successes -- a tie, so it is off by default. It is also
a sensible safety behaviour for a real drone (do not close on a person you cannot identify).

Only the forward speed is changed: the heading stays with the prediction (or the planner), because
the person is as often a look-alike who walked between the drone and the hidden target (turning
toward it, as first tried, lost the target behind it; session 24). The candidate is chosen once
(the best prototype similarity above ``min_similarity`` among the ones the caller allows: reachable
from the last sighting, not a remembered look-alike) and then followed by overlap with its previous
box, shifted by the drone's own yaw. Pure, microseconds; no identity is claimed (nothing is fed to
the Kalman filter, the prototype or the world-frame filter).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from algorithms.types import iou_matrix

__all__ = ["CloseLookConfig", "CloseLook", "is_close"]


@dataclass(frozen=True)
class CloseLookConfig:
    enabled: bool = False            # off by default: 156 vs 155 of 180 on the distractor maps (session 24)
    min_height_frac: float = 0.45    # visible box height / image height, with the box cut by the bottom edge
    bottom_margin_px: float = 1.5    # "cut by the bottom edge": the box's lower side within this of it
    min_similarity: float = 0.4      # cosine to the prototype to pick a candidate (not to keep it)
    keep_iou: float = 0.1            # overlap with the previous (yaw-shifted) box to keep following it
    retreat_speed: float = 0.8       # m/s backward while the person is close
    max_steps: int = 40              # frames of close look per loss, then the normal behaviour resumes

    def __post_init__(self) -> None:
        if not 0.0 < self.min_height_frac <= 1.0:
            raise ValueError(f"CloseLookConfig.min_height_frac must be in (0, 1], got {self.min_height_frac}")
        if not self.retreat_speed >= 0.0:
            raise ValueError(f"CloseLookConfig.retreat_speed must be >= 0, got {self.retreat_speed}")
        if self.max_steps < 0:
            raise ValueError(f"CloseLookConfig.max_steps must be >= 0, got {self.max_steps}")


def is_close(boxes: np.ndarray, image_size: tuple[int, int], cfg: CloseLookConfig) -> np.ndarray:
    """(N,) bool: boxes (N, 4) cx, cy, w, h px cut by the image's bottom edge and at least
    ``min_height_frac`` of the image tall -- a standing person nearer than about 2.3 m to a
    level camera (at the follow distance the feet are inside the image)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    h_img = float(image_size[1])
    return (b[:, 1] + b[:, 3] / 2 >= h_img - cfg.bottom_margin_px) & (b[:, 3] >= cfg.min_height_frac * h_img)


class CloseLook:
    """State of one loss: which close person the drone is looking at, and for how long."""

    def __init__(self, config: CloseLookConfig | None = None) -> None:
        self.config = config or CloseLookConfig()
        self.box: np.ndarray | None = None   # (4,) cx, cy, w, h px of the person looked at, or None
        self.steps = 0

    def reset(self) -> None:
        """The target is tracked again (or given up): the next loss starts afresh."""
        self.box, self.steps = None, 0

    def update(self, boxes: np.ndarray, similarities: np.ndarray, allowed: np.ndarray | None,
               image_size: tuple[int, int], shift_px: float = 0.0) -> np.ndarray | None:
        """One lost frame's candidates: boxes (N, 4) px, similarities (N,) to the prototype,
        allowed (N,) bool or None (all); N may be 0 (nobody in view: the look ends). shift_px: how
        far the image moved sideways since the last frame from the drone's own yaw. Returns the
        box to look at, or None."""
        cfg = self.config
        if not cfg.enabled or self.steps >= cfg.max_steps:
            self.box = None
            return None
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        close = is_close(b, image_size, cfg)
        if self.box is not None:
            prev = self.box.copy()
            prev[0] += shift_px
            ious = iou_matrix(prev, b)[0]
            k = int(np.argmax(ious)) if ious.size else -1
            self.box = b[k].copy() if k >= 0 and ious[k] >= cfg.keep_iou and close[k] else None
        else:
            ok = close & (np.asarray(similarities, dtype=np.float64) >= cfg.min_similarity)
            if allowed is not None:
                ok &= np.asarray(allowed, dtype=bool)
            if ok.any():
                k = int(np.argmax(np.where(ok, similarities, -np.inf)))
                self.box = b[k].copy()
        if self.box is not None:
            self.steps += 1
        return self.box

    def back_off(self, action: np.ndarray) -> np.ndarray:
        """(4,) [v_forward, v_lateral, v_vertical, yaw_rate] -> the same with v_forward at most
        -retreat_speed m/s (the rest unchanged) while a person is being looked at."""
        if self.box is None:
            raise RuntimeError("CloseLook.back_off: no person is being looked at")
        out = np.array(action, dtype=np.float64)
        out[0] = min(out[0], -self.config.retreat_speed)
        return out
