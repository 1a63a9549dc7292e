"""Static scene geometry and its domain randomization (colours, textures, lighting).

Big surfaces are tiled into boxes of at most TILE metres (TinyRenderer draws huge triangles near
the camera as black wedges); hidden interior tiles of tall obstacles are skipped.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import numpy as np

from sim.maps import WALL_THICKNESS, MapSpec, Obstacle
from sim.render import BoxPart, Lighting, Renderer

TILE = 2.5  # m, largest tile edge
FLOOR_TILE = 2.0  # m


def _splits(length: float, max_len: float) -> list[tuple[float, float]]:
    """(centre offset, half length) of n equal pieces of a segment of `length` centred at 0."""
    n = max(1, int(math.ceil(length / max_len - 1e-9)))
    piece = length / n
    return [(-length / 2 + piece * (i + 0.5), piece / 2) for i in range(n)]


def tile_obstacle(ob: Obstacle) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """(centre (3,), half extents (3,)) of the render tiles of one obstacle."""
    xs, ys, zs = _splits(2 * ob.hx, TILE), _splits(2 * ob.hy, TILE), _splits(ob.height, TILE)
    out = []
    for i, (ox, hx) in enumerate(xs):
        for j, (oy, hy) in enumerate(ys):
            for k, (oz, hz) in enumerate(zs):
                inner = 0 < i < len(xs) - 1 and 0 < j < len(ys) - 1
                if inner and k < len(zs) - 1:
                    continue  # fully hidden inside the obstacle
                out.append(((ob.cx + ox, ob.cy + oy, ob.height / 2 + oz), (hx, hy, hz)))
    return out


def make_textures(seed: int = 12345, size: int = 16) -> list[np.ndarray]:
    """Procedural grey-level textures (size, size, 3) uint8, tinted per obstacle at reset.
    Fine patterns: TinyRenderer maps only a corner of the texture onto a box face."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size]
    pats = [
        ((xx // 1 + yy // 1) % 2) * 0.35 + 0.65,  # checker
        (yy % 2) * 0.3 + 0.7,  # horizontal stripes
        (xx % 3 == 0) * -0.35 + 1.0,  # vertical lines
        0.75 + 0.25 * rng.random((size, size)),  # noise
        np.where((yy % 2 == 0) | ((xx + (yy // 2) * 2) % 4 == 0), 0.7, 1.0),  # bricks
    ]
    return [np.repeat((255 * np.clip(p, 0, 1)).astype(np.uint8)[:, :, None], 3, axis=2) for p in pats]


@dataclass
class SceneHandles:
    """Renderer handles: floor tiles with their checker parity, obstacle tiles grouped per obstacle."""

    floor: list[tuple[int, int]]
    obstacles: list[list[int]]
    kinds: list[str]


def build_scene(renderer: Renderer, spec: MapSpec) -> SceneHandles:
    """Add floor and obstacles (boundary walls included) to the renderer."""
    t = WALL_THICKNESS
    w, h = spec.x_max - spec.x_min + 2 * t, spec.y_max - spec.y_min + 2 * t
    cx, cy = (spec.x_min + spec.x_max) / 2, (spec.y_min + spec.y_max) / 2
    floor = []
    for i, (ox, hx) in enumerate(_splits(w, FLOOR_TILE)):
        for j, (oy, hy) in enumerate(_splits(h, FLOOR_TILE)):
            hnd = renderer.add_box(BoxPart((hx, hy, 0.01)), (cx + ox, cy + oy, -0.015))  # top 5 mm below the feet
            floor.append((hnd, (i + j) % 2))
    obstacles, kinds = [], []
    for ob in spec.all_obstacles():
        obstacles.append([renderer.add_box(BoxPart(half), centre) for centre, half in tile_obstacle(ob)])
        kinds.append(ob.kind)
    return SceneHandles(floor, obstacles, kinds)


_BASE_HUE = {"wall": 0.08, "building": 0.6, "car": 0.0, "furniture": 0.1, "pillar": 0.55, "shelf": 0.07}


def _hsv(h: float, s: float, v: float) -> tuple[float, float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, s, v)
    return (r, g, b, 1.0)


def randomize_scene(renderer: Renderer, handles: SceneHandles, textures: list[int], rng: np.random.Generator | None) -> Lighting:
    """Recolour floor and obstacles and pick a lighting; rng None = the fixed default look."""
    if rng is None:
        f = (_hsv(0.1, 0.1, 0.55), _hsv(0.1, 0.1, 0.45))
        for hnd, par in handles.floor:
            renderer.set_color(hnd, -1, f[par])
        for tiles, kind in zip(handles.obstacles, handles.kinds):
            c = _hsv(_BASE_HUE.get(kind, 0.0), 0.35, 0.7)
            for hnd in tiles:
                renderer.set_color(hnd, -1, c)
        return Lighting()
    fh = float(rng.random())
    f = (_hsv(fh, rng.uniform(0, 0.3), rng.uniform(0.45, 0.7)), _hsv(fh, rng.uniform(0, 0.3), rng.uniform(0.3, 0.5)))
    for hnd, par in handles.floor:
        renderer.set_color(hnd, -1, f[par])
    for tiles, kind in zip(handles.obstacles, handles.kinds):
        c = _hsv(float(rng.random()), float(rng.uniform(0.1, 0.7)), float(rng.uniform(0.35, 0.95)))
        k = int(rng.integers(len(textures) + 1))
        tex = textures[k] if k < len(textures) else None
        for hnd in tiles:
            renderer.set_color(hnd, -1, c, tex)
    az, el = float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(math.radians(35), math.radians(80)))
    tint = 1.0 - rng.uniform(0, 0.15, size=3)
    return Lighting(
        direction=(math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)),
        color=tuple(float(v) for v in tint),
        ambient=float(rng.uniform(0.45, 0.7)),
        diffuse=float(rng.uniform(0.3, 0.55)),
        specular=float(rng.uniform(0.0, 0.1)),
    )
