"""Confidence-aware Kalman filter on the box (paper Sec. 3.2, Eqs. 6-9).

State ``x = [cx, cy, w, h, dcx, dcy, dw, dh]`` in pixels and pixels/s; the
transition F is constant-velocity and built from the real ``dt`` of every
step (frames drop, so one frame is never assumed to be 1/35 s).

Measurement noise (Eq. 9): ``sigma^2(c) = 1 / (1 + exp(lambda (c - gamma)))``
with lambda = 15, gamma = 0.4. sigma^2 lies in (0, 1) and has no unit. Used
literally as pixel^2 it would be < 1 px^2 for every confidence, far below the
prior variance of any real box, so the gain would be ~1 whatever c is and the
confidence would do nothing. We therefore scale it to the box size:

    R_t = (sigma^2(c_t) * s^2 + r_floor_px^2) * I,   s = sqrt(w * h) of the prior box

i.e. at c = gamma the measurement std is s/sqrt(2) (half a box of doubt), at
c = 1 about 1 % of the box; ``r_floor_px`` keeps R positive definite (pixel
quantisation). Scale-relative noise makes the filter behave the same at 160x120
and 960x720. Process noise Q is the discrete white-noise-acceleration model with
acceleration std ``accel_std_frac * s`` px/s^2 per coordinate.

Updates are applied only when ``c_t >= eta_c`` (Algorithm 1, line 12); the
prediction continues through losses. Variants for the ablations:
``none`` (the box is the last accepted measurement, no motion model),
``linear`` (standard KF, constant R = (linear_r_frac * s)^2 I),
``confidence`` (the method). All calls are pure CPU, non-blocking, microseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from algorithms.types import validate_box

__all__ = ["KalmanConfig", "ConfidenceKalman", "sigma2", "KALMAN_MODES"]

KALMAN_MODES = ("none", "linear", "confidence")


def sigma2(confidence: float, lam: float = 15.0, gamma: float = 0.4) -> float:
    """Eq. 9: ``1 / (1 + exp(lam * (c - gamma)))``, unitless, in (0, 1). Overflow-safe."""
    z = lam * (float(confidence) - gamma)
    if z >= 0:
        e = math.exp(-z)
        return e / (1.0 + e)
    return 1.0 / (1.0 + math.exp(z))


@dataclass(frozen=True)
class KalmanConfig:
    """Configuration of :class:`ConfidenceKalman` (see module docstring for the units)."""

    mode: str = "confidence"
    lam: float = 15.0
    gamma: float = 0.4
    eta_c: float = 0.5
    r_floor_px: float = 0.5
    linear_r_frac: float = 0.1
    accel_std_frac: float = 2.0
    init_vel_std_frac: float = 1.0
    init_pos_std_frac: float = 0.05
    min_size_px: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in KALMAN_MODES:
            raise ValueError(f"KalmanConfig.mode must be one of {KALMAN_MODES}, got {self.mode!r}")
        for name in ("lam", "r_floor_px", "linear_r_frac", "accel_std_frac", "init_vel_std_frac",
                     "init_pos_std_frac", "min_size_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"KalmanConfig.{name} must be finite and > 0, got {v!r}")
        for name in ("gamma", "eta_c"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"KalmanConfig.{name} must be in [0, 1], got {v!r}")


def _transition(dt: float) -> np.ndarray:
    f = np.eye(8)
    f[0:4, 4:8] = np.eye(4) * dt
    return f


def _process_noise(dt: float, accel_std: np.ndarray) -> np.ndarray:
    """Discrete white-noise acceleration, per coordinate, accel_std (4,) px/s^2."""
    q = np.zeros((8, 8))
    var = accel_std ** 2
    q[0:4, 0:4] = np.diag(var * dt ** 4 / 4.0)
    q[0:4, 4:8] = np.diag(var * dt ** 3 / 2.0)
    q[4:8, 0:4] = np.diag(var * dt ** 3 / 2.0)
    q[4:8, 4:8] = np.diag(var * dt ** 2)
    return q


class ConfidenceKalman:
    """Box filter; ``reset(box)`` to (re)start, then ``predict(dt)`` / ``update(box, c)``.

    ``box`` is ``H x`` (4,) px or None before the first reset. ``extrapolate(dt)``
    returns the box ``dt`` seconds ahead without mutating the state.
    """

    def __init__(self, config: KalmanConfig | None = None) -> None:
        self.config = config or KalmanConfig()
        self._kf: KalmanFilter | None = None
        self._last_box: np.ndarray | None = None
        self.last_gain: np.ndarray | None = None
        self.last_R: np.ndarray | None = None

    # -- life cycle -------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self._last_box is not None

    def reset(self, box: np.ndarray) -> None:
        """Start from ``box`` [cx, cy, w, h] px with zero velocity (re-acquisition)."""
        b = validate_box(box)
        self._last_box = b
        self.last_gain = None
        if self.config.mode == "none":
            self._kf = None
            return
        s = math.sqrt(b[2] * b[3])
        kf = KalmanFilter(dim_x=8, dim_z=4)
        kf.x = np.concatenate([b, np.zeros(4)]).reshape(8, 1)
        kf.H = np.hstack([np.eye(4), np.zeros((4, 4))])
        pos_std = max(self.config.init_pos_std_frac * s, self.config.r_floor_px)
        vel_std = self.config.init_vel_std_frac * s
        kf.P = np.diag([pos_std ** 2] * 4 + [vel_std ** 2] * 4)
        self._kf = kf

    def clear(self) -> None:
        """Forget the target (back to uninitialised)."""
        self._kf = None
        self._last_box = None

    # -- maths ------------------------------------------------------------
    def _size(self) -> float:
        b = self.box
        assert b is not None
        return math.sqrt(max(b[2], self.config.min_size_px) * max(b[3], self.config.min_size_px))

    def measurement_noise(self, confidence: float) -> np.ndarray:
        """R_t (4, 4) px^2 for the current prior box size (see module docstring)."""
        cfg = self.config
        s = self._size()
        if cfg.mode == "linear":
            var = (cfg.linear_r_frac * s) ** 2
        else:
            var = sigma2(confidence, cfg.lam, cfg.gamma) * s ** 2
        return np.eye(4) * (var + cfg.r_floor_px ** 2)

    def predict(self, dt: float) -> np.ndarray | None:
        """Advance the state by ``dt`` seconds (>= 0); returns the predicted box or None."""
        dt = self._check_dt(dt)
        if self._kf is None:
            return self.box
        s = self._size()
        f = _transition(dt)
        q = _process_noise(dt, np.full(4, self.config.accel_std_frac * s))
        self._kf.predict(F=f, Q=q)
        self._enforce_min_size(self._kf.x)
        return self.box

    def update(self, box: np.ndarray, confidence: float) -> bool:
        """Fuse measurement ``box`` with confidence ``c`` in [0, 1]; True if applied.

        Refused (returns False) when ``c < eta_c``. Raises ValueError on a bad box
        or confidence, RuntimeError before :meth:`reset`.
        """
        z = validate_box(box, "measurement box")
        c = float(confidence)
        if not (math.isfinite(c) and 0.0 <= c <= 1.0):
            raise ValueError(f"confidence must be in [0, 1], got {confidence!r}")
        if not self.initialized:
            raise RuntimeError("ConfidenceKalman.update before reset(box)")
        if c < self.config.eta_c:
            return False
        if self._kf is None:  # mode none: pass-through
            self._last_box = z
            return True
        r = self.measurement_noise(c)
        self._kf.update(z.reshape(4, 1), R=r)
        self._enforce_min_size(self._kf.x)
        self.last_gain = np.array(self._kf.K, copy=True)
        self.last_R = r
        self._last_box = self.box
        return True

    def shift(self, dx: float, dy: float = 0.0) -> None:
        """Move the box estimate by (dx, dy) px, velocity and covariance unchanged (a known,
        deterministic image motion, e.g. the camera's own rotation). No-op before reset."""
        if self._kf is not None:
            self._kf.x[0, 0] += float(dx)
            self._kf.x[1, 0] += float(dy)
        if self._last_box is not None:
            self._last_box = self._last_box + np.array([float(dx), float(dy), 0.0, 0.0])

    def damp_velocity(self, factor: float) -> None:
        """Scale the velocity estimate by ``factor`` in [0, 1] (coasting: the longer the target is
        unseen, the less its last velocity says about where it is)."""
        f = float(factor)
        if not 0.0 <= f <= 1.0:
            raise ValueError(f"factor must be in [0, 1], got {factor!r}")
        if self._kf is not None:
            self._kf.x[4:8, 0] *= f

    def extrapolate(self, dt: float) -> np.ndarray | None:
        """Box ``dt`` s ahead of the current state, state unchanged (for 'now' in the service)."""
        dt = self._check_dt(dt)
        if self._kf is None:
            return self.box
        x = _transition(dt) @ self._kf.x
        self._enforce_min_size(x)
        return x[0:4, 0].copy()

    @property
    def box(self) -> np.ndarray | None:
        """Current box estimate (4,) px, or None before reset."""
        if self._kf is None:
            return None if self._last_box is None else self._last_box.copy()
        return self._kf.x[0:4, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        """(4,) px/s; zeros in mode 'none' or before reset."""
        if self._kf is None:
            return np.zeros(4)
        return self._kf.x[4:8, 0].copy()

    @property
    def covariance(self) -> np.ndarray | None:
        return None if self._kf is None else np.array(self._kf.P, copy=True)

    def _enforce_min_size(self, x: np.ndarray) -> None:
        m = self.config.min_size_px
        x[2, 0] = max(x[2, 0], m)
        x[3, 0] = max(x[3, 0], m)

    @staticmethod
    def _check_dt(dt: float) -> float:
        d = float(dt)
        if not (math.isfinite(d) and d >= 0.0):
            raise ValueError(f"dt must be finite and >= 0 seconds, got {dt!r}")
        return d
