"""TrackingWorld: the drone, one target person and same-category distractors in a map.

Ground truth per step (the `info` dict):
  rho (m, planar camera-target distance), theta (rad, bearing relative to the camera yaw, + = right),
  visible_fraction = visible target pixels / unoccluded target pixels, where the unoccluded count
  comes from rendering the target alone (a second, one-body pybullet client, same camera, same
  rasterizer: about 0.3 ms, and only when the amodal box touches the image), so an unoccluded
  target gives exactly 1.0 and pixels cut by the image border do not count as occluded;
  visible_pixels, unoccluded_pixels, visible (paper's rule), amodal_box ([cx, cy, w, h] px, None
  behind the camera), reward, collided (this step), collisions (steps with a contact so far),
  step (steps taken), invisible_streak, drone_pose (x, y, z, yaw), target_pose (x, y, yaw),
  flown: the motion the drone actually made during the last step as a command (4,)
  [v_f, v_l m/s, v_z m/s, yaw_rate rad/s] (zeros after reset): what a Tello's velocity telemetry
  reports; it differs from the command sent when a limit clipped it or an obstacle stopped the
  drone (it slides along obstacles).
Randomness: one numpy Generator per episode, seeded by reset(seed), so a seed replays bit for bit.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from sim.camera import CameraPose, Intrinsics, bearing_and_range
from sim.collision import obstacle_array
from sim.config import WorldConfig
from sim.drone import DroneLimits, DronePose, clip_action, step_drone, world_to_command
from sim.maps import MapSpec, get_map
from sim.metrics import EpisodeStats, is_terminated, is_truncated, is_visible, next_invisible_streak, step_reward
from sim.occupancy import OccupancyGrid, rasterize
from sim.people import (PERSON_RADIUS, SLOT_SCALES, Appearance, colour_keys, height, humanoid_spec, sample_appearances,
                        silhouette_parts, walk_angles)
from sim.render import Lighting, PyBulletRenderer, Renderer
from sim.scene import build_scene, make_textures, randomize_scene
from sim.segmenter import CategorySegmenter, Instance
from sim.silhouette import amodal_box
from sim.walker import Walker

log = logging.getLogger(__name__)

_AWAY = (0.0, 0.0, -50.0)  # parking spot under the floor for unused bodies
_DEFAULT_APPEARANCE = Appearance((0.5, 0.5, 0.5), (0.3, 0.3, 0.3), (0.9, 0.8, 0.7), (0.1, 0.1, 0.1))


@dataclass
class Observation:
    """rgb (H, W, 3) uint8; labels (H, W) uint8 anonymous category labels (0 = background,
    1..K in `instances` order); instances: [(mask bool (H, W), box [cx, cy, w, h] px)];
    stamp: simulated seconds since reset."""

    rgb: np.ndarray
    labels: np.ndarray
    instances: list[Instance]
    stamp: float


@dataclass
class WorldState:
    """Poses for plots: drone (x, y, z, yaw), target and distractors (x, y, yaw); world frame m / rad."""

    drone: DronePose
    target: tuple[float, float, float]
    distractors: list[tuple[float, float, float]] = field(default_factory=list)
    step: int = 0
    stamp: float = 0.0


def _segment_distance(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    """Planar distance (m) from point p to the segment a-b."""
    ax, ay = b[0] - a[0], b[1] - a[1]
    t = ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / max(ax * ax + ay * ay, 1e-12)
    t = min(max(t, 0.0), 1.0)
    return math.hypot(p[0] - a[0] - t * ax, p[1] - a[1] - t * ay)


def walkable_grid(grid: OccupancyGrid) -> OccupancyGrid:
    """Where people may stand on the map's occupancy ``grid``: obstacles grown by a person's
    radius + half a cell (inflate() measures from cell centres, bodies must clear the edges)."""
    return grid.inflate(PERSON_RADIUS + grid.resolution / 2)


class TrackingWorld:
    """One simulated tracking episode at a time. Not thread-safe; every call blocks until done
    (a step renders one frame, ~3-6 ms at 160x120)."""

    def __init__(self, config: WorldConfig, renderer_factory: Callable[[], Renderer] | None = None,
                 spec: MapSpec | None = None) -> None:
        """renderer_factory: makes the rendering backend (called twice: the scene and the one-body
        client for unoccluded counts); default `PyBulletRenderer`. spec: an arena to use instead
        of ``config.map_name``'s (e.g. `sim.layouts.random_map`, for training data)."""
        self.config = config
        self.spec = spec if spec is not None else get_map(config.map_name)
        self.metrics_cfg = config.metrics
        self.intr = Intrinsics(config.image_width, config.image_height, config.fov_diag_deg, config.near, config.far)
        self.limits = DroneLimits(config.max_v_xy, config.max_v_z, config.max_yaw_rate, config.z_min, config.z_max,
                                  config.drone_radius)
        self._grid = rasterize(self.spec)
        self._walk_grid = walkable_grid(self._grid)
        self._spawn_grid = self._grid.inflate(config.drone_radius + 0.25)
        self._sight_grid = self._grid.inflate(0.25)  # a clear first view needs a body-wide corridor
        self._boxes = obstacle_array(self.spec.all_obstacles())
        n_d = self.spec.n_distractors if config.n_distractors is None else config.n_distractors
        self.n_distractors = n_d
        make = renderer_factory or PyBulletRenderer
        self._r: Renderer = make()
        self._solo: Renderer = make()
        self._scene = build_scene(self._r, self.spec)
        self._textures = [self._r.load_texture(t) for t in make_textures()]
        # body k has a fixed height scale; people get bodies at random on each reset
        self._scales = [SLOT_SCALES[k % len(SLOT_SCALES)] for k in range(1 + n_d)]
        self._bodies = [self._r.add_articulated(humanoid_spec(replace(_DEFAULT_APPEARANCE, scale=s)), _AWAY)
                        for s in self._scales]
        # the solo client (unoccluded counts, reference image) holds a twin of every body
        self._solo_bodies = [self._solo.add_articulated(humanoid_spec(replace(_DEFAULT_APPEARANCE, scale=s)), _AWAY)
                             for s in self._scales]
        self._solo_body = self._solo_bodies[0]
        speed = self.spec.walk_speed
        self._walkers = [Walker(self._walk_grid, speed)] + [
            Walker(self._walk_grid, (speed[0], speed[1] * 1.1), crossing=True) for _ in range(n_d)]
        self._segmenter = CategorySegmenter(config.min_instance_pixels)
        self._rng: np.random.Generator | None = None
        self._appearances: list[Appearance] = [_DEFAULT_APPEARANCE] * (1 + n_d)
        self._lighting = Lighting()
        self._slots = list(range(1 + n_d))
        self._drone = DronePose(0.0, 0.0, config.start_altitude, 0.0)
        self._step = 0
        self._streak = 0
        self._collisions = 0
        self._stats = EpisodeStats()
        self._closed = False

    # ----------------------------------------------------------------- public API
    def occupancy_grid(self) -> OccupancyGrid:
        """The map's 2-D occupancy (obstacles only, not inflated; outside counts as occupied)."""
        return OccupancyGrid(self._grid.occupied.copy(), self._grid.resolution, self._grid.origin)

    @property
    def state(self) -> WorldState:
        ws = [(w.state.x, w.state.y, w.state.yaw) for w in self._walkers]
        return WorldState(self._drone, ws[0], ws[1:], self._step, self._step * self.config.dt)

    @property
    def episode_stats(self) -> EpisodeStats:
        """AR / EL / success bookkeeping of the current episode."""
        return self._stats

    @property
    def target_appearance(self) -> Appearance:
        return self._appearances[0]

    def reset(self, seed: int | None = None) -> tuple[Observation, dict]:
        """Start an episode. seed: replays exactly; None continues the world's random stream
        (the first reset without a seed uses config.seed)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng(self.config.seed)
        rng = self._rng
        self._lighting = randomize_scene(self._r, self._scene, self._textures, rng if self.config.randomize else None)
        self._appearances = sample_appearances(rng, self.n_distractors)
        # which body is the target is random, so body handles carry no identity
        order = rng.permutation(len(self._bodies))
        self._slots = [int(i) for i in order]  # walker k drives body self._slots[k]
        self._appearances = [replace(a, scale=self._scales[self._slots[k]]) for k, a in enumerate(self._appearances)]
        for k, app in enumerate(self._appearances):
            self._colour_body(self._r, self._bodies[self._slots[k]], app)
        self._solo.set_pose(self._solo_body, _AWAY, 0.0)
        self._solo_body = self._solo_bodies[self._slots[0]]
        self._colour_body(self._solo, self._solo_body, self._appearances[0])
        self._place_everyone(rng)
        log.debug("reset map=%s seed=%s target=%s drone=%s", self.spec.name, seed, self.state.target, self._drone)
        self._step = 0
        self._streak = 0
        self._collisions = 0
        self._stats = EpisodeStats()
        self._sync_bodies()
        obs, info = self._observe(collided=False)
        info["flown"] = (0.0, 0.0, 0.0, 0.0)
        return obs, info

    def _walk_one_step(self) -> None:
        rng, dt = self._rng, self.config.dt
        self._walkers[0].step(dt, rng)
        tgt = (self._walkers[0].state.x, self._walkers[0].state.y)
        for w in self._walkers[1:]:
            w.step(dt, rng, other=tgt)

    def walk(self, steps: int = 1) -> None:
        """Advance only the people by ``steps`` x dt: no drone motion, observation, reward or
        episode bookkeeping (for a camera that renders the scene from elsewhere with
        `render_from`, e.g. the Tello emulator's). Cheap: no rendering."""
        if self._rng is None:
            raise RuntimeError("call reset() before walk()")
        for _ in range(steps):
            self._walk_one_step()
        self._sync_bodies()

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, bool, dict]:
        """Advance dt: people walk, the drone flies the (clipped) command [v_f, v_l, v_z, yaw_rate]."""
        if self._rng is None:
            raise RuntimeError("call reset() before step()")
        dt = self.config.dt
        clip_action(action, self.limits)   # refuse a bad command (ValueError) before anyone walks
        self._walk_one_step()
        before = self._drone
        self._drone, collided, _ = step_drone(self._drone, action, dt, self.limits, self._boxes)
        self._collisions += int(collided)
        self._step += 1
        self._sync_bodies()
        obs, info = self._observe(collided)
        d = self._drone
        flown = world_to_command((d.x - before.x) / dt, (d.y - before.y) / dt, (d.z - before.z) / dt,
                                 math.remainder(d.yaw - before.yaw, 2 * math.pi) / dt, before.yaw)
        info["flown"] = tuple(float(v) for v in flown)
        reward = info["reward"]
        self._streak = next_invisible_streak(self._streak, info["visible"])
        info["invisible_streak"] = self._streak
        terminated = is_terminated(self._streak, self.metrics_cfg)
        truncated = (not terminated) and is_truncated(self._step, self.metrics_cfg)
        self._stats.add(reward, info["visible"])
        self._stats.collisions = self._collisions
        self._stats.reached_max = truncated
        return obs, reward, terminated, truncated, info

    def reference_image(self, size: tuple[int, int] = (128, 256)) -> np.ndarray:
        """RGB (H, W, 3) uint8, size = (W, H): the target alone, standing, seen from the front-left,
        full body, plain (renderer background) backdrop, fixed neutral light."""
        w, h = size
        if w <= 0 or h <= 0:
            raise ValueError(f"size must be positive (width, height), got {size!r}")
        app = self._appearances[0]
        self._solo.set_pose(self._solo_body, (0.0, 0.0, 0.0), 0.0)
        self._solo.set_joint_angles(self._solo_body, [0.0] * 4)
        vfov = math.radians(40.0)
        diag = 2 * math.degrees(math.atan(math.tan(vfov / 2) * math.hypot(w, h) / h))
        intr = Intrinsics(w, h, diag, 0.05, 40.0)
        tall = height(app)
        t = math.tan(vfov / 2)
        dist = max(tall / 2 * 1.12 / t, 0.4 / (t * w / h))  # full height and arm span fit
        az = math.radians(20.0)  # front-ish: 20 deg off the facing direction
        cam = CameraPose(dist * math.cos(az), dist * math.sin(az), tall / 2, math.pi + az, 0.0)
        return self._solo.render(cam, intr, Lighting(), segmentation=False).rgb

    def render_from(self, pose_xy_yaw_z: tuple[float, float, float, float] | np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Render the current scene from a camera at (x, y, yaw, z) (m, m, rad, m; config pitch).
        Returns (rgb (H, W, 3) uint8, anonymous labels (H, W) uint8, target visible fraction).
        Does not change the world."""
        x, y, yaw, z = (float(v) for v in pose_xy_yaw_z)
        cam = CameraPose(x, y, z, yaw, math.radians(self.config.camera_pitch_deg))
        out = self._r.render(cam, self.intr, self._lighting)
        _, labels = self._segmenter.segment(out.seg, self._bodies)
        frac, _, _, _ = self._target_visibility(cam, out.seg)
        return out.rgb, labels, frac

    def place_target(self, x: float, y: float, yaw: float) -> None:
        """Teleport the target (tests, data collection) to a walkable point (x, y) m, yaw rad; it
        replans from there. Takes effect in the next observation."""
        if self._rng is None:
            raise RuntimeError("call reset() before place_target()")
        if not self._walk_grid.is_free(x, y):
            raise ValueError(f"target position ({x!r}, {y!r}) is not walkable in map {self.spec.name}")
        self._walkers[0].reset(self._rng, x, y, yaw)
        self._walkers[0].state.yaw = yaw
        self._sync_bodies()

    def place_drone(self, x: float, y: float, z: float, yaw: float) -> None:
        """Teleport the drone (tests, data collection); (x, y) must be free of obstacles, z is clamped."""
        if not self._grid.inflate(self.config.drone_radius).is_free(x, y):
            raise ValueError(f"drone position ({x!r}, {y!r}) is inside an obstacle in map {self.spec.name}")
        self._drone = DronePose(float(x), float(y), min(max(float(z), self.config.z_min), self.config.z_max), float(yaw))

    def close(self) -> None:
        """Release both renderer clients (idempotent)."""
        if not self._closed:
            self._r.close()
            self._solo.close()
            self._closed = True

    def __enter__(self) -> "TrackingWorld":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- internals
    def _colour_body(self, r: Renderer, handle: int, app: Appearance) -> None:
        for part, key in enumerate(colour_keys()):
            r.set_color(handle, part - 1, (*getattr(app, key), 1.0))

    def _place_everyone(self, rng: np.random.Generator) -> None:
        target = self._walkers[0]
        for _ in range(200):
            tx, ty = target.random_free_point(rng)
            target.reset(rng, tx, ty, float(rng.uniform(-math.pi, math.pi)))
            wp = target.state.waypoints
            if wp:  # face the first waypoint
                target.state.yaw = math.atan2(wp[0][1] - ty, wp[0][0] - tx)
            drone = self._drone_start(rng, tx, ty, target.state.yaw)
            if drone is not None:
                self._drone = drone
                break
        else:
            raise RuntimeError(f"map {self.spec.name}: no start pose with a clear view of the target")
        for w in self._walkers[1:]:
            for _ in range(100):
                x, y = w.random_free_point(rng)
                d_t = math.hypot(x - tx, y - ty)
                d_d = math.hypot(x - self._drone.x, y - self._drone.y)
                if 1.5 < d_t < 9.0 and d_d > 1.5 and _segment_distance((x, y), (self._drone.x, self._drone.y),
                                                                        (tx, ty)) > 0.8:
                    break  # near the target, but not blocking the first view
            w.reset(rng, x, y, float(rng.uniform(-math.pi, math.pi)))

    def _drone_start(self, rng: np.random.Generator, tx: float, ty: float, tyaw: float) -> DronePose | None:
        """Behind the target at d*, facing it, in free space with a clear line of sight."""
        d = self.metrics_cfg.d_star
        base = tyaw + math.pi
        for k in range(12):
            a = base + (k + 1) // 2 * (0.35 if k % 2 else -0.35)
            x, y = tx + d * math.cos(a), ty + d * math.sin(a)
            if self._spawn_grid.is_free(x, y) and self._sight_grid.line_free((x, y), (tx, ty)):
                return DronePose(x, y, self.config.start_altitude, math.atan2(ty - y, tx - x))
        return None

    def _sync_bodies(self) -> None:
        for k, w in enumerate(self._walkers):
            s = w.state
            hnd = self._bodies[self._slots[k]]
            self._r.set_pose(hnd, (s.x, s.y, 0.0), s.yaw)
            self._r.set_joint_angles(hnd, walk_angles(s.phase, s.speed))

    def _camera(self) -> CameraPose:
        d = self._drone
        return CameraPose(d.x, d.y, d.z, d.yaw, math.radians(self.config.camera_pitch_deg))

    def _target_visibility(self, cam: CameraPose, seg: np.ndarray) -> tuple[float, int, int, np.ndarray | None]:
        """(visible fraction, visible px, unoccluded px, amodal box) of the target from `cam`."""
        s = self._walkers[0].state
        angles = walk_angles(s.phase, s.speed)
        box = amodal_box(silhouette_parts(self._appearances[0], s.x, s.y, s.yaw, angles), cam, self.intr)
        visible = int(np.count_nonzero(seg == self._bodies[self._slots[0]]))
        unoccluded = 0
        if box is not None and self._box_in_image(box):
            self._solo.set_pose(self._solo_body, (s.x, s.y, 0.0), s.yaw)
            self._solo.set_joint_angles(self._solo_body, angles)
            solo = self._solo.render(cam, self.intr, self._lighting)
            unoccluded = int(np.count_nonzero(solo.seg == self._solo_body))
        frac = min(1.0, visible / unoccluded) if unoccluded > 0 else 0.0
        return frac, visible, unoccluded, box

    def _box_in_image(self, box: np.ndarray) -> bool:
        cx, cy, w, h = box
        return cx + w / 2 > 0 and cx - w / 2 < self.intr.width and cy + h / 2 > 0 and cy - h / 2 < self.intr.height

    def _observe(self, collided: bool) -> tuple[Observation, dict]:
        cam = self._camera()
        out = self._r.render(cam, self.intr, self._lighting)
        instances, labels = self._segmenter.segment(out.seg, self._bodies)
        frac, vis_px, unocc_px, box = self._target_visibility(cam, out.seg)
        s = self._walkers[0].state
        rho, theta = bearing_and_range(cam.x, cam.y, cam.yaw, s.x, s.y)
        visible = is_visible(rho, theta, frac, vis_px, self.metrics_cfg)
        info = {
            "rho": rho,
            "theta": theta,
            "visible_fraction": frac,
            "visible_pixels": vis_px,
            "unoccluded_pixels": unocc_px,
            "visible": visible,
            "amodal_box": box,
            "reward": step_reward(rho, theta, self.metrics_cfg),
            "collided": bool(collided),
            "collisions": self._collisions,
            "step": self._step,
            "invisible_streak": self._streak,
            "drone_pose": (self._drone.x, self._drone.y, self._drone.z, self._drone.yaw),
            "target_pose": (s.x, s.y, s.yaw),
        }
        obs = Observation(out.rgb, labels, instances, self._step * self.config.dt)
        return obs, info
