"""Random arenas in the style of the tracking maps, for training data only.

The benchmark maps (`sim.maps`) are fixed layouts, so frames rendered in them cannot train a model
that is then scored in them. `random_map` draws a fresh arena from the same kinds and sizes of
obstacle the benchmark maps use (buildings, walls, cars, shelves, furniture, pillars), rendered by
the same world (`TrackingWorld(..., spec=random_map(rng))`), so a model trained on its frames sees
the benchmark's look without seeing its layouts. Pure, microseconds.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from sim.maps import MapSpec, Obstacle

Draw = Callable[[np.random.Generator], tuple[tuple[float, float], float]]
# kind -> (most of that kind in one arena, sampler: rng -> (half sizes (hx, hy) m, height m))
_KINDS: dict[str, tuple[int, Draw]] = {
    "building": (3, lambda r: ((r.uniform(1.5, 3.5), r.uniform(1.5, 3.5)), 8.0)),
    "wall": (4, lambda r: (_oriented(r, r.uniform(1.0, 4.0), 0.15), 3.6)),
    "car": (6, lambda r: (_oriented(r, 2.2, 0.9), 1.5)),
    "shelf": (4, lambda r: (_oriented(r, 1.5, 0.25), 2.0)),
    "furniture": (5, lambda r: ((r.uniform(0.3, 1.0), r.uniform(0.3, 1.0)), r.uniform(0.75, 1.2))),
    "pillar": (5, lambda r: ((lambda h: (h, h))(r.uniform(0.12, 0.4)), r.uniform(3.6, 4.0))),
}
GAP_M = 1.2          # free corridor kept between any two obstacles (walkers and the drone pass)
EDGE_M = 1.0         # free band kept along the arena's boundary walls
MAX_TRIES = 60       # placement attempts per obstacle before it is dropped


def _oriented(rng: np.random.Generator, long_half: float, short_half: float) -> tuple[float, float]:
    return (long_half, short_half) if rng.random() < 0.5 else (short_half, long_half)


def random_map(rng: np.random.Generator, name: str = "random", n_distractors: int | None = None) -> MapSpec:
    """One random arena: half extents 6-13 m, up to `_KINDS`' counts of each kind placed with
    `GAP_M` between footprints; ``n_distractors`` None draws 0-4 people besides the target."""
    hx_room, hy_room = float(rng.uniform(6.0, 13.0)), float(rng.uniform(6.0, 13.0))
    placed: list[Obstacle] = []
    for kind, (most, draw) in _KINDS.items():
        if kind == "building" and min(hx_room, hy_room) < 9.0:
            continue   # a building would fill a small arena
        for _ in range(int(rng.integers(0, most + 1))):
            (hx, hy), height = draw(rng)
            if hx >= hx_room - EDGE_M or hy >= hy_room - EDGE_M:
                continue   # does not fit between the boundary bands
            for _ in range(MAX_TRIES):
                cx = float(rng.uniform(-hx_room + EDGE_M + hx, hx_room - EDGE_M - hx))
                cy = float(rng.uniform(-hy_room + EDGE_M + hy, hy_room - EDGE_M - hy))
                if all(abs(cx - o.cx) > hx + o.hx + GAP_M or abs(cy - o.cy) > hy + o.hy + GAP_M for o in placed):
                    placed.append(Obstacle(cx, cy, float(hx), float(hy), float(height), kind))
                    break
    people = int(rng.integers(0, 5)) if n_distractors is None else int(n_distractors)
    return MapSpec(name, "oavat/Random-v0", -hx_room, hx_room, -hy_room, hy_room, tuple(placed), people)
