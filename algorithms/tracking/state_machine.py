"""Track life cycle: DETECT -> TRACK -> PREDICT -> PLAN -> (TRACK on re-acquisition).

- DETECT: no box; full-frame prototype matching every frame.
- TRACK: tracker confident (c_t >= eta_c); Kalman updated.
- PREDICT: c_t < eta_c; Kalman coasts, re-detection near the predicted box then full frame.
- PLAN: lost for ``plan_after`` consecutive frames; the predicted box goes to the planner.
- ``give_up_after`` frames without the target (in PREDICT/PLAN) -> DETECT (box forgotten).

Pure: ``step(observation) -> list[Transition]``; every change is returned as an
event (and kept in ``history`` up to ``history_len``).
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass

__all__ = ["Phase", "Transition", "TrackStateMachine", "StateMachineConfig"]


class Phase(str, enum.Enum):
    DETECT = "detect"
    TRACK = "track"
    PREDICT = "predict"
    PLAN = "plan"


@dataclass(frozen=True)
class Transition:
    """``frame``: index of the step that changed the phase; ``reason``: short tag."""

    frame: int
    src: Phase
    dst: Phase
    reason: str


@dataclass(frozen=True)
class StateMachineConfig:
    plan_after: int = 10
    give_up_after: int = 300

    def __post_init__(self) -> None:
        if self.plan_after < 2:
            # the first lost frame is PREDICT's (TRACK -> PREDICT), PLAN comes on the plan_after-th
            raise ValueError(f"StateMachineConfig.plan_after must be >= 2 (PREDICT holds the first lost frame), "
                             f"got {self.plan_after}")
        if self.give_up_after <= self.plan_after:
            raise ValueError(f"StateMachineConfig.give_up_after={self.give_up_after} must exceed "
                             f"plan_after={self.plan_after}")


class TrackStateMachine:
    """Feed one observation per frame; see :meth:`step`."""

    def __init__(self, config: StateMachineConfig | None = None, history_len: int = 256) -> None:
        self.config = config or StateMachineConfig()
        self.phase = Phase.DETECT
        self.frame = -1
        self.lost_frames = 0
        self.history: deque[Transition] = deque(maxlen=history_len)

    def _go(self, dst: Phase, reason: str, out: list[Transition]) -> None:
        if dst != self.phase:
            t = Transition(self.frame, self.phase, dst, reason)
            self.phase = dst
            out.append(t)
            self.history.append(t)

    def step(self, *, matched: bool = False, confident: bool = False) -> list[Transition]:
        """Advance one frame.

        ``matched``: prototype matching found the target this frame (detection or
        re-detection). ``confident``: the tracker ran and c_t >= eta_c. Returns
        the transitions that happened this frame (none or one).
        """
        self.frame += 1
        out: list[Transition] = []
        p = self.phase
        if p == Phase.DETECT:
            if matched:
                self.lost_frames = 0
                self._go(Phase.TRACK, "detected", out)
        elif p == Phase.TRACK:
            if not confident:
                self.lost_frames = 1
                self._go(Phase.PREDICT, "low_confidence", out)
        else:  # PREDICT or PLAN
            if matched or confident:
                self.lost_frames = 0
                self._go(Phase.TRACK, "reacquired" if matched else "confidence_recovered", out)
            else:
                self.lost_frames += 1
                if self.lost_frames >= self.config.give_up_after:
                    self.lost_frames = 0
                    self._go(Phase.DETECT, "gave_up", out)
                elif p == Phase.PREDICT and self.lost_frames >= self.config.plan_after:
                    self._go(Phase.PLAN, "lost_too_long", out)
        return out

    def reset(self) -> list[Transition]:
        """Back to DETECT (e.g. a new prototype)."""
        out: list[Transition] = []
        self.lost_frames = 0
        self._go(Phase.DETECT, "reset", out)
        return out
