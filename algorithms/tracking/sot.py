"""CPU single-object tracker: multi-channel correlation filter (MOSSE/DCF family).

``init(frame, box)``, then ``update(frame) -> (box, confidence)`` per frame.

Model. The patch around the target (``padding`` x its size) is warped to a
fixed ``template`` x ``template`` window; features are three channels (grey,
red-green and yellow-blue opponent colour), mean-removed and cosine-windowed.
A linear-kernel multi-channel filter ``H = G F* / (sum |F|^2 + lambda)`` (running
averages, learning rate ``lr``) is trained on a Gaussian label; MOSSE-style
affine perturbations of the first patch stabilise the start. Each update
finds the translation, then a DSST-style one-dimensional scale filter over
``n_scales`` resampled target patches (ratio ``scale_step``) finds the scale.

Confidence ``c`` in [0, 1]. ``c_psr`` maps the peak-to-sidelobe ratio
linearly from ``psr_low`` (0) to ``psr_high`` (1); if an ``appearance`` callback
is given (similarity of the tracked box to the prototype, e.g. Eq. 4 on the
descriptor), ``c_app`` maps it from ``sim_low`` to ``sim_high`` and
``c = sqrt(c_psr * c_app)`` (both must hold: an occluder of another colour
kills ``c_app``; clutter or a blur kills the PSR). The filter is not trained on
frames with ``c < update_min`` so occluders do not enter the template.
Pure numpy/OpenCV, single thread, ~1-2 ms per update at 320x240.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from algorithms.types import clip_box, validate_box, validate_image

__all__ = ["DCFConfig", "DCFTracker", "AppearanceFn", "TrackedBox", "with_appearance"]

AppearanceFn = Callable[[np.ndarray, np.ndarray], "float | None"]


@dataclass(frozen=True)
class DCFConfig:
    template: int = 64
    padding: float = 1.5
    sigma_factor: float = 0.1
    lam: float = 1e-2
    lr: float = 0.08
    scale_step: float = 1.03      # DSST-style 1-D scale filter: n_scales samples, ratio scale_step
    n_scales: int = 13
    scale_model: int = 24          # each scale sample is warped to scale_model x scale_model
    scale_lr: float = 0.025
    max_scale_change: float = 1.05  # per update
    psr_low: float = 4.0
    psr_high: float = 12.0
    sim_low: float = 0.5
    sim_high: float = 0.85
    update_min: float = 0.5
    sidelobe_halfwidth: int = 5
    init_perturbations: int = 6
    min_size_px: float = 4.0

    def __post_init__(self) -> None:
        if self.template < 16 or self.template % 2:
            raise ValueError(f"DCFConfig.template must be an even int >= 16, got {self.template}")
        for name in ("padding", "sigma_factor", "lam", "scale_step", "psr_high", "min_size_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"DCFConfig.{name} must be > 0, got {v!r}")
        if self.n_scales < 3 or self.n_scales % 2 == 0:
            raise ValueError(f"DCFConfig.n_scales must be odd and >= 3, got {self.n_scales}")
        if self.max_scale_change < 1.0:
            raise ValueError(f"DCFConfig.max_scale_change must be >= 1, got {self.max_scale_change}")
        for name in ("lr", "scale_lr", "update_min"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"DCFConfig.{name} must be in [0, 1], got {v!r}")
        if self.psr_low >= self.psr_high:
            raise ValueError(f"DCFConfig.psr_low={self.psr_low} must be < psr_high={self.psr_high}")
        if self.sim_low >= self.sim_high:
            raise ValueError(f"DCFConfig.sim_low={self.sim_low} must be < sim_high={self.sim_high}")


def with_appearance(c_track: float, similarity: float | None, sim_low: float, sim_high: float) -> float:
    """The tracker's confidence with the appearance term: ``sqrt(c_track * c_app)``, ``c_app`` the
    prototype ``similarity`` mapped linearly from ``sim_low`` (0) to ``sim_high`` (1); both must
    hold. ``similarity`` None (not measured): ``c_track`` alone."""
    if similarity is None:
        return c_track
    c_app = float(np.clip((similarity - sim_low) / (sim_high - sim_low), 0.0, 1.0))
    return math.sqrt(c_track * c_app)


class TrackedBox:
    """What every tracker T here exposes of its state: ``initialized`` and ``box`` [cx, cy, w, h] px."""

    _box: np.ndarray | None = None

    @property
    def initialized(self) -> bool:
        return self._box is not None

    @property
    def box(self) -> np.ndarray | None:
        return None if self._box is None else self._box.copy()


class DCFTracker(TrackedBox):
    """Correlation-filter tracker with PSR (+ optional appearance) confidence; see module docstring."""

    def __init__(self, config: DCFConfig | None = None, appearance: AppearanceFn | None = None) -> None:
        self.config = config or DCFConfig()
        self.appearance = appearance
        n = self.config.template
        self._window = np.outer(np.hanning(n), np.hanning(n)).astype(np.float32)
        self._box: np.ndarray | None = None
        self.last_psr = float("nan")
        self.last_similarity: float | None = None
        self.last_confidence = 0.0

    # -- features ---------------------------------------------------------
    def _patch(self, frame: np.ndarray, center: np.ndarray, size: np.ndarray, rot_deg: float = 0.0,
               scale: float = 1.0) -> np.ndarray:
        """Warp the padded region around ``center`` (size ``size`` px) to template x template x 3 float32."""
        n = self.config.template
        region = size * (1.0 + self.config.padding) * scale
        sx, sy = n / max(region[0], 1.0), n / max(region[1], 1.0)
        a = math.radians(rot_deg)
        ca, sa = math.cos(a), math.sin(a)
        m = np.array([[sx * ca, sx * sa, 0.0], [-sy * sa, sy * ca, 0.0]])
        m[:, 2] = np.array([n / 2.0, n / 2.0]) - m[:, :2] @ center
        return cv2.warpAffine(frame, m, (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _features(self, patch: np.ndarray) -> np.ndarray:
        p = patch.astype(np.float32) * (1.0 / 255.0)
        r, g, b = p[..., 0], p[..., 1], p[..., 2]
        chans = np.stack([0.299 * r + 0.587 * g + 0.114 * b, r - g, 0.5 * (r + g) - b])
        chans -= chans.mean(axis=(1, 2), keepdims=True)
        return np.fft.fft2(chans * self._window[None])

    def _label(self, size: np.ndarray) -> np.ndarray:
        n = self.config.template
        target_px = n / (1.0 + self.config.padding)
        sigma = max(self.config.sigma_factor * target_px, 1.0)
        ys, xs = np.mgrid[0:n, 0:n].astype(np.float32)
        g = np.exp(-0.5 * (((xs - n // 2) ** 2 + (ys - n // 2) ** 2) / sigma ** 2))
        return np.fft.fft2(np.fft.ifftshift(g))

    # -- public -----------------------------------------------------------
    def init(self, frame: np.ndarray, box: np.ndarray) -> None:
        """Start tracking ``box`` [cx, cy, w, h] px in ``frame`` (H, W, 3) uint8 RGB."""
        validate_image(frame, "frame")
        b = validate_box(box)
        h_img, w_img = frame.shape[:2]
        b = clip_box(b, w_img, h_img, self.config.min_size_px)
        self._box = b
        self._g = self._label(b[2:])
        rng = np.random.default_rng(0)
        samples = [(0.0, 1.0)] + [(float(rng.uniform(-6, 6)), float(rng.uniform(0.95, 1.05)))
                                  for _ in range(self.config.init_perturbations)]
        a = np.zeros((3, self.config.template, self.config.template), dtype=np.complex128)
        bsum = np.zeros((self.config.template, self.config.template))
        for rot, sc in samples:
            f = self._features(self._patch(frame, b[:2], b[2:], rot, sc))
            a += self._g[None] * np.conj(f)
            bsum += np.sum((f * np.conj(f)).real, axis=0)
        self._a = a / len(samples)
        self._b = bsum / len(samples)
        ns = self.config.n_scales
        k = np.arange(ns) - ns // 2
        self._scale_factors = self.config.scale_step ** k.astype(np.float64)  # ascending, 1.0 in the middle
        sig = math.sqrt(ns) / 4.0
        self._gs = np.fft.fft(np.fft.ifftshift(np.exp(-0.5 * (k / sig) ** 2)))
        self._scale_window = np.hanning(ns + 2)[1:-1]
        fs = self._scale_features(frame, b)
        self._sa = self._gs[None] * np.conj(fs)
        self._sb = np.sum((fs * np.conj(fs)).real, axis=0)
        self.last_psr, self.last_similarity, self.last_confidence = float("inf"), None, 1.0

    def relocate(self, box: np.ndarray) -> None:
        """Move the tracked box to ``box`` [cx, cy, w, h] px (e.g. the segmented instance the
        tracker is associated with) *without* retraining: the filters live in template
        coordinates (the padded box warped to template x template), so they still apply, and
        the next search is centred and scaled on the better-localised box. RuntimeError
        before :meth:`init`."""
        if self._box is None:
            raise RuntimeError("DCFTracker.relocate before init(frame, box)")
        b = validate_box(box)
        self._box = np.concatenate([b[:2], np.maximum(b[2:], self.config.min_size_px)])

    def _scale_features(self, frame: np.ndarray, box: np.ndarray) -> np.ndarray:
        """(d, n_scales) FFT along the scale axis of the resampled target patches."""
        m = self.config.scale_model
        cols = []
        for f in self._scale_factors:
            size = box[2:] * f
            sx, sy = m / max(size[0], 1.0), m / max(size[1], 1.0)
            mat = np.array([[sx, 0.0, m / 2.0 - sx * box[0]], [0.0, sy, m / 2.0 - sy * box[1]]])
            p = cv2.warpAffine(frame, mat, (m, m), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            p = p.astype(np.float32) * (1.0 / 255.0)
            r, g, b = p[..., 0], p[..., 1], p[..., 2]
            v = np.stack([0.299 * r + 0.587 * g + 0.114 * b, r - g, 0.5 * (r + g) - b]).reshape(-1)
            cols.append(v - v.mean())
        x = np.stack(cols, axis=1) * self._scale_window[None]
        return np.fft.fft(x, axis=1)

    def _psr(self, resp: np.ndarray, py: int, px: int) -> float:
        hw = self.config.sidelobe_halfwidth
        mask = np.ones_like(resp, dtype=bool)
        n = resp.shape[0]
        ys = np.arange(py - hw, py + hw + 1) % n
        xs = np.arange(px - hw, px + hw + 1) % n
        mask[np.ix_(ys, xs)] = False
        side = resp[mask]
        return float((resp[py, px] - side.mean()) / (side.std() + 1e-6))

    def update(self, frame: np.ndarray) -> tuple[np.ndarray, float]:
        """Track one frame; returns (box (4,) px, confidence in [0, 1]). RuntimeError before init."""
        if self._box is None:
            raise RuntimeError("DCFTracker.update before init(frame, box)")
        validate_image(frame, "frame")
        cfg = self.config
        n = cfg.template
        denom = (self._b + cfg.lam)[None]
        z = self._features(self._patch(frame, self._box[:2], self._box[2:]))
        resp = np.fft.fftshift(np.fft.ifft2(np.sum(self._a * z, axis=0) / denom[0]).real)
        py, px = (int(v) for v in np.unravel_index(int(np.argmax(resp)), resp.shape))
        dy, dx = self._subpixel(resp, py, px)
        region = self._box[2:] * (1.0 + cfg.padding)
        shift = np.array([(px + dx - n // 2) * region[0] / n, (py + dy - n // 2) * region[1] / n])
        new = np.concatenate([self._box[:2] + shift, self._box[2:]])
        zs = self._scale_features(frame, new)
        sresp = np.fft.ifft(np.sum(self._sa * zs, axis=0) / (self._sb + cfg.lam)).real
        ks = int(np.argmax(np.fft.fftshift(sresp)))
        # peak ks of the centred response: the object is scale_step ** (ks - centre) times larger
        factor = float(np.clip(self._scale_factors[ks], 1.0 / cfg.max_scale_change, cfg.max_scale_change))
        new[2:] = np.maximum(new[2:] * factor, cfg.min_size_px)
        h_img, w_img = frame.shape[:2]
        new[0] = float(np.clip(new[0], 0.0, w_img - 1.0))  # keep the centre on the image, never
        new[1] = float(np.clip(new[1], 0.0, h_img - 1.0))  # shrink the box at the border
        self._box = new
        psr = self._psr(resp, py, px)
        c_psr = float(np.clip((psr - cfg.psr_low) / (cfg.psr_high - cfg.psr_low), 0.0, 1.0))
        sim = self.appearance(frame, new.copy()) if self.appearance is not None else None
        conf = with_appearance(c_psr, sim, cfg.sim_low, cfg.sim_high)
        self.last_psr, self.last_similarity, self.last_confidence = psr, sim, conf
        if conf >= cfg.update_min and cfg.lr > 0:
            f = self._features(self._patch(frame, new[:2], new[2:]))
            self._a = (1 - cfg.lr) * self._a + cfg.lr * self._g[None] * np.conj(f)
            self._b = (1 - cfg.lr) * self._b + cfg.lr * np.sum((f * np.conj(f)).real, axis=0)
            fs = self._scale_features(frame, new)
            sl = cfg.scale_lr
            self._sa = (1 - sl) * self._sa + sl * self._gs[None] * np.conj(fs)
            self._sb = (1 - sl) * self._sb + sl * np.sum((fs * np.conj(fs)).real, axis=0)
        return new.copy(), conf

    @staticmethod
    def _subpixel(resp: np.ndarray, py: int, px: int) -> tuple[float, float]:
        n = resp.shape[0]

        def par(l: float, c: float, r: float) -> float:
            d = l - 2 * c + r
            return 0.0 if abs(d) < 1e-12 else float(np.clip(0.5 * (l - r) / d, -0.5, 0.5))

        dy = par(resp[(py - 1) % n, px], resp[py, px], resp[(py + 1) % n, px])
        dx = par(resp[py, (px - 1) % n], resp[py, px], resp[py, (px + 1) % n])
        return dy, dx
