"""Blocky articulated humanoids: appearance, body geometry, walking animation, forward kinematics.

A person is a torso box (the base, frame origin on the ground between the feet, +x = facing)
with links: left leg, right leg, left arm, right arm (revolute about the body's y axis, i.e. they
swing forward / back), head and hair (fixed). 7 boxes = 84 triangles per person, so rendering
stays cheap, and the same boxes give an exact analytic silhouette (see `silhouette_parts`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sim.render import ArticulatedSpec, BoxPart, LinkPart

RGB = tuple[float, float, float]

SHIRTS: tuple[RGB, ...] = (
    (0.80, 0.10, 0.10), (0.10, 0.30, 0.80), (0.10, 0.60, 0.20), (0.95, 0.80, 0.10), (0.95, 0.95, 0.95),
    (0.15, 0.15, 0.15), (0.60, 0.20, 0.70), (0.95, 0.50, 0.10), (0.40, 0.75, 0.90), (0.55, 0.35, 0.20),
)
TROUSERS: tuple[RGB, ...] = (
    (0.10, 0.12, 0.30), (0.12, 0.12, 0.12), (0.45, 0.40, 0.30), (0.55, 0.55, 0.58), (0.25, 0.35, 0.55),
    (0.35, 0.22, 0.12), (0.80, 0.75, 0.60),
)
HAIR: tuple[RGB, ...] = ((0.08, 0.06, 0.05), (0.35, 0.22, 0.10), (0.80, 0.65, 0.35), (0.50, 0.50, 0.50), (0.60, 0.20, 0.10))
SKIN: tuple[RGB, ...] = ((0.96, 0.80, 0.69), (0.85, 0.65, 0.50), (0.62, 0.44, 0.30), (0.40, 0.27, 0.18))

N_REVOLUTE = 4  # legs then arms
SLOT_SCALES = (1.0, 0.95, 1.05, 0.92, 1.08, 0.98, 1.02, 0.96, 1.04)  # height scale of body k (cycled)
PERSON_RADIUS = 0.35  # m, footprint radius used to inflate the occupancy grid for walking


@dataclass(frozen=True)
class Appearance:
    """Colours (RGB in [0, 1]) and a height scale (1.0 = 1.71 m tall)."""

    shirt: RGB
    trousers: RGB
    skin: RGB
    hair: RGB
    scale: float = 1.0


def sample_appearances(rng: np.random.Generator, n_distractors: int) -> list[Appearance]:
    """Target appearance first, then n distractors. About half the distractors are near-look-alikes
    of the target (same shirt, or same trousers and hair, ...) that still differ in one colour.
    Scales are left at 1.0: the world sets them from the body each person is given."""

    def pick(pal: tuple[RGB, ...]) -> RGB:
        return pal[int(rng.integers(len(pal)))]

    def fresh() -> Appearance:
        return Appearance(pick(SHIRTS), pick(TROUSERS), pick(SKIN), pick(HAIR))

    target = fresh()
    out = [target]
    for i in range(n_distractors):
        if i % 2 == 0:  # look-alike: copy the target, change one or two components
            a = target
            mode = int(rng.integers(3))
            if mode == 0:
                a = replace(a, trousers=_other(rng, TROUSERS, target.trousers))
            elif mode == 1:
                a = replace(a, shirt=_other(rng, SHIRTS, target.shirt))
            else:
                a = replace(a, hair=_other(rng, HAIR, target.hair), trousers=_other(rng, TROUSERS, target.trousers))
        else:
            a = fresh()
            if a.shirt == target.shirt and a.trousers == target.trousers:
                a = replace(a, trousers=_other(rng, TROUSERS, target.trousers))
        out.append(a)
    return out


def _other(rng: np.random.Generator, pal: tuple[RGB, ...], not_this: RGB) -> RGB:
    choices = [c for c in pal if c != not_this]
    return choices[int(rng.integers(len(choices)))]


def _part_table(s: float) -> list[tuple[str, tuple, tuple, tuple, bool]]:
    """(colour key, half extents, joint position, box offset from joint, revolute) for base + links."""
    return [
        ("shirt", (0.10 * s, 0.18 * s, 0.30 * s), (0, 0, 0), (0, 0, 1.17 * s), False),  # torso (base)
        ("trousers", (0.07 * s, 0.07 * s, 0.435 * s), (0, 0.09 * s, 0.87 * s), (0, 0, -0.435 * s), True),
        ("trousers", (0.07 * s, 0.07 * s, 0.435 * s), (0, -0.09 * s, 0.87 * s), (0, 0, -0.435 * s), True),
        ("shirt", (0.055 * s, 0.055 * s, 0.30 * s), (0, 0.245 * s, 1.44 * s), (0, 0, -0.30 * s), True),
        ("shirt", (0.055 * s, 0.055 * s, 0.30 * s), (0, -0.245 * s, 1.44 * s), (0, 0, -0.30 * s), True),
        ("skin", (0.10 * s, 0.09 * s, 0.11 * s), (0, 0, 1.47 * s), (0, 0, 0.11 * s), False),
        ("hair", (0.105 * s, 0.095 * s, 0.045 * s), (0, 0, 1.47 * s), (-0.01 * s, 0, 0.195 * s), False),
    ]


def colour_keys() -> list[str]:
    """Colour key of the base (index 0) and each link (index i + 1)."""
    return [row[0] for row in _part_table(1.0)]


def humanoid_spec(app: Appearance) -> ArticulatedSpec:
    """Renderer geometry of a person with appearance `app`."""
    rows = _part_table(app.scale)

    def box(key: str, half: tuple, off: tuple) -> BoxPart:
        return BoxPart(tuple(half), tuple(off), (*getattr(app, key), 1.0))

    base = box(rows[0][0], rows[0][1], rows[0][3])
    links = tuple(
        LinkPart(box(k, half, off), tuple(joint), (0.0, 1.0, 0.0) if rev else None)
        for k, half, joint, off, rev in rows[1:]
    )
    return ArticulatedSpec(base, links)


def height(app: Appearance) -> float:
    """Standing height, m."""
    return 1.71 * app.scale


def walk_angles(phase: float, speed: float) -> np.ndarray:
    """Joint angles (4,) rad [left leg, right leg, left arm, right arm] at gait phase (rad) and
    walking speed (m/s): amplitude grows with speed, arms swing against the legs."""
    amp = 0.5 * min(1.0, speed / 1.2)
    s = math.sin(phase)
    return np.array([amp * s, -amp * s, -0.7 * amp * s, 0.7 * amp * s])


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
BOX_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)
                      if bin(i ^ j).count("1") == 1], dtype=np.int64)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def silhouette_parts(app: Appearance, x: float, y: float, yaw: float, angles: np.ndarray) -> np.ndarray:
    """World corners (7, 8, 3) m of every box of a person at (x, y) m, yaw rad, joint angles (4,)."""
    rz = _rot_z(yaw)
    pos = np.array([x, y, 0.0])
    out = np.empty((7, 8, 3))
    k = 0
    for i, (_, half, joint, off, rev) in enumerate(_part_table(app.scale)):
        r = rz @ _rot_y(float(angles[k])) if rev else rz
        if rev:
            k += 1
        centre = pos + rz @ np.asarray(joint, dtype=np.float64) + r @ np.asarray(off, dtype=np.float64)
        out[i] = centre + (_CORNERS * np.asarray(half)) @ r.T
    return out
