"""PID controller with measured dt, clamped integral, output and slew-rate limits."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["PIDConfig", "PID"]


@dataclass(frozen=True)
class PIDConfig:
    """Gains in output-units per error-unit (per s for ki, times s for kd).

    ``integral_limit`` bounds |ki * integral| (anti-windup); ``output_limit``
    bounds |u|; ``slew_limit`` bounds |du/dt| (units/s, inf = off).
    """

    kp: float = 1.0
    ki: float = 0.0
    kd: float = 0.0
    output_limit: float = 1.0
    integral_limit: float = 0.5
    slew_limit: float = math.inf
    deadband: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "deadband"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"PIDConfig.{name} must be finite and >= 0, got {v!r}")
        for name in ("output_limit", "integral_limit", "slew_limit"):
            v = getattr(self, name)
            if not (v > 0 and not math.isnan(v)):
                raise ValueError(f"PIDConfig.{name} must be > 0, got {v!r}")


class PID:
    """``update(error, dt) -> u``. dt in seconds (> 0; dt == 0 returns the last output)."""

    def __init__(self, config: PIDConfig | None = None) -> None:
        self.config = config or PIDConfig()
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0
        self._prev_error: float | None = None
        self._u = 0.0

    @property
    def output(self) -> float:
        return self._u

    def update(self, error: float, dt: float) -> float:
        e = float(error)
        if not math.isfinite(e):
            raise ValueError(f"error must be finite, got {error!r}")
        dt = float(dt)
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f"dt must be finite and >= 0 s, got {dt!r}")
        if dt == 0.0:
            return self._u
        c = self.config
        if abs(e) < c.deadband:
            e = 0.0
        if c.ki > 0:
            self._integral += e * dt
            lim = c.integral_limit / c.ki
            self._integral = max(-lim, min(lim, self._integral))
        deriv = 0.0 if self._prev_error is None else (e - self._prev_error) / dt
        self._prev_error = e
        u = c.kp * e + c.ki * self._integral + c.kd * deriv
        u = max(-c.output_limit, min(c.output_limit, u))
        if math.isfinite(c.slew_limit):
            step = c.slew_limit * dt
            u = max(self._u - step, min(self._u + step, u))
        self._u = u
        return u
