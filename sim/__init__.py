"""oavat simulator: headless CPU tracking world (pybullet TinyRenderer), metrics, gym env.

The main names below load lazily (PEP 562), so `import sim.tello` or `import sim.maps` does not
pull in pybullet. `import sim.env` registers the gymnasium ids `oavat/<Map>-v0`.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "MAP_NAMES": "sim.maps",
    "CategorySegmenter": "sim.segmenter",
    "EpisodeStats": "sim.metrics",
    "IdlePolicy": "sim.policies",
    "MetricsConfig": "sim.config",
    "Observation": "sim.world",
    "OccupancyGrid": "sim.occupancy",
    "OraclePolicy": "sim.policies",
    "TrackingWorld": "sim.world",
    "WorldConfig": "sim.config",
    "WorldState": "sim.world",
    "aggregate": "sim.metrics",
    "is_visible": "sim.metrics",
    "step_reward": "sim.metrics",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
