"""The one place that builds Zenoh key expressions.

Layout (all lowercase, slash-separated)::

    oavat/<vehicle>/video/frame          raw RGB frames for the workers (latest wins)
    oavat/<vehicle>/sensor/labels        simulator category-label image (latest wins)
    oavat/<vehicle>/detect/candidates    detection worker output
    oavat/<vehicle>/detect/prototype     prototype updates (offline init and online EMA)
    oavat/<vehicle>/detect/target        the service hands a new reference prototype to the detector
    oavat/<vehicle>/track/state          tracking worker output
    oavat/<vehicle>/plan/path            planner worker output
    oavat/<vehicle>/cmd/velocity         velocity commands actually sent (never dropped)
    oavat/<vehicle>/telemetry            service telemetry (>= 10 Hz)
    oavat/<vehicle>/health/<worker>      per-worker health reports
    oavat/<vehicle>/alive/<worker>       liveliness tokens
    oavat/<vehicle>/operator/<op>        operator queryables (status, set_target, arm, ...)
"""
from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "oavat"
_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,62}$")

OPERATOR_OPS: tuple[str, ...] = ("status", "set_target", "arm", "disarm", "takeoff", "land", "estop")
WORKER_NAMES: tuple[str, ...] = ("detection", "tracking", "planner")


def validate_vehicle(name: str, field: str = "vehicle") -> str:
    """Return `name` if it is a valid key chunk (lowercase letters, digits, '_' or '-'), else raise."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{field} must match {_NAME.pattern} (lowercase, no '/'), got {name!r}")
    return name


@dataclass(frozen=True)
class Keys:
    """Key expressions of one vehicle. Pure string building; no Zenoh import needed."""

    vehicle: str
    root: str = ROOT

    def __post_init__(self) -> None:
        validate_vehicle(self.vehicle)
        validate_vehicle(self.root, "root")

    def _k(self, *parts: str) -> str:
        return "/".join((self.root, self.vehicle) + parts)

    @property
    def frame(self) -> str:
        return self._k("video", "frame")

    @property
    def labels(self) -> str:
        return self._k("sensor", "labels")

    @property
    def detections(self) -> str:
        return self._k("detect", "candidates")

    @property
    def prototype(self) -> str:
        return self._k("detect", "prototype")

    @property
    def target(self) -> str:
        return self._k("detect", "target")

    @property
    def track_state(self) -> str:
        return self._k("track", "state")

    @property
    def plan_path(self) -> str:
        return self._k("plan", "path")

    @property
    def cmd_velocity(self) -> str:
        return self._k("cmd", "velocity")

    @property
    def telemetry(self) -> str:
        return self._k("telemetry")

    def health(self, worker: str) -> str:
        return self._k("health", validate_vehicle(worker, "worker"))

    @property
    def health_all(self) -> str:
        return self._k("health", "*")

    def alive(self, worker: str) -> str:
        return self._k("alive", validate_vehicle(worker, "worker"))

    @property
    def alive_all(self) -> str:
        return self._k("alive", "*")

    def operator(self, op: str) -> str:
        if op not in OPERATOR_OPS:
            raise ValueError(f"operator op must be one of {OPERATOR_OPS}, got {op!r}")
        return self._k("operator", op)

    @property
    def operator_all(self) -> str:
        return self._k("operator", "*")

    def all_static(self) -> list[str]:
        """Every concrete key (used by the test that passes each through zenoh.KeyExpr)."""
        keys = [self.frame, self.labels, self.detections, self.prototype, self.target,
                self.track_state, self.plan_path, self.cmd_velocity, self.telemetry,
                self.health_all, self.alive_all, self.operator_all]
        keys += [self.health(w) for w in WORKER_NAMES] + [self.alive(w) for w in WORKER_NAMES]
        keys += [self.operator(op) for op in OPERATOR_OPS]
        return keys
