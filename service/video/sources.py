"""Video sources behind one interface: `start(on_frame)`, `stop()`, `info`.

Every source runs its own named thread(s) and calls `on_frame(DecodedFrame)`
from there; the callback must not block (hand the frame to a queue or
`loop.call_soon_threadsafe`). Threads, not asyncio: the receive/decode path
then keeps its latency when the service's event loop is busy.

* `UdpH264Source`: raw H.264 over UDP (Tello port 11111). A receiver thread
  (blocking `recvfrom`) feeds an `H264Decoder`, or hands raw chunks to
  `on_chunk`.
* `FileSource`: a video file (anything FFmpeg reads) at its rate, a given
  rate, or as fast as the callback allows; optionally looping.
* `SimCameraSource`: calls `render_fn()` (the simulator's virtual camera) at a
  fixed rate.
* `TelloSource`: djitellopy `Tello` for commands and state, and our own video
  path (`UdpH264Source` + `H264Decoder`, see below) instead of djitellopy's
  `BackgroundFrameRead`.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import av
import numpy as np

from service.video.decoder import DecodedFrame, H264Decoder
from service.video.encoder import TELLO_MTU

log = logging.getLogger(__name__)

OnFrame = Callable[[DecodedFrame], None]
OnChunk = Callable[[bytes, float], None]


@dataclass(frozen=True, slots=True)
class SourceInfo:
    """What a source delivers. width/height in pixels (0: known after the first
    frame), fps: nominal frames/s (0: unpaced/unknown)."""

    kind: str
    name: str
    width: int = 0
    height: int = 0
    fps: float = 0.0


class VideoSource(ABC):
    """A source of RGB frames (H x W x 3 uint8) delivered from a background thread."""

    @abstractmethod
    def start(self, on_frame: OnFrame) -> None:
        """Begin delivering frames to `on_frame` (called from the source's thread)."""

    @abstractmethod
    def stop(self) -> None:
        """Stop and join the threads; blocks up to a few seconds. Idempotent."""

    @property
    @abstractmethod
    def info(self) -> SourceInfo: ...

    def __enter__(self) -> VideoSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class UdpH264Source(VideoSource):
    """Raw H.264 (Annex-B) datagrams on a UDP port, decoded by `H264Decoder`.

    Args:
        host: local address to bind ("0.0.0.0" for a Tello, "127.0.0.1" in tests).
        port: local port (Tello: 11111; 0: an ephemeral port, see `.port`).
        mtu: datagrams shorter than this end a frame (Tello convention; None: off).
        output_size: (width, height) of delivered frames; None: stream size.
        rcvbuf: SO_RCVBUF bytes (big, so a key frame burst is not dropped).
    """

    def __init__(
        self,
        host: str = "0.0.0.0",
        port: int = 11111,
        *,
        mtu: int | None = TELLO_MTU,
        output_size: tuple[int, int] | None = None,
        rcvbuf: int = 4 << 20,
    ) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port!r}")
        self.host, self.mtu, self.output_size = host, mtu, output_size
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        except OSError:
            log.debug("SO_RCVBUF %d refused", rcvbuf)
        self._sock.bind((host, port))
        self._sock.settimeout(0.25)
        self.port: int = self._sock.getsockname()[1]
        self.decoder: H264Decoder | None = None
        self.datagrams = 0
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()

    @property
    def info(self) -> SourceInfo:
        return SourceInfo("udp-h264", f"udp://{self.host}:{self.port}")

    def start(self, on_frame: OnFrame | None = None, *, on_chunk: OnChunk | None = None) -> None:
        """Start receiving. Give `on_frame` (decoded frames) or `on_chunk(datagram, t_arrival)`."""
        if (on_frame is None) == (on_chunk is None):
            raise ValueError("give exactly one of on_frame and on_chunk")
        if self._thread is not None:
            raise RuntimeError("UdpH264Source already started")
        if on_frame is not None:
            self.decoder = H264Decoder(
                on_frame, mtu=self.mtu, output_size=self.output_size, name=f"h264-decoder-{self.port}"
            ).start()
            dec = self.decoder
            on_chunk = lambda data, t: dec.feed(data, t)  # noqa: E731
        self._thread = threading.Thread(
            target=self._recv_loop, args=(on_chunk,), name=f"udp-h264-{self.port}", daemon=True
        )
        self._thread.start()

    def _recv_loop(self, on_chunk: OnChunk) -> None:
        buf = bytearray(65536)
        view = memoryview(buf)
        while not self._stopping.is_set():
            try:
                n, _ = self._sock.recvfrom_into(buf)
            except TimeoutError:
                continue
            except OSError as e:
                if not self._stopping.is_set():
                    log.error("video socket error: %s", e)
                break
            t = time.monotonic()
            if self._stopping.is_set():
                break
            if n == 0:  # empty datagram: carries nothing (and would read as "end of frame")
                continue
            self.datagrams += 1
            on_chunk(bytes(view[:n]), t)

    def stop(self) -> None:
        if self._stopping.is_set():
            return
        self._stopping.set()
        if self._thread is not None:
            try:  # wake recvfrom at once (else it notices within its 0.25 s timeout)
                wake = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
                self._sock.sendto(b"", (wake, self.port))
            except OSError:
                pass
            self._thread.join(2.0)
        self._sock.close()
        if self.decoder is not None:
            self.decoder.stop()


class FileSource(VideoSource):
    """Frames of a video file, decoded with PyAV in a thread.

    Args:
        path: file path.
        fps: None: the file's own rate; > 0: this rate; 0: as fast as `on_frame` returns.
        loop: start again at the end (otherwise the thread ends; see `done`).
        output_size: (width, height) to scale to; None: file size.
    """

    def __init__(
        self,
        path: str | Path,
        fps: float | None = None,
        loop: bool = False,
        output_size: tuple[int, int] | None = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"path: no such file {str(self.path)!r}")
        if fps is not None and fps < 0:
            raise ValueError(f"fps must be None or >= 0, got {fps!r}")
        with av.open(str(self.path)) as c:
            st = c.streams.video[0]
            rate = float(st.average_rate or st.guessed_rate or 30)
            self._size = output_size or (st.codec_context.width, st.codec_context.height)
        self.file_fps = rate  # the file's own frame rate
        self.fps = rate if fps is None else fps  # the delivery rate (0: unpaced)
        self.loop, self.output_size = loop, output_size
        self.done = threading.Event()  # set when the file ended (loop=False) or on error
        self.frames = 0
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def info(self) -> SourceInfo:
        return SourceInfo("file", str(self.path), self._size[0], self._size[1], self.fps)

    def start(self, on_frame: OnFrame) -> None:
        if self._thread is not None:
            raise RuntimeError("FileSource already started")
        self._thread = threading.Thread(target=self._run, args=(on_frame,), name="file-source", daemon=True)
        self._thread.start()

    def _run(self, on_frame: OnFrame) -> None:
        period = 1.0 / self.fps if self.fps > 0 else 0.0
        next_t = time.monotonic()
        seq = 0
        try:
            while not self._stopping.is_set():
                with av.open(str(self.path)) as c:
                    stream = c.streams.video[0]
                    stream.thread_type = "AUTO"
                    for f in c.decode(stream):
                        if self._stopping.is_set():
                            return
                        if period:
                            delay = next_t - time.monotonic()
                            if delay > 0 and self._stopping.wait(delay):
                                return
                            next_t = max(next_t + period, time.monotonic() - period)
                        t = time.monotonic()
                        if self.output_size:
                            rgb = f.to_ndarray(format="rgb24", width=self.output_size[0], height=self.output_size[1])
                        else:
                            rgb = f.to_ndarray(format="rgb24")
                        seq += 1
                        self.frames += 1
                        on_frame(DecodedFrame(rgb, seq, t, time.monotonic(), bool(f.key_frame)))
                if not self.loop:
                    return
        except Exception:
            log.exception("FileSource %s failed", self.path)
        finally:
            self.done.set()

    def stop(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(5.0)


class SimCameraSource(VideoSource):
    """Calls `render_fn()` -> (H, W, 3) uint8 RGB at `fps` (deadline pacing; a late
    render skips ahead instead of bursting). t_arrival = time before the render."""

    def __init__(self, render_fn: Callable[[], np.ndarray], fps: float = 30.0, name: str = "sim-camera") -> None:
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        self.render_fn, self.fps, self.name = render_fn, fps, name
        self.frames = 0
        self._shape: tuple[int, ...] = (0, 0)
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def info(self) -> SourceInfo:
        return SourceInfo("sim", self.name, self._shape[1] if len(self._shape) > 1 else 0, self._shape[0], self.fps)

    def start(self, on_frame: OnFrame) -> None:
        if self._thread is not None:
            raise RuntimeError("SimCameraSource already started")
        self._thread = threading.Thread(target=self._run, args=(on_frame,), name=self.name, daemon=True)
        self._thread.start()

    def _run(self, on_frame: OnFrame) -> None:
        period = 1.0 / self.fps
        next_t = time.monotonic()
        seq = 0
        while not self._stopping.is_set():
            t = time.monotonic()
            try:
                rgb = self.render_fn()
            except Exception:
                log.exception("render_fn failed; camera stopped")
                return
            if not (isinstance(rgb, np.ndarray) and rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8):
                log.error("render_fn must return (H, W, 3) uint8, got %r", getattr(rgb, "shape", type(rgb)))
                return
            self._shape = rgb.shape
            seq += 1
            self.frames += 1
            on_frame(DecodedFrame(rgb, seq, t, time.monotonic()))
            next_t += period
            now = time.monotonic()
            if next_t < now - period:
                next_t = now
            if self._stopping.wait(max(0.0, next_t - now)):
                return

    def stop(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(5.0)


class TelloSource(VideoSource):
    """A Tello (or `sim.tello` emulator): djitellopy for commands/state, our video path.

    djitellopy's own `get_frame_read()` opens the UDP URL with FFmpeg's demuxer
    and parser (probing, a one-frame parser hold, a deque of frames). Instead
    `start()` binds the video port with `UdpH264Source` and decodes with
    `H264Decoder(mtu=1460)`: a frame is out ~1 ms after its last datagram.

    djitellopy keeps process-wide state: the first `Tello()` binds
    0.0.0.0:`Tello.CONTROL_UDP_PORT` (its *local* command port) and starts
    daemon receiver threads on that port and `Tello.STATE_UDP_PORT`; later
    instances reuse them and the ports cannot change. It sends commands to
    (host, CONTROL_UDP_PORT) and accepts replies/state only from `host`. To
    talk to an emulator on the same machine, `drone_port` (where commands go)
    differs from `local_control_port` (what djitellopy binds); this sets
    `tello.address` after construction.

    Args:
        host: drone address (Tello AP: 192.168.10.1).
        drone_port: the drone's command port (8889 on a Tello).
        local_control_port, state_port: djitellopy's local ports (class attributes,
            used by the first Tello() of the process only).
        video_port: local port the drone streams to (11111 on a Tello).
        video_host: local address to bind the video port.
        output_size: (width, height) of delivered frames; None: 960x720.
    """

    def __init__(
        self,
        host: str = "192.168.10.1",
        *,
        drone_port: int = 8889,
        local_control_port: int = 8889,
        state_port: int = 8890,
        video_port: int = 11111,
        video_host: str = "0.0.0.0",
        output_size: tuple[int, int] | None = None,
    ) -> None:
        self.host, self.drone_port = host, drone_port
        self.local_control_port, self.state_port = local_control_port, state_port
        self.video_port, self.video_host, self.output_size = video_port, video_host, output_size
        self.tello: Any = None
        self.video: UdpH264Source | None = None

    @property
    def info(self) -> SourceInfo:
        return SourceInfo("tello", f"tello://{self.host}:{self.drone_port}", 960, 720, 30.0)

    def connect(self, wait_for_state: bool = True) -> Any:
        """Create the djitellopy client, enter SDK mode (blocks up to ~7 s per try); returns it."""
        import djitellopy.tello as dt
        from djitellopy import Tello

        if dt.threads_initialized:  # ports fixed by the first Tello() of this process
            bound = dt.client_socket.getsockname()[1]
            if (bound, Tello.STATE_UDP_PORT) != (self.local_control_port, self.state_port):
                log.warning("djitellopy already uses control port %d / state port %d; asked for %d / %d",
                            bound, Tello.STATE_UDP_PORT, self.local_control_port, self.state_port)
        Tello.CONTROL_UDP_PORT = self.local_control_port
        Tello.STATE_UDP_PORT = self.state_port
        self.tello = Tello(host=self.host, vs_udp=self.video_port)
        self.tello.address = (self.host, self.drone_port)
        self.tello.connect(wait_for_state=wait_for_state)
        return self.tello

    def start(self, on_frame: OnFrame) -> None:
        """Bind the video port, then `streamon` (connects first if needed)."""
        if self.tello is None:
            self.connect()
        self.video = UdpH264Source(self.video_host, self.video_port, mtu=TELLO_MTU, output_size=self.output_size)
        self.video.start(on_frame)
        self.tello.streamon()

    def stop(self) -> None:
        """Land if djitellopy counts the drone flying (blocks: up to 3 x 7 s of retries), streamoff
        (djitellopy's `end()`), close the video path. A landing that fails is logged (`end()`
        would swallow it) and not tried again here: the Tello lands by itself 15 s after its
        last command."""
        if self.tello is not None:
            if getattr(self.tello, "is_flying", False):
                try:
                    self.tello.land()
                except Exception as e:
                    log.error("landing on shutdown failed (%s): the drone may still be flying", e)
                    self.tello.is_flying = False   # end() would only try again, silently
            try:
                self.tello.end()
            except Exception as e:  # a drone that went away must not block shutdown
                log.warning("tello end() failed: %s", e)
            # djitellopy's __del__ calls end() again whenever the object is collected: make it a
            # no-op (else up to 3 x 7 s of retries), and point it at no host, or it deletes the
            # shared per-host entry of a newer Tello for the same host (KeyError there).
            self.tello.is_flying = self.tello.stream_on = False
            self.tello.address = (f"<closed {id(self.tello)}>", self.drone_port)
            self.tello = None
        if self.video is not None:
            self.video.stop()
            self.video = None
