"""Planning scenes for the Planning-20k-style collector: layouts, textures, rendering, visibility.

A layout is an empty rectangular room with axis-aligned box obstacles built around one occlusion
structure, plus the target's and the tracker's poses:

- ``single``: one box; the target stands just off one edge of its footprint, the tracker off an
  adjacent edge (the target hides behind the corner).
- ``double``: two boxes in a line with a central gap; the target stands just behind one box, the
  tracker in front of the line (the path goes through the gap).
- ``corridor``: left, right and rear walls of a hallway; the target stands inside along one side
  wall, the tracker outside, beside the entrance, on the same side (that wall hides the target).

Plus 0-3 clutter boxes. Geometry uses ``sim.maps`` types; rendering uses ``sim.render`` (pybullet
TinyRenderer), people use ``sim.people``, the amodal box ``sim.silhouette``. Visible fraction =
target pixels in the full render / target pixels in a second render with every obstacle removed. Blocking; one pybullet client per ``render_layout``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.camera import CameraPose, Intrinsics
from sim.maps import WALL_THICKNESS, MapSpec, Obstacle
from sim.occupancy import OccupancyGrid, rasterize
from sim.people import Appearance, humanoid_spec, sample_appearances, silhouette_parts, walk_angles
from sim.render import BoxPart, Lighting, PyBulletRenderer
from sim.silhouette import amodal_box

STRUCTURES: tuple[str, ...] = ("single", "double", "corridor")
PERSON_RADIUS_M = 0.25  # footprint radius used to keep the target clear of obstacles


@dataclass(frozen=True)
class SceneConfig:
    """Scene and camera settings (defaults match ``sim.config.WorldConfig``).

    Attributes:
        image_width, image_height, fov_diag_deg: camera; camera_height_m, camera_pitch_deg: mount.
        resolution: occupancy grid cell (m). grid_cells: stored grids are padded to this square size.
        max_room_m: rooms larger than this (either side) are rejected (must fit ``grid_cells``).
        tracker_yaw_noise_deg: the tracker faces the target up to this error.
    """

    image_width: int = 160
    image_height: int = 120
    fov_diag_deg: float = 82.6
    camera_height_m: float = 1.6
    camera_pitch_deg: float = -8.0
    resolution: float = 0.1
    grid_cells: int = 160
    max_room_m: float = 15.5
    tracker_yaw_noise_deg: float = 15.0

    def __post_init__(self) -> None:
        if self.max_room_m > self.grid_cells * self.resolution:
            raise ValueError(f"max_room_m={self.max_room_m} does not fit grid_cells*resolution={self.grid_cells * self.resolution}")
        if not self.resolution > 0:
            raise ValueError(f"resolution must be > 0, got {self.resolution}")

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.image_width, self.image_height, self.fov_diag_deg)


@dataclass(frozen=True)
class Layout:
    """A room, its obstacles and the two agents. Poses are world (x, y, yaw) m/rad."""

    spec: MapSpec
    structure: str
    tracker: tuple[float, float, float]
    target: tuple[float, float, float]
    appearance: Appearance
    gait_phase: float


# ----------------------------------------------------------------------------- layouts
def _rot(k: int, x: float, y: float) -> tuple[float, float]:
    for _ in range(k % 4):
        x, y = -y, x
    return x, y


def _rot_box(k: int, ob: Obstacle) -> Obstacle:
    cx, cy = _rot(k, ob.cx, ob.cy)
    hx, hy = (ob.hy, ob.hx) if k % 2 else (ob.hx, ob.hy)
    return Obstacle(cx, cy, hx, hy, ob.height, ob.kind)


def _canonical(rng: np.random.Generator, structure: str,
               long_walls: bool = False) -> tuple[list[Obstacle], tuple[float, float], tuple[float, float]]:
    """Obstacles, target (x, y) and tracker (x, y) in the structure's own frame.

    ``long_walls`` swaps the boxes of ``single`` and ``double`` for thin walls of the benchmark maps'
    size (single: 0.2-0.4 m thick, 4-9 m long, 2.4-3.6 m high; double: two 2.5-6 m walls, 1.0-2.6 m
    gap); ``corridor`` is unchanged.
    """
    u = rng.uniform
    r = PERSON_RADIUS_M
    # Draw ranges (metres) of the box-sized occluders and of the long walls; the draws are made in
    # the same order either way, so a sample's RNG stream does not depend on the flag.
    if structure == "single":
        half_t, half_len, height = ((0.1, 0.2), (2.0, 4.5), (2.4, 3.6)) if long_walls else ((0.3, 1.2), (0.4, 1.5), (1.9, 2.6))
        hx, hy = u(*half_t), u(*half_len)
        obs = [Obstacle(0.0, 0.0, hx, hy, u(*height), "occluder")]
        target = (hx + r + u(0.05, 0.4), u(-hy, hy))
        side = 1.0 if rng.random() < 0.5 else -1.0
        tracker = (u(-hx - 2.0, hx), side * (hy + u(0.8, 3.0)))
    elif structure == "double":
        thick, gap, length, height = (((0.2, 0.4), (1.0, 2.6), (2.5, 6.0), (2.4, 3.6)) if long_walls
                                      else ((0.3, 0.8), (1.0, 1.8), (1.0, 2.5), (1.9, 2.6)))
        t, g = u(*thick), u(*gap)
        la, lb = u(*length), u(*length)
        hgt = u(*height)
        obs = [Obstacle(0.0, g / 2 + la / 2, t / 2, la / 2, hgt, "occluder"),
               Obstacle(0.0, -g / 2 - lb / 2, t / 2, lb / 2, hgt, "occluder")]
        ty = u(g / 2 + 0.2, g / 2 + la) if rng.random() < 0.5 else -u(g / 2 + 0.2, g / 2 + lb)
        target = (t / 2 + r + u(0.05, 0.5), ty)
        tracker = (-u(1.5, 3.5), u(-g / 2 - lb, g / 2 + la))
    elif structure == "corridor":
        t, w, length = u(0.2, 0.4), u(1.4, 2.2), u(3.0, 5.0)
        hgt = u(2.1, 2.8)
        obs = [Obstacle(length / 2, w / 2 + t / 2, length / 2, t / 2, hgt, "occluder"),
               Obstacle(length / 2, -w / 2 - t / 2, length / 2, t / 2, hgt, "occluder"),
               Obstacle(length + t / 2, 0.0, t / 2, w / 2 + t, hgt, "occluder")]
        side = 1.0 if rng.random() < 0.5 else -1.0
        target = (u(1.0, length - 0.4), side * (w / 2 - r - u(0.05, 0.25)))
        tracker = (-u(0.8, 3.0), side * (w / 2 + u(0.4, 2.5)))
    else:
        raise ValueError(f"structure must be one of {STRUCTURES}, got {structure!r}")
    return obs, target, tracker


def _overlaps(ob: Obstacle, others: list[Obstacle], margin: float) -> bool:
    return any(abs(ob.cx - o.cx) < ob.hx + o.hx + margin and abs(ob.cy - o.cy) < ob.hy + o.hy + margin for o in others)


def sample_layout(rng: np.random.Generator, structure: str, cfg: SceneConfig,
                  long_walls: bool = False) -> Layout | None:
    """One random layout of ``structure`` (``long_walls``: see ``_canonical``); None when this draw
    is geometrically invalid."""
    obs, target, tracker = _canonical(rng, structure, long_walls)
    k = int(rng.integers(4))
    obs = [_rot_box(k, o) for o in obs]
    target, tracker = _rot(k, *target), _rot(k, *tracker)
    xs = [o.cx - o.hx for o in obs] + [o.cx + o.hx for o in obs] + [target[0], tracker[0]]
    ys = [o.cy - o.hy for o in obs] + [o.cy + o.hy for o in obs] + [target[1], tracker[1]]
    m = rng.uniform(1.2, 3.5, size=4)
    x_min, x_max, y_min, y_max = min(xs) - m[0], max(xs) + m[1], min(ys) - m[2], max(ys) + m[3]
    if max(x_max - x_min, y_max - y_min) > cfg.max_room_m:
        return None
    # clutter away from the structure and the agents
    clutter: list[Obstacle] = []
    for _ in range(int(rng.integers(0, 4))):
        hx, hy = rng.uniform(0.2, 0.7, size=2)
        ob = Obstacle(float(rng.uniform(x_min + hx, x_max - hx)), float(rng.uniform(y_min + hy, y_max - hy)),
                      float(hx), float(hy), float(rng.uniform(0.5, 2.2)), "clutter")
        agents = [Obstacle(p[0], p[1], 0.0, 0.0, 0.0, "agent") for p in (target, tracker)]
        if not _overlaps(ob, obs + clutter, 0.8) and not _overlaps(ob, agents, 1.0):
            clutter.append(ob)
    spec = MapSpec(f"planning_{structure}", "oavat/Planning-v0", float(x_min), float(x_max), float(y_min), float(y_max),
                   tuple(obs + clutter), 0, wall_height=3.0, resolution=cfg.resolution)
    # agents must stand clear of every obstacle
    for p, clear in ((target, PERSON_RADIUS_M), (tracker, 0.35)):
        if any(o.contains(p[0], p[1], clear) for o in spec.obstacles):
            return None
    noise = math.radians(cfg.tracker_yaw_noise_deg)
    yaw = math.atan2(target[1] - tracker[1], target[0] - tracker[0]) + float(rng.uniform(-noise, noise))
    app = sample_appearances(rng, 0)[0]
    return Layout(spec, structure, (float(tracker[0]), float(tracker[1]), yaw),
                  (float(target[0]), float(target[1]), float(rng.uniform(-math.pi, math.pi))), app,
                  float(rng.uniform(0, 2 * math.pi)))


MAX_OBSTACLES = 8  # stored slots per sample: structure (<= 3) + clutter (<= 3)
_KINDS = ("occluder", "clutter")


def layout_to_arrays(layout: Layout) -> dict[str, np.ndarray]:
    """Fixed-size arrays that let ``layout_from_arrays`` rebuild the layout (for re-rendering).

    room float32 (4,) [x_min, x_max, y_min, y_max]; obstacles float32 (MAX_OBSTACLES, 6)
    [cx, cy, hx, hy, height, kind (0 occluder, 1 clutter)], NaN rows unused; person float32 (15,)
    [shirt rgb, trousers rgb, skin rgb, hair rgb, scale, target yaw, gait phase].
    """
    spec = layout.spec
    if len(spec.obstacles) > MAX_OBSTACLES:
        raise ValueError(f"layout has {len(spec.obstacles)} obstacles, more than MAX_OBSTACLES={MAX_OBSTACLES}")
    obs = np.full((MAX_OBSTACLES, 6), np.nan, dtype=np.float32)
    for i, o in enumerate(spec.obstacles):
        obs[i] = [o.cx, o.cy, o.hx, o.hy, o.height, _KINDS.index(o.kind)]
    a = layout.appearance
    person = np.array([*a.shirt, *a.trousers, *a.skin, *a.hair, a.scale, layout.target[2], layout.gait_phase], dtype=np.float32)
    return {"room": np.array([spec.x_min, spec.x_max, spec.y_min, spec.y_max], dtype=np.float32), "obstacles": obs,
            "person": person}


def layout_from_arrays(room: np.ndarray, obstacles: np.ndarray, person: np.ndarray, tracker_pose: np.ndarray,
                       target_xy: np.ndarray, structure: str, resolution: float) -> Layout:
    """Inverse of :func:`layout_to_arrays` (float32 rounding aside)."""
    obs = tuple(Obstacle(*(float(v) for v in row[:5]), _KINDS[int(row[5])]) for row in obstacles if np.isfinite(row[0]))
    r = [float(v) for v in room]
    spec = MapSpec(f"planning_{structure}", "oavat/Planning-v0", r[0], r[1], r[2], r[3], obs, 0, wall_height=3.0,
                   resolution=resolution)
    p = [float(v) for v in person]
    app = Appearance(tuple(p[0:3]), tuple(p[3:6]), tuple(p[6:9]), tuple(p[9:12]), p[12])
    return Layout(spec, structure, tuple(float(v) for v in tracker_pose),
                  (float(target_xy[0]), float(target_xy[1]), p[13]), app, p[14])


def occupancy(layout: Layout) -> OccupancyGrid:
    """Raw (not inflated) occupancy of the room; outside the room counts as occupied."""
    return rasterize(layout.spec)


def padded_grid(grid: OccupancyGrid, cells: int) -> np.ndarray:
    """(cells, cells) bool: ``grid.occupied`` in the low corner, True elsewhere (outside the room)."""
    rows, cols = grid.shape
    if rows > cells or cols > cells:
        raise ValueError(f"grid {grid.shape} larger than grid_cells={cells}")
    out = np.ones((cells, cells), dtype=bool)
    out[:rows, :cols] = grid.occupied
    return out


# ----------------------------------------------------------------------------- appearance
def procedural_texture(rng: np.random.Generator, size: int = 64) -> np.ndarray:
    """(size, size, 3) uint8 random texture: noise, checker, stripes or bricks in random colours."""
    c0, c1 = rng.uniform(0, 255, size=3), rng.uniform(0, 255, size=3)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    kind = int(rng.integers(4))
    if kind == 0:
        import cv2
        n = rng.standard_normal((size, size))
        s = float(rng.uniform(1.0, 6.0))
        mix = cv2.GaussianBlur(n, (0, 0), s)
        mix = (mix - mix.min()) / max(np.ptp(mix), 1e-9)
    elif kind == 1:
        p = int(rng.integers(4, 17))
        mix = ((xx // p + yy // p) % 2).astype(np.float64)
    elif kind == 2:
        a = rng.uniform(0, np.pi)
        p = rng.uniform(4, 16)
        mix = 0.5 + 0.5 * np.sin(2 * np.pi * (xx * np.cos(a) + yy * np.sin(a)) / p)
    else:
        bh, bw = int(rng.integers(6, 13)), int(rng.integers(12, 25))
        row = yy // bh
        mortar = (yy % bh < 1) | (((xx + (row % 2) * bw / 2) % bw) < 1)
        mix = mortar.astype(np.float64)
    img = c0[None, None] * (1 - mix[..., None]) + c1[None, None] * mix[..., None]
    img += rng.normal(0, 6, size=img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


DEFAULT_LIGHT = Lighting()
_DEFAULT_FLOOR = (0.72, 0.70, 0.66, 1.0)
_DEFAULT_WALL = (0.86, 0.84, 0.78, 1.0)
_DEFAULT_OBSTACLE = (0.55, 0.57, 0.62, 1.0)


def random_lighting(rng: np.random.Generator) -> Lighting:
    az, el = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 1.4)
    return Lighting(direction=(math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)),
                    color=tuple(float(c) for c in rng.uniform(0.75, 1.0, size=3)),
                    ambient=float(rng.uniform(0.3, 0.8)), diffuse=float(rng.uniform(0.2, 0.7)),
                    specular=float(rng.uniform(0.0, 0.2)))


# ----------------------------------------------------------------------------- rendering
@dataclass
class Observation:
    """rgb (H, W, 3) uint8; box_px [cx, cy, w, h] amodal (unclipped) or None; visible_px: target
    pixels in the view; silhouette_px: target pixels with no obstacle in the scene (both inside the
    image); visible_fraction = visible_px / silhouette_px (0 if none)."""

    rgb: np.ndarray
    box_px: np.ndarray | None
    visible_px: int
    silhouette_px: int

    @property
    def visible_fraction(self) -> float:
        return self.visible_px / self.silhouette_px if self.silhouette_px else 0.0


def _tiles(x0: float, x1: float, y0: float, y1: float, tile: float) -> list[tuple[float, float, float, float]]:
    """Split a rectangle into tiles (cx, cy, hx, hy) no larger than ``tile`` (TinyRenderer dislikes huge triangles)."""
    nx, ny = max(1, math.ceil((x1 - x0) / tile)), max(1, math.ceil((y1 - y0) / tile))
    wx, wy = (x1 - x0) / nx, (y1 - y0) / ny
    return [(x0 + (i + 0.5) * wx, y0 + (j + 0.5) * wy, wx / 2, wy / 2) for i in range(nx) for j in range(ny)]


def render_layout(layout: Layout, cfg: SceneConfig, textured: bool, rng: np.random.Generator,
                  pose: tuple[float, float, float] | None = None) -> Observation:
    """Render the tracker's view (or ``pose``'s) with the target, count target pixels, get its amodal box.

    ``textured`` switches on domain randomization (procedural textures, colours, lighting), drawn from ``rng``.
    """
    spec = layout.spec
    ren = PyBulletRenderer()
    try:
        def colour(default: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
            return tuple(float(c) for c in rng.uniform(0.25, 1.0, size=3)) + (1.0,) if textured else default

        floor_rgba, wall_rgba = colour(_DEFAULT_FLOOR), colour(_DEFAULT_WALL)
        textures = [ren.load_texture(procedural_texture(rng)) for _ in range(3)] if textured else []
        t = WALL_THICKNESS
        handles: list[tuple[int, tuple]] = []
        for cx, cy, hx, hy in _tiles(spec.x_min - t, spec.x_max + t, spec.y_min - t, spec.y_max + t, 2.0):
            handles.append((ren.add_box(BoxPart((hx, hy, 0.01), (0, 0, 0), floor_rgba), (cx, cy, -0.01)), floor_rgba))
        walls = spec.all_obstacles()[len(spec.obstacles):]
        for w in walls:
            for cx, cy, hx, hy in _tiles(w.cx - w.hx, w.cx + w.hx, w.cy - w.hy, w.cy + w.hy, 2.0):
                handles.append((ren.add_box(BoxPart((hx, hy, w.height / 2), (0, 0, 0), wall_rgba), (cx, cy, w.height / 2)), wall_rgba))
        for ob in spec.obstacles:
            rgba = colour(_DEFAULT_OBSTACLE)
            for cx, cy, hx, hy in _tiles(ob.cx - ob.hx, ob.cx + ob.hx, ob.cy - ob.hy, ob.cy + ob.hy, 2.0):
                handles.append((ren.add_box(BoxPart((hx, hy, ob.height / 2), (0, 0, 0), rgba), (cx, cy, ob.height / 2)), rgba))
        if textured:
            for h, rgba in handles:
                if rng.random() < 0.7:
                    ren.set_color(h, -1, rgba, textures[int(rng.integers(len(textures)))])
        tx, ty, tyaw = layout.target
        person = ren.add_articulated(humanoid_spec(layout.appearance), (tx, ty, 0.0), tyaw)
        angles = walk_angles(layout.gait_phase, 1.0)
        ren.set_joint_angles(person, angles)
        x, y, yaw = pose or layout.tracker
        cam = CameraPose(x, y, cfg.camera_height_m, yaw, math.radians(cfg.camera_pitch_deg))
        light = random_lighting(rng) if textured else DEFAULT_LIGHT
        out = ren.render(cam, cfg.intrinsics, light, segmentation=True)
        visible = int((out.seg == person).sum())
        for h, _ in handles:  # second render without any obstacle: the unoccluded target pixels
            ren.set_pose(h, (1e4, 1e4, -1e3), 0.0)
        alone = ren.render(cam, cfg.intrinsics, light, segmentation=True)
        box = amodal_box(silhouette_parts(layout.appearance, tx, ty, tyaw, angles), cam, cfg.intrinsics)
        return Observation(out.rgb, box, visible, int((alone.seg == person).sum()))
    finally:
        ren.close()
