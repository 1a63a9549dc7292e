"""Video sources with real sockets, real files and real threads."""

from __future__ import annotations

import socket
import threading
import time

import av
import numpy as np
import pytest

from service.video.decoder import DecodedFrame
from service.video.encoder import packetize
from service.video.sources import FileSource, SimCameraSource, UdpH264Source
from service.video.testing import encode_clip, psnr, test_pattern


class Collector:
    """on_frame callback that lets a test wait for n frames."""

    def __init__(self) -> None:
        self.frames: list[DecodedFrame] = []
        self._cv = threading.Condition()

    def __call__(self, f: DecodedFrame) -> None:
        with self._cv:
            self.frames.append(f)
            self._cv.notify_all()

    def wait(self, n: int, timeout: float = 10.0) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: len(self.frames) >= n, timeout)


@pytest.fixture()
def small_mp4(tmp_path):
    """A 24-frame 160x120 H.264 MP4 written with PyAV; returns (path, frames)."""
    path = tmp_path / "clip.mp4"
    frames = [test_pattern(160, 120, k) for k in range(24)]
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=24)
        s.width, s.height, s.pix_fmt = 160, 120, "yuv420p"
        s.options = {"preset": "ultrafast", "crf": "18"}
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    return path, frames


def test_file_source_at_rate_and_fast(small_mp4):
    path, frames = small_mp4
    src = FileSource(path, fps=0)  # as fast as the callback allows
    assert src.info.width == 160 and src.info.height == 120 and src.info.fps == 0
    assert src.file_fps == pytest.approx(24) and FileSource(path).info.fps == pytest.approx(24)
    col = Collector()
    src.start(col)
    assert src.done.wait(10)
    src.stop()
    assert len(col.frames) == 24
    assert min(psnr(f.rgb, frames[i]) for i, f in enumerate(col.frames)) > 30
    assert [f.seq for f in col.frames] == list(range(1, 25))

    src = FileSource(path, fps=120.0, loop=True, output_size=(80, 60))
    col = Collector()
    t0 = time.monotonic()
    src.start(col)
    assert col.wait(30, timeout=10)  # more than one pass: it looped
    dt = time.monotonic() - t0
    src.stop()
    assert col.frames[0].rgb.shape == (60, 80, 3)
    assert dt > 29 / 120 * 0.8  # paced (sanity: not faster than asked)
    with pytest.raises(ValueError, match="path"):
        FileSource(path.with_name("missing.mp4"))


def test_sim_camera_source():
    k = [0]

    def render() -> np.ndarray:
        k[0] += 1
        return test_pattern(64, 48, k[0])

    src = SimCameraSource(render, fps=100)
    col = Collector()
    src.start(col)
    assert col.wait(5, timeout=5)
    src.stop()
    assert src.info.width == 64 and src.info.height == 48
    f = col.frames[0]
    assert f.rgb.shape == (48, 64, 3) and f.t_decoded >= f.t_arrival


def test_udp_h264_source_loopback():
    clip = encode_clip(320, 240, n=20, gop=10)
    src = UdpH264Source("127.0.0.1", 0)
    col = Collector()
    src.start(col)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for au in clip.aus:
            for d in packetize(au):
                tx.sendto(d, ("127.0.0.1", src.port))
            time.sleep(0.005)
        assert col.wait(20, timeout=10)
    finally:
        tx.close()
        src.stop()
    assert src.datagrams == sum(len(packetize(a)) for a in clip.aus)
    assert min(psnr(f.rgb, clip.frames[i]) for i, f in enumerate(col.frames)) > 30
    lat = np.array([f.latency for f in col.frames]) * 1e3
    print(f"\nUDP loopback 320x240: recv->RGB median {np.median(lat):.2f} ms p95 {np.percentile(lat, 95):.2f} ms")
    assert not src.decoder.running


def test_udp_h264_source_raw_chunks():
    src = UdpH264Source("127.0.0.1", 0)
    got: list[bytes] = []
    ev = threading.Event()
    src.start(on_chunk=lambda d, t: (got.append(d), ev.set()))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        tx.sendto(b"\x00\x00\x00\x01\x09\xf0", ("127.0.0.1", src.port))
        assert ev.wait(5)
    src.stop()
    src.stop()
    assert got == [b"\x00\x00\x00\x01\x09\xf0"]
    idle = UdpH264Source("127.0.0.1", 0)
    try:
        with pytest.raises(ValueError, match="exactly one"):
            idle.start()
    finally:
        idle.stop()   # its socket is bound in the constructor
