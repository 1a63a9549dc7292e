"""`oavat bench decode-latency`: how long a frame waits in the H.264 decoder, by framing.

    oavat bench decode-latency --json
    oavat bench decode-latency --width 960 --height 720 --frames 60

A libx264 clip (``service.video.testing.encode_clip``) is cut into Tello-style datagrams and fed
to :class:`service.video.decoder.H264Decoder` at the clip's frame rate, one access unit per frame
period; the latency of a frame is the time from feeding its access unit's last datagram to the
decoded RGB frame, which is what the hot loop waits for. Rows, side by side in one process:

- ``mtu``: our framing, a datagram shorter than the Tello's MTU ends the access unit (the default);
- ``idle_flush_5ms``: an access unit ends after 5 ms without data;
- ``next_header``: an access unit ends only with the next one's header (a frame late);
- ``ffmpeg_parser``: FFmpeg's own parser (``CodecContext.parse``), which holds a frame too.

``--json`` prints one object on the last line: ``{"rows": {name: {"median_ms", "p95_ms", "frames"}},
"width", "height", "frames", "fps"}``. Blocking, real time: about ``rows x frames / fps`` seconds.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any, Optional, Sequence

import numpy as np

ROWS: dict[str, dict[str, Any]] = {
    "mtu": {"mtu": "tello"},
    "idle_flush_5ms": {"mtu": None, "idle_flush_s": 0.005},
    "next_header": {"mtu": None},
    "ffmpeg_parser": {"framing": "parser"},
}


def paced_latency_ms(aus: Sequence[Sequence[bytes]], fps: float, **decoder_kw) -> np.ndarray:
    """Feed the datagrams of each access unit at ``fps``; (N,) latency per decoded frame, ms."""
    from service.video.decoder import DecodedFrame, H264Decoder

    frames: list[DecodedFrame] = []
    dec = H264Decoder(frames.append, **decoder_kw).start()
    sent: dict[int, float] = {}
    try:
        for i, datagrams in enumerate(aus):
            for d in datagrams:
                dec.feed(d)
            sent[i + 1] = time.monotonic()   # decoder seq numbers count access units from 1
            time.sleep(1.0 / fps)
    finally:
        dec.stop()
    return np.array([f.t_decoded - sent[f.seq] for f in frames if f.seq in sent]) * 1e3


def run(width: int = 320, height: int = 240, frames: int = 20, fps: float = 30.0, gop: int = 10,
        progress=None) -> dict[str, Any]:
    """Measure every row on one encoded clip (see module doc); ``progress(str)`` per row."""
    from service.video.encoder import TELLO_MTU, packetize
    from service.video.testing import encode_clip

    clip = encode_clip(width, height, n=frames, fps=fps, gop=gop)
    aus = [packetize(au) for au in clip.aus[:frames]]
    rows: dict[str, dict[str, Any]] = {}
    for name, kw in ROWS.items():
        kw = {k: (TELLO_MTU if v == "tello" else v) for k, v in kw.items()}
        lat = paced_latency_ms(aus, fps, **kw)
        rows[name] = {"median_ms": float(np.median(lat)) if lat.size else None,
                      "p95_ms": float(np.percentile(lat, 95)) if lat.size else None, "frames": int(lat.size)}
        if progress is not None:
            r = rows[name]
            progress(f"  {name:15s} median {r['median_ms']:7.2f} ms  p95 {r['p95_ms']:7.2f} ms  n={r['frames']}")
    return {"rows": rows, "width": width, "height": height, "frames": frames, "fps": fps}


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="oavat bench decode-latency", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--frames", type=int, default=20, help="access units fed per row (default 20)")
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    a = p.parse_args(argv)
    if a.width < 16 or a.height < 16 or a.width % 2 or a.height % 2:
        p.error(f"--width and --height must be even and >= 16, got {a.width}x{a.height}")
    if a.frames < 2 or not a.fps > 0:
        p.error(f"--frames must be >= 2 and --fps > 0, got {a.frames} and {a.fps}")
    say = (lambda s: print(s, file=sys.stderr)) if a.json else print
    say(f"H.264 decode latency, {a.width}x{a.height}, {a.frames} frames at {a.fps:g} FPS per row")
    res = run(a.width, a.height, a.frames, a.fps, progress=say)
    if a.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
