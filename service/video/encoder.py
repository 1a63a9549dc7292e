"""Low-latency H.264 encoder (libx264 through PyAV) and Tello-style packetizer.

Used by the Tello emulator (`sim.tello`) and by tests that need real encoded
streams. Output is Annex-B: every access unit (AU) is a byte string of
start-code-prefixed NAL units; key frames are IDR and carry SPS + PPS in front
(x264 `repeat-headers`), like the stream of a real Tello.
"""

from __future__ import annotations

import logging
from fractions import Fraction

import av
import numpy as np

log = logging.getLogger(__name__)

#: Payload size of the datagrams a Tello sends on its video port (bytes).
TELLO_MTU = 1460


class H264Encoder:
    """libx264, preset ultrafast, tune zerolatency, constrained baseline, no B-frames.

    Every call to :meth:`encode` returns the access unit of that very frame
    (zerolatency: no look-ahead, no frame threads), so encode latency is one
    frame's compute time (about 2-6 ms at 960x720 on one desktop core).

    Args:
        width, height: frame size in pixels (even numbers; yuv420p).
        fps: nominal frame rate (frames/s); sets the time base and rate control.
        bitrate: target bit rate in bit/s (ABR).
        gop: key-frame interval in frames (an IDR with SPS/PPS every `gop` frames;
            scene-cut IDRs are disabled so the interval is exact).
        threads: x264 threads. With zerolatency these are *sliced* threads, so
            `threads > 1` gives that many slices per frame (like some hardware
            encoders); 1 gives one slice per frame.
        slices: force this many slices per frame (0: x264's choice).
    """

    def __init__(
        self,
        width: int,
        height: int,
        fps: float,
        bitrate: int = 2_000_000,
        gop: int = 30,
        threads: int = 1,
        slices: int = 0,
    ) -> None:
        if width <= 0 or width % 2:
            raise ValueError(f"width must be a positive even number, got {width!r}")
        if height <= 0 or height % 2:
            raise ValueError(f"height must be a positive even number, got {height!r}")
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        if bitrate <= 0:
            raise ValueError(f"bitrate must be > 0, got {bitrate!r}")
        if gop < 1:
            raise ValueError(f"gop must be >= 1, got {gop!r}")
        self.width, self.height, self.fps = width, height, fps
        self.bitrate, self.gop = bitrate, gop
        ctx = av.CodecContext.create("libx264", "w")
        ctx.width = width
        ctx.height = height
        ctx.pix_fmt = "yuv420p"
        rate = Fraction(fps).limit_denominator(1001)
        ctx.framerate = rate
        ctx.time_base = 1 / rate
        ctx.bit_rate = bitrate
        ctx.gop_size = gop
        ctx.max_b_frames = 0
        ctx.thread_count = threads
        params = f"repeat-headers=1:scenecut=0:keyint={gop}:min-keyint={gop}:bframes=0"
        if slices:
            params += f":slices={slices}"
        ctx.options = {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "profile": "baseline",
            "x264-params": params,
        }
        ctx.open()
        self._ctx = ctx
        self._pts = 0

    def encode(self, rgb: np.ndarray, keyframe: bool = False) -> list[bytes]:
        """Encode one frame; blocks for the compute time (a few ms).

        Args:
            rgb: (height, width, 3) uint8 RGB image.
            keyframe: force an IDR (with SPS/PPS) for this frame.

        Returns:
            The Annex-B access units produced (exactly one with zerolatency).
        """
        if rgb.shape != (self.height, self.width, 3) or rgb.dtype != np.uint8:
            raise ValueError(
                f"rgb must be ({self.height}, {self.width}, 3) uint8, "
                f"got {rgb.shape} {rgb.dtype}"
            )
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts = self._pts
        self._pts += 1
        if keyframe:
            frame.pict_type = av.video.frame.PictureType.I
        return [bytes(p) for p in self._ctx.encode(frame)]

    def flush(self) -> list[bytes]:
        """Drain the encoder (end of stream); the encoder cannot be used afterwards."""
        return [bytes(p) for p in self._ctx.encode(None)]


def packetize(au: bytes, mtu: int = TELLO_MTU) -> list[bytes]:
    """Split one access unit into datagram payloads the way a Tello does.

    A Tello sends each frame as `mtu`-byte datagrams followed by a shorter last
    one; receivers (DJI's own sample code, our `H264Decoder(mtu=...)`) take a
    short datagram as "end of frame". An AU whose length is an exact multiple of
    `mtu` would end on a full datagram, so it gets one more datagram holding a
    single zero byte (H.264 `trailing_zero_8bits`, ignored by every decoder).
    (Splitting the last full datagram instead would make its first half look like
    the end of the frame and cut the picture.)

    Args:
        au: Annex-B access unit (bytes).
        mtu: datagram payload size (bytes, >= 2).

    Returns:
        Payloads in order; every one but the last has length `mtu`, the last is shorter.
    """
    if mtu < 2:
        raise ValueError(f"mtu must be >= 2, got {mtu!r}")
    if not au:
        return []
    parts = [au[i : i + mtu] for i in range(0, len(au), mtu)]
    if len(parts[-1]) == mtu:
        parts.append(b"\x00")
    return parts
