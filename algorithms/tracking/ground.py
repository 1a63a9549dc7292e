"""World-frame target motion for coasting through occlusions (beyond the paper).

The paper's Kalman filter (``kalman.py``) lives in the image. While the target is hidden the
drone keeps moving, and a box coasting in the image cannot tell the drone's motion from the
target's: fly toward a hidden target and its predicted box never grows, turn and it never
moves (we compensate the turn, not the translation). A person walks on the ground, so this
module filters *where on the ground* the target is:

- :class:`Odometry` dead-reckons the drone's planar pose (x, y m, yaw rad, CCW) in a frame fixed
  at the start, from the executed commands (docs/CONVENTIONS.md: [v_forward, v_lateral (+ right),
  v_vertical, yaw_rate (+ clockwise)]). Exact in the kinematic simulator except when an obstacle
  stops the drone; on a Tello it drifts like any dead reckoning (seconds of coasting only).
- :class:`GroundTracker` back-projects each confident (amodal) tracker box to a ground point
  (``PinholeCamera.box_to_ground_point``: range from the box height), moves it into the
  odometry frame and runs a constant-velocity Kalman filter (filterpy) on state
  ``[X, Y, VX, VY]`` (m, m/s). Its measurement noise is split along and across the line of
  sight, both growing with range: a range from a box height is good to ~``range_noise_frac``, a
  bearing from the box column far better (``lateral_noise_frac``), so a target crossing the view
  gets its velocity within a few frames. In ``confidence`` mode both grow with the paper's
  sigma^2(c_t) (Eq. 9): ``R = Rot diag(s_along^2, s_across^2) Rot^T (1 + conf_gain sigma^2(c))``
  with ``s_along = noise_floor_m + range_noise_frac * range``, ``s_across = noise_floor_m / 2 +
  lateral_noise_frac * range``; ``linear`` mode drops the confidence term (the linear-KF ablation).
  While coasting the velocity decays with ``velocity_tau_s`` (people stop and turn), and
  :meth:`GroundTracker.box` projects the prediction back into the image: the predicted box the
  controller follows and re-detection searches around. A box whose height is not one person's
  (a fragment, two people merged) can update the bearing alone (``update(bearing_only=True)``,
  an extended-Kalman step on atan2 of the line of sight). The planner is conditioned on a point
  between the last sighting and that prediction (:meth:`GroundTracker.toward_prediction`; see
  ``PipelineConfig.plan_box_lead``).

All calls are pure CPU, non-blocking, microseconds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from algorithms.planning.camera import PinholeCamera
from algorithms.tracking.kalman import sigma2

__all__ = ["Odometry", "GroundConfig", "GroundTracker", "camera_from_hfov"]

GROUND_MODES = ("linear", "confidence")
MIN_RANGE_M = 0.3   # nearest a person can stand to the camera (a box cut by the image edge: see reachable)


@dataclass
class Odometry:
    """Planar pose of the drone in its start frame: x, y (m), yaw (rad, CCW from +x)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def advance(self, action: np.ndarray, dt: float) -> None:
        """Integrate one executed command (4,) over ``dt`` s: translate along the current
        heading, then turn (the simulator's order)."""
        if not dt > 0:
            return
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (4,) or not np.all(np.isfinite(a)):
            raise ValueError(f"executed action must be 4 finite values, got {action!r}")
        bx, by = a[0], -a[1]                       # body: x forward, y left (lateral + = right)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        self.x += (bx * c - by * s) * dt
        self.y += (bx * s + by * c) * dt
        self.yaw = math.remainder(self.yaw - a[3] * dt, 2 * math.pi)   # yaw_rate + = clockwise

    def to_world(self, p_body: np.ndarray) -> np.ndarray:
        """(2,) body-frame point (x forward, y left) -> (2,) odometry frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([self.x + p_body[0] * c - p_body[1] * s, self.y + p_body[0] * s + p_body[1] * c])

    def to_body(self, p_world: np.ndarray) -> np.ndarray:
        """(2,) odometry-frame point -> (2,) body frame."""
        dx, dy = p_world[0] - self.x, p_world[1] - self.y
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([dx * c + dy * s, -dx * s + dy * c])


@dataclass(frozen=True)
class GroundConfig:
    """See the module docstring. Distances in m, speeds m/s, times s."""

    mode: str = "confidence"
    person_height_m: float = 1.71     # nominal height behind the box-height range estimate
    noise_floor_m: float = 0.1
    range_noise_frac: float = 0.2
    # across the line of sight the bearing (box column) is far more precise than the range
    # (box height): measured in the simulator (segmented instance boxes, closed loop, mean range
    # 2.7 m), body-frame error rms 0.28 m along vs 0.04 m across. None = isotropic (range noise
    # both ways, the previous behaviour).
    lateral_noise_frac: float | None = 0.02
    conf_gain: float = 10.0           # R multiplier per unit sigma^2(c) (confidence mode)
    accel_std: float = 2.0            # white-noise acceleration, m/s^2 (walkers turn at obstacles)
    init_vel_std: float = 1.0
    velocity_tau_s: float = 3.0       # coasting: the velocity decays with this time constant
    reinit_distance_m: float = 1.5    # a re-acquisition this far from the prediction restarts the filter
    max_bearing_deg: float = 60.0     # box(): a point beside / behind the drone is drawn at this bearing
    lam: float = 15.0
    gamma: float = 0.4

    def __post_init__(self) -> None:
        if self.mode not in GROUND_MODES:
            raise ValueError(f"GroundConfig.mode must be one of {GROUND_MODES}, got {self.mode!r}")
        for name in ("person_height_m", "noise_floor_m", "accel_std", "init_vel_std", "velocity_tau_s",
                     "reinit_distance_m", "max_bearing_deg"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"GroundConfig.{name} must be > 0, got {v!r}")
        if not self.max_bearing_deg < 90.0:
            raise ValueError(f"GroundConfig.max_bearing_deg must be < 90, got {self.max_bearing_deg!r}")
        if not (self.range_noise_frac >= 0 and self.conf_gain >= 0):
            raise ValueError("GroundConfig.range_noise_frac and conf_gain must be >= 0")
        if self.lateral_noise_frac is not None and not self.lateral_noise_frac >= 0:
            raise ValueError(f"GroundConfig.lateral_noise_frac must be >= 0 or None, got {self.lateral_noise_frac!r}")


def camera_from_hfov(width: int, height: int, hfov_deg: float, height_m: float = 1.6,
                     pitch_deg: float = -8.0) -> PinholeCamera:
    """The pinhole camera with this horizontal FOV (deg) at this image size (px)."""
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    diag = 2 * math.degrees(math.atan(0.5 * math.hypot(width, height) / f))
    return PinholeCamera(width, height, diag, height_m, pitch_deg)


class GroundTracker:
    """Constant-velocity Kalman filter of the target's ground position in the odometry frame.

    ``update(box_px, c, odom)`` while tracking, ``predict(dt, coasting)`` every frame,
    ``box(odom, aspect)`` the prediction as an image box [cx, cy, w, h] px (None when the
    point is behind the camera or the filter is not started).
    """

    def __init__(self, camera: PinholeCamera, config: GroundConfig | None = None) -> None:
        self.camera = camera
        self.config = config or GroundConfig()
        self._kf: KalmanFilter | None = None
        self._seen: np.ndarray | None = None   # last measured ground point (odometry frame, m)
        self._since_s = 0.0                     # time since that measurement (s)

    @property
    def initialized(self) -> bool:
        return self._kf is not None

    @property
    def position(self) -> np.ndarray | None:
        """(2,) odometry-frame metres, or None."""
        return None if self._kf is None else self._kf.x[:2, 0].copy()

    @property
    def velocity(self) -> np.ndarray | None:
        """(2,) m/s in the odometry frame, or None."""
        return None if self._kf is None else self._kf.x[2:, 0].copy()

    @property
    def last_seen(self) -> np.ndarray | None:
        """(2,) odometry-frame metres of the last measured ground point, or None."""
        return None if self._seen is None else self._seen.copy()

    def toward_prediction(self, lead: float) -> np.ndarray | None:
        """(2,) odometry-frame metres ``lead`` of the way from the last sighting to the
        prediction (0: where the target was last seen, 1: the prediction); None if not started."""
        if self._kf is None:
            return None
        pos = self._kf.x[:2, 0]
        if self._seen is None or lead >= 1.0:   # exactly the prediction (seen + (pos - seen) can differ by an ulp)
            return pos.copy()
        return self._seen + float(lead) * (pos - self._seen)

    def set_motion(self, position: np.ndarray, velocity: np.ndarray) -> None:
        """Replace the state's position (2,) m and velocity (2,) m/s (odometry frame), keeping its
        covariance (e.g. a prediction turned along an obstacle, `obstacle_coast.slide_step`).
        RuntimeError before the filter has started; ValueError on non-finite input."""
        if self._kf is None:
            raise RuntimeError("GroundTracker.set_motion before the filter has started")
        p = np.asarray(position, dtype=np.float64).reshape(2)
        v = np.asarray(velocity, dtype=np.float64).reshape(2)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            raise ValueError(f"position and velocity must be finite, got {p!r}, {v!r}")
        self._kf.x[:2, 0] = p
        self._kf.x[2:, 0] = v

    def clear(self) -> None:
        self._kf, self._seen, self._since_s = None, None, 0.0

    def reachable(self, box_px: np.ndarray, odom: Odometry, speed_mps: float, cut: bool = False) -> bool:
        """Whether a person in ``box_px`` could be the target: their ground point lies within
        ``speed_mps`` x (time since the last measurement) of the last measured point, widened by
        three standard deviations of the box-to-ground measurement noise along / across the line
        of sight (a range from a box height is poor, a bearing is good). ``cut``: the box is cut
        by the image's top or bottom edge, so its height is a lower bound and the range from it
        only an upper bound: the person may stand anywhere on the line of sight nearer than that
        (down to ``MIN_RANGE_M``), and the point of that segment nearest the last sighting is
        tested. True before any measurement. Pure; does not change the filter."""
        if self._seen is None:
            return True
        z = self.measure(box_px, odom)
        drone = np.array([odom.x, odom.y])
        if cut:
            far = z - drone
            r_far = float(np.hypot(*far))
            if r_far > MIN_RANGE_M:
                u = far / r_far
                r = float(np.clip((self._seen - drone) @ u, MIN_RANGE_M, r_far))
                z = drone + r * u
        los = z - drone
        along, across = self._noise_std(max(float(np.hypot(*los)),
                                            float(np.hypot(*(self._seen - drone))), 1e-6))
        u = los / max(float(np.hypot(*los)), 1e-6)
        d = z - self._seen
        d_along, d_across = float(d @ u), float(d[0] * -u[1] + d[1] * u[0])
        reach = speed_mps * self._since_s
        return (d_along / (reach + 3 * along)) ** 2 + (d_across / (reach + 3 * across)) ** 2 <= 1.0

    def measure(self, box_px: np.ndarray, odom: Odometry) -> np.ndarray:
        """(2,) odometry-frame ground point of the person in ``box_px`` [cx, cy, w, h]."""
        p = self.camera.box_to_ground_point(self.camera.normalize_box(box_px), self.config.person_height_m)
        return odom.to_world(p)

    def _noise_std(self, range_m: float) -> tuple[float, float]:
        """Measurement noise std (m) along and across the line of sight of a point ``range_m`` away,
        before the confidence term (isotropic: both the range noise)."""
        cfg = self.config
        along = cfg.noise_floor_m + cfg.range_noise_frac * range_m
        if cfg.lateral_noise_frac is None:
            return along, along
        return along, cfg.noise_floor_m * 0.5 + cfg.lateral_noise_frac * range_m

    def _noise(self, line_of_sight: np.ndarray, confidence: float) -> np.ndarray:
        """(2, 2) measurement covariance for a point ``line_of_sight`` (2,) m from the drone."""
        cfg = self.config
        range_m = float(np.hypot(*line_of_sight))
        std, lat = self._noise_std(range_m)
        k = 1.0 + (cfg.conf_gain * sigma2(confidence, cfg.lam, cfg.gamma) if cfg.mode == "confidence" else 0.0)
        if cfg.lateral_noise_frac is None or range_m < 1e-6:
            return np.eye(2) * std ** 2 * k
        u = np.asarray(line_of_sight, dtype=np.float64) / range_m
        rot = np.array([[u[0], -u[1]], [u[1], u[0]]])   # columns: along, across the line of sight
        return rot @ np.diag([std ** 2, lat ** 2]) @ rot.T * k

    def _start(self, z: np.ndarray, r: np.ndarray) -> None:
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.array([[z[0]], [z[1]], [0.0], [0.0]])
        kf.H = np.hstack([np.eye(2), np.zeros((2, 2))])
        kf.P = np.zeros((4, 4))
        kf.P[:2, :2] = r                                   # position: as uncertain as the measurement
        kf.P[2, 2] = kf.P[3, 3] = self.config.init_vel_std ** 2
        self._kf = kf

    def update(self, box_px: np.ndarray, confidence: float, odom: Odometry,
               bearing_only: bool = False) -> np.ndarray:
        """Fuse one box; returns the measured ground point (2,). A measurement further than
        ``reinit_distance_m`` from the prediction (a re-acquisition elsewhere) restarts the filter.

        ``bearing_only``: the box's height is not one person's (a fragment, two people merged,
        its height restored from its width), so only its column is trusted: an extended-Kalman
        update of the bearing alone (noise: the across-the-line-of-sight std over the range), and
        the returned point is that line of sight at the prediction's range. Before the filter
        starts there is no range to keep, and the box's own is used."""
        drone = np.array([odom.x, odom.y])
        z = self.measure(box_px, odom)
        if bearing_only and self._kf is not None:
            return self._update_bearing(z - drone, confidence, drone)
        r = self._noise(z - drone, confidence)
        if self._kf is None or np.hypot(*(z - self._kf.x[:2, 0])) > self.config.reinit_distance_m:
            self._start(z, r)
        else:
            self._kf.update(z.reshape(2, 1), R=r)
        self._seen, self._since_s = z, 0.0
        return z

    def _update_bearing(self, line_of_sight: np.ndarray, confidence: float, drone: np.ndarray) -> np.ndarray:
        """The ``bearing_only`` update: (2,) line of sight of the box (m, odometry frame)."""
        rel = self._kf.x[:2, 0] - drone
        rng = max(float(np.hypot(*rel)), MIN_RANGE_M)
        u = line_of_sight / max(float(np.hypot(*line_of_sight)), 1e-6)
        z = drone + max(float(rel @ u), MIN_RANGE_M) * u     # its line of sight at the prediction's range
        if np.hypot(*(z - self._kf.x[:2, 0])) > self.config.reinit_distance_m:
            self._start(z, self._noise(z - drone, confidence))
        else:
            cross = self._noise(rel, confidence)              # across-the-line-of-sight variance ...
            n = np.array([-rel[1], rel[0]]) / rng
            var = float(n @ cross @ n) / rng ** 2             # ... as a bearing variance (rad^2)
            h = np.array([[-rel[1] / rng ** 2, rel[0] / rng ** 2, 0.0, 0.0]])
            innov = math.remainder(math.atan2(u[1], u[0]) - math.atan2(rel[1], rel[0]), 2 * math.pi)
            self._kf.update(h @ self._kf.x + innov, R=np.array([[var]]), H=h)
        self._seen, self._since_s = z, 0.0
        return z

    def predict(self, dt: float, coasting: bool = False) -> None:
        """Advance ``dt`` s (constant velocity); ``coasting`` also decays the velocity."""
        if self._kf is None or not dt > 0:
            return
        self._since_s += dt
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        q1 = self.config.accel_std ** 2 * np.array([[dt ** 4 / 4, dt ** 3 / 2], [dt ** 3 / 2, dt ** 2]])
        q = np.zeros((4, 4))
        q[np.ix_([0, 2], [0, 2])] = q1
        q[np.ix_([1, 3], [1, 3])] = q1
        self._kf.predict(F=f, Q=q)
        if coasting:
            self._kf.x[2:, 0] *= math.exp(-dt / self.config.velocity_tau_s)

    def box(self, odom: Odometry, aspect: float, point: np.ndarray | None = None) -> np.ndarray | None:
        """The predicted person as a box [cx, cy, w, h] px in the current image (w = aspect * h),
        or None if not started; ``point`` (2,) odometry-frame metres: draw a person standing
        there instead of at the prediction. A point beside or behind the drone is moved to a bearing of at
        most ``config.max_bearing_deg`` (same range, min 0.5 m), so its box lies off the image on that
        side: the follow controller then turns toward it at full rate."""
        if self._kf is None:
            return None
        p = odom.to_body(self._kf.x[:2, 0] if point is None else np.asarray(point, dtype=np.float64))
        bearing = math.atan2(p[1], p[0])
        limit = math.radians(self.config.max_bearing_deg)
        if abs(bearing) > limit or p[0] < 0.5:
            r, b = max(float(np.hypot(*p)), 0.5), float(np.clip(bearing, -limit, limit))
            p = np.array([r * math.cos(b), r * math.sin(b)])
            p[0] = max(p[0], 0.5)
        # cx and h invert box_to_ground_point exactly (pitch neglected there); the row comes
        # from the full pinhole model (it only drives the altitude hold)
        f = self.camera.focal_px
        h = f * self.config.person_height_m / p[0]
        cx = 0.5 * self.camera.width - f * p[1] / p[0]
        uv, _ = self.camera.project(np.array([[p[0], p[1], 0.0], [p[0], p[1], self.config.person_height_m]]))
        return np.array([cx, 0.5 * (uv[0, 1] + uv[1, 1]), aspect * h, h])
