"""Helpers for tests and benchmarks of the video path: real test clips, PSNR, free ports.

No mocks: clips are encoded with the real `H264Encoder`.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

import numpy as np

from service.video.encoder import H264Encoder


def test_pattern(width: int, height: int, k: int) -> np.ndarray:
    """Frame `k` of a smooth moving pattern with a moving box: (height, width, 3) uint8 RGB."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    r = 128 + 100 * np.sin((xx + 4 * k) / 23.0)
    g = 128 + 100 * np.cos((yy - 3 * k) / 17.0)
    b = 128 + 60 * np.sin((xx + yy + 5 * k) / 31.0)
    img = np.stack([r, g, b], axis=-1).astype(np.uint8)
    x0 = (8 * k) % max(1, width - width // 5)
    img[height // 3 : height // 3 + height // 5, x0 : x0 + width // 5] = (230, 40, 40)
    return img


test_pattern.__test__ = False  # type: ignore[attr-defined]  # not a pytest test


@dataclass(frozen=True)
class Clip:
    """An encoded clip: `frames[i]` was encoded into `aus[i]` (Annex-B access units)."""

    frames: list[np.ndarray]
    aus: list[bytes]
    gop: int


def encode_clip(width: int = 320, height: int = 240, n: int = 60, fps: float = 30.0, gop: int = 15,
                bitrate: int = 1_500_000, slices: int = 0) -> Clip:
    """Encode `n` frames of `test_pattern` (blocks ~1 ms per frame at 320x240)."""
    enc = H264Encoder(width, height, fps, bitrate=bitrate, gop=gop, slices=slices)
    frames = [test_pattern(width, height, k) for k in range(n)]
    aus = []
    for f in frames:
        out = enc.encode(f)
        assert len(out) == 1, "zerolatency must give one AU per frame"
        aus.append(out[0])
    return Clip(frames, aus, gop)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio of two uint8 images, dB."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 99.0 if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago (for APIs that need a number up front)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]
