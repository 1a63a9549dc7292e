"""Default camera of the Tello emulator: a cheap procedural view that follows the pose.

A 360-degree panorama (coloured vertical bands, a horizon, numbered markers)
is precomputed; a frame is a crop of it: yaw pans, height tilts. A red box
(the "target") stands at a world position and is drawn with a pinhole
projection, so forward/lateral motion changes its size and place too.
Rendering costs a crop copy (~1-2 ms at 960x720).
"""

from __future__ import annotations

import math

import numpy as np

from sim.tello.drone import DroneState


class PanoramaCamera:
    """`camera(state) -> (height, width, 3) uint8 RGB`.

    Args:
        width, height: image size (px).
        hfov_deg: horizontal field of view (Tello: ~82.6 deg).
        target: world (x, y, z) of the target box centre (m); size 0.5 x 0.5 x 1.7 m.
        px_per_m: vertical image shift per metre of height.
    """

    def __init__(
        self,
        width: int = 960,
        height: int = 720,
        hfov_deg: float = 82.6,
        target: tuple[float, float, float] | None = (3.0, 0.0, 0.85),
        px_per_m: float = 120.0,
    ) -> None:
        if width <= 0 or height <= 0:
            raise ValueError(f"width/height must be > 0, got {width!r}x{height!r}")
        self.width, self.height = width, height
        self.f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)  # focal length, px
        self.pano_w = int(round(width * 360.0 / hfov_deg))
        self.px_per_m = px_per_m
        self.margin = int(px_per_m * 5)
        self.target = target
        self.pano = self._make_panorama()
        self._row0 = np.arange(height)
        self._cols = np.arange(width)

    def _make_panorama(self) -> np.ndarray:
        w, h = self.pano_w, self.height + 2 * self.margin
        az = np.arange(w) / w  # 0..1 around
        hue = np.stack(
            [np.sin(2 * np.pi * (az + k / 3)) * 0.5 + 0.5 for k in range(3)], axis=-1
        )  # (w, 3) smooth colour wheel
        bands = ((np.arange(w) // max(8, w // 48)) % 2)[:, None] * 0.25 + 0.6
        sky = (hue * 0.35 + 0.55) * 255
        ground = (hue * bands * 0.5 + 0.1) * 255
        pano = np.empty((h, w, 3), np.uint8)
        horizon = h // 2
        pano[:horizon] = sky[None].astype(np.uint8)
        pano[horizon:] = ground[None].astype(np.uint8)
        rows = np.arange(h - horizon)[:, None]
        pano[horizon:] = (pano[horizon:] * (0.6 + 0.4 * (rows / max(1, h - horizon)))[..., None]).astype(np.uint8)
        # markers every 30 degrees: dark squares of growing height (tell headings apart)
        for k in range(12):
            c = int(k * w / 12)
            size = 12 + 4 * k
            pano[horizon - size - 20 : horizon - 20, max(0, c - 10) : c + 10] = (20, 20, 20)
        return pano

    def __call__(self, state: DroneState) -> np.ndarray:
        w, h = self.width, self.height
        # yaw (CCW) pans left: the view centre column moves to lower azimuth
        centre = int(round((-state.yaw / (2 * np.pi)) * self.pano_w)) % self.pano_w
        cols = (self._cols + centre - w // 2) % self.pano_w
        # higher drone -> horizon lower in the image
        top = int(np.clip(self.margin - state.z * self.px_per_m + self.px_per_m, 0, 2 * self.margin))
        img = self.pano[top : top + h][:, cols]
        if self.target is not None:
            self._draw_target(img, state, top)
        return img

    def _draw_target(self, img: np.ndarray, s: DroneState, top: int) -> None:
        tx, ty, tz = self.target  # type: ignore[misc]
        dx, dy = tx - s.x, ty - s.y
        c, si = math.cos(s.yaw), math.sin(s.yaw)
        fwd, left = dx * c + dy * si, -dx * si + dy * c
        if fwd < 0.3:
            return
        u = self.width / 2 - self.f * left / fwd
        v_horizon = self.height / 2 + (self.margin - top)  # image row of the horizon
        v = v_horizon + self.f * (s.z - tz) / fwd
        half_w, half_h = self.f * 0.25 / fwd, self.f * 0.85 / fwd
        x0, x1 = int(max(0, u - half_w)), int(min(self.width, u + half_w))
        y0, y1 = int(max(0, v - half_h)), int(min(self.height, v + half_h))
        if x0 < x1 and y0 < y1:
            img[y0:y1, x0:x1] = (220, 30, 30)
