"""Map definitions: our analogues of the paper's UnrealCV maps.

A map is a rectangular arena (bounded by walls taller than the drone's ceiling) holding
axis-aligned box obstacles. Geometry only: colours and textures are chosen by the world at reset
(domain randomization). Distractor maps follow the paper's counts (Parking Lot 2D, UrbanCity 4D,
ComplexRoom 4D); the occlusion maps and simple_room hold a single target by default.
"""

from __future__ import annotations

from dataclasses import dataclass

WALL_THICKNESS = 0.3  # m, boundary walls, outside the arena bounds


@dataclass(frozen=True)
class Obstacle:
    """Axis-aligned box standing on the floor: centre (cx, cy) m, half sizes (hx, hy) m, height m."""

    cx: float
    cy: float
    hx: float
    hy: float
    height: float
    kind: str  # "wall", "building", "car", "furniture", "pillar", "shelf"

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Whether the planar point lies within the footprint grown by `margin` m."""
        return abs(x - self.cx) <= self.hx + margin and abs(y - self.cy) <= self.hy + margin


@dataclass(frozen=True)
class MapSpec:
    """One map. Bounds in metres (world frame, x east, y north); people walk inside them."""

    name: str
    env_id: str
    x_min: float
    x_max: float
    y_min: float
    y_max: float
    obstacles: tuple[Obstacle, ...]
    n_distractors: int
    wall_height: float = 3.6
    resolution: float = 0.2  # m per occupancy cell
    walk_speed: tuple[float, float] = (0.6, 1.4)  # m/s, range of the people's walking speed

    def all_obstacles(self) -> tuple[Obstacle, ...]:
        """Interior obstacles plus the four boundary walls."""
        t = WALL_THICKNESS
        w, h = self.x_max - self.x_min, self.y_max - self.y_min
        cx, cy = (self.x_min + self.x_max) / 2, (self.y_min + self.y_max) / 2
        hz = self.wall_height
        walls = (
            Obstacle(cx, self.y_max + t / 2, w / 2 + t, t / 2, hz, "wall"),
            Obstacle(cx, self.y_min - t / 2, w / 2 + t, t / 2, hz, "wall"),
            Obstacle(self.x_max + t / 2, cy, t / 2, h / 2, hz, "wall"),
            Obstacle(self.x_min - t / 2, cy, t / 2, h / 2, hz, "wall"),
        )
        return self.obstacles + walls


def _wall(x0: float, y0: float, x1: float, y1: float, height: float = 3.6, t: float = 0.3) -> Obstacle:
    """Axis-aligned wall from (x0, y0) to (x1, y1) (one of the coordinates equal), thickness t."""
    if x0 == x1:
        return Obstacle(x0, (y0 + y1) / 2, t / 2, abs(y1 - y0) / 2, height, "wall")
    return Obstacle((x0 + x1) / 2, y0, abs(x1 - x0) / 2, t / 2, height, "wall")


def _simple_room() -> MapSpec:
    obs = (
        Obstacle(3.4, 3.6, 0.6, 0.4, 0.75, "furniture"),  # table
        Obstacle(-4.3, 0.0, 0.4, 1.0, 0.85, "furniture"),  # sofa against the west wall
        Obstacle(0.0, -4.6, 1.0, 0.3, 1.0, "furniture"),  # cabinet against the south wall
    )
    return MapSpec("simple_room", "oavat/SimpleRoom-v0", -5, 5, -5, 5, obs, 0, walk_speed=(0.5, 1.2))


def _parking_lot() -> MapSpec:
    cars = []
    for row_y in (-6.5, 6.5):
        for i, x in enumerate((-9.0, -5.8, -2.6, 2.6, 5.8, 9.0)):
            if (i + int(row_y > 0)) % 3 == 2:
                continue  # empty bays
            cars.append(Obstacle(x, row_y, 0.9, 2.2, 1.5, "car"))
    for x in (-3.5, 3.5):
        cars.append(Obstacle(x, 0.0, 2.2, 0.9, 1.5, "car"))
    posts = [Obstacle(x, y, 0.12, 0.12, 4.0, "pillar") for x, y in ((-11, 0), (11, 0), (0, -10.5), (0, 10.5))]
    return MapSpec("parking_lot", "oavat/ParkingLot-v0", -12, 12, -12, 12, tuple(cars + posts), 2)


def _urban_city() -> MapSpec:
    blocks = [Obstacle(sx * 7.5, sy * 7.5, 3.5, 3.5, 8.0, "building") for sx in (-1, 1) for sy in (-1, 1)]
    props = [
        Obstacle(0.0, 0.0, 0.8, 0.8, 1.2, "furniture"),  # fountain / kiosk in the central square
        Obstacle(-2.6, 7.5, 0.3, 1.0, 0.9, "furniture"),  # benches along the streets
        Obstacle(2.6, -7.5, 0.3, 1.0, 0.9, "furniture"),
        Obstacle(7.5, 2.6, 1.0, 0.3, 0.9, "furniture"),
        Obstacle(-7.5, -2.6, 1.0, 0.3, 0.9, "furniture"),
        Obstacle(3.0, 3.0, 0.15, 0.15, 4.0, "pillar"),
        Obstacle(-3.0, -3.0, 0.15, 0.15, 4.0, "pillar"),
    ]
    return MapSpec("urban_city", "oavat/UrbanCity-v0", -13, 13, -13, 13, tuple(blocks + props), 4)


def _complex_room() -> MapSpec:
    obs = [
        Obstacle(-4.5, 3.5, 1.5, 0.25, 2.0, "shelf"),
        Obstacle(-4.5, -3.5, 1.5, 0.25, 2.0, "shelf"),
        Obstacle(4.5, 4.5, 0.25, 1.5, 2.0, "shelf"),
        Obstacle(1.0, -4.0, 0.8, 0.5, 0.75, "furniture"),
        Obstacle(-1.0, 2.0, 0.6, 0.6, 0.75, "furniture"),
        Obstacle(5.0, -2.0, 0.5, 1.0, 0.85, "furniture"),
    ]
    obs += [Obstacle(x, y, 0.2, 0.2, 3.6, "pillar") for x, y in ((-2.5, 0.0), (2.5, 0.0), (0.0, 5.0), (0.0, -5.5))]
    return MapSpec("complex_room", "oavat/ComplexRoom-v0", -7, 7, -7, 7, tuple(obs), 4, walk_speed=(0.5, 1.2))


def _occlusion_single() -> MapSpec:
    obs = (
        _wall(-4.0, 0.0, 4.0, 0.0),  # one long wall across the middle, open at both ends
        Obstacle(-4.0, 5.0, 0.4, 0.4, 3.6, "pillar"),
        Obstacle(4.0, -5.0, 0.4, 0.4, 3.6, "pillar"),
    )
    return MapSpec("occlusion_single", "oavat/OcclusionSingle-v0", -8, 8, -8, 8, obs, 0)


def _occlusion_double() -> MapSpec:
    obs = (
        _wall(-8.0, 0.0, -1.25, 0.0),  # two walls from both sides, 2.5 m gap in the centre
        _wall(1.25, 0.0, 8.0, 0.0),
        _wall(-4.0, 4.0, -4.0, 6.5),
        _wall(4.0, -6.5, 4.0, -4.0),
    )
    return MapSpec("occlusion_double", "oavat/OcclusionDouble-v0", -8, 8, -8, 8, obs, 0)


def _occlusion_corridor() -> MapSpec:
    obs = [Obstacle(x, y, 0.3, 0.3, 3.6, "pillar") for x in (-7.5, -4.5, -1.5, 1.5, 4.5, 7.5) for y in (-1.6, 1.6)]
    obs += [_wall(-6.0, 1.6, -6.0, 4.0), _wall(0.0, -4.0, 0.0, -1.6), _wall(6.0, 1.6, 6.0, 4.0)]
    return MapSpec("occlusion_corridor", "oavat/OcclusionCorridor-v0", -10, 10, -4, 4, tuple(obs), 0)


MAPS: dict[str, MapSpec] = {
    m.name: m
    for m in (
        _simple_room(),
        _parking_lot(),
        _urban_city(),
        _complex_room(),
        _occlusion_single(),
        _occlusion_double(),
        _occlusion_corridor(),
    )
}
MAP_NAMES: tuple[str, ...] = tuple(MAPS)


def get_map(name: str) -> MapSpec:
    """The map called `name`; ValueError listing the known maps otherwise."""
    try:
        return MAPS[name]
    except KeyError:
        raise ValueError(f"map_name {name!r} is unknown; known maps: {', '.join(MAP_NAMES)}") from None
