"""Validated configuration for the tracking simulator.

`WorldConfig` is the one config type of `sim.world.TrackingWorld`; `MetricsConfig` holds the
paper's reward / visibility constants (Sec. 4.1) and is derived from it with `WorldConfig.metrics`.
Every bad field raises `ValueError` naming the field and the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.maps import MAP_NAMES


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def _non_negative(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")


def _positive_int(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class MetricsConfig:
    """Reward and visibility constants.

    d_star: desired planar distance to the target, m. rho_max: max distance still "in view", m.
    theta_max_deg: max |bearing| still "in view", degrees (the reward uses it in radians).
    visible_fraction_threshold: min (visible target pixels / unoccluded target pixels).
    min_visible_pixels: min visible target pixels. lost_steps: consecutive invisible steps that
    terminate an episode. max_steps: steps that truncate it.
    """

    d_star: float = 2.5
    rho_max: float = 7.5
    theta_max_deg: float = 45.0
    visible_fraction_threshold: float = 0.2
    min_visible_pixels: int = 4
    lost_steps: int = 50
    max_steps: int = 500

    def __post_init__(self) -> None:
        _positive("d_star", self.d_star)
        _positive("rho_max", self.rho_max)
        if not (0 < self.theta_max_deg <= 180):
            raise ValueError(f"theta_max_deg must be in (0, 180], got {self.theta_max_deg!r}")
        if not (0 <= self.visible_fraction_threshold <= 1):
            raise ValueError(
                f"visible_fraction_threshold must be in [0, 1], got {self.visible_fraction_threshold!r}"
            )
        _positive_int("min_visible_pixels", self.min_visible_pixels)
        _positive_int("lost_steps", self.lost_steps)
        _positive_int("max_steps", self.max_steps)

    @property
    def theta_max(self) -> float:
        """theta_max in radians."""
        return math.radians(self.theta_max_deg)


@dataclass(frozen=True, kw_only=True)
class WorldConfig:
    """Configuration of one `TrackingWorld`.

    map_name: one of `sim.maps.MAP_NAMES`. seed: default seed of the first reset.
    image_width/height: camera image size, px. fov_diag_deg: diagonal field of view (Tello 82.6 deg);
    horizontal/vertical FOV follow from it and the aspect (see `sim.camera.Intrinsics`).
    camera_pitch_deg: fixed camera pitch, + = up. dt: simulated seconds per step.
    n_distractors: same-category distractors; None = the map's default.
    randomize: domain randomization of colours, textures and lighting on each reset.
    max_v_xy (m/s, on the planar norm), max_v_z (m/s), max_yaw_rate (rad/s): action clip limits.
    z_min/z_max: altitude clamp, m. drone_radius: collision radius, m. start_altitude: m.
    near/far: camera clip planes, m.
    """

    map_name: str = "simple_room"
    seed: int = 0
    image_width: int = 160
    image_height: int = 120
    fov_diag_deg: float = 82.6
    camera_pitch_deg: float = -8.0
    dt: float = 0.1
    n_distractors: int | None = None
    max_steps: int = 500
    lost_steps: int = 50
    randomize: bool = True
    visible_fraction_threshold: float = 0.2
    min_visible_pixels: int = 4
    d_star: float = 2.5
    rho_max: float = 7.5
    theta_max_deg: float = 45.0
    max_v_xy: float = 2.0
    max_v_z: float = 1.0
    max_yaw_rate: float = 1.75
    z_min: float = 0.5
    z_max: float = 3.0
    drone_radius: float = 0.15
    start_altitude: float = 1.6
    near: float = 0.05
    far: float = 40.0
    min_instance_pixels: int = 4

    def __post_init__(self) -> None:
        if self.map_name not in MAP_NAMES:
            raise ValueError(f"map_name {self.map_name!r} is unknown; known maps: {', '.join(MAP_NAMES)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        _positive_int("image_width", self.image_width)
        _positive_int("image_height", self.image_height)
        if not (0 < self.fov_diag_deg < 170):
            raise ValueError(f"fov_diag_deg must be in (0, 170), got {self.fov_diag_deg!r}")
        if not (-90 < self.camera_pitch_deg < 90):
            raise ValueError(f"camera_pitch_deg must be in (-90, 90), got {self.camera_pitch_deg!r}")
        _positive("dt", self.dt)
        if self.n_distractors is not None and (
            isinstance(self.n_distractors, bool) or not isinstance(self.n_distractors, int) or self.n_distractors < 0
        ):
            raise ValueError(f"n_distractors must be None or a non-negative integer, got {self.n_distractors!r}")
        for name in ("max_v_xy", "max_v_z", "max_yaw_rate", "drone_radius", "near", "far"):
            _positive(name, getattr(self, name))
        _non_negative("z_min", self.z_min)
        _positive("z_max", self.z_max)
        if self.z_min >= self.z_max:
            raise ValueError(f"z_min must be < z_max, got z_min={self.z_min!r}, z_max={self.z_max!r}")
        if not (self.z_min <= self.start_altitude <= self.z_max):
            raise ValueError(f"start_altitude must be in [z_min, z_max], got {self.start_altitude!r}")
        if self.near >= self.far:
            raise ValueError(f"near must be < far, got near={self.near!r}, far={self.far!r}")
        _positive_int("min_instance_pixels", self.min_instance_pixels)
        self.metrics  # validates the metric fields

    @property
    def metrics(self) -> MetricsConfig:
        """The reward / visibility constants of this world."""
        return MetricsConfig(
            d_star=self.d_star,
            rho_max=self.rho_max,
            theta_max_deg=self.theta_max_deg,
            visible_fraction_threshold=self.visible_fraction_threshold,
            min_visible_pixels=self.min_visible_pixels,
            lost_steps=self.lost_steps,
            max_steps=self.max_steps,
        )
