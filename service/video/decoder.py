"""Low-latency H.264 decoder thread: byte chunks in, RGB frames out.

Pipeline (all in one named thread, fed by a bounded queue, aiortc style)::

    feed(chunk) -> queue -> AnnexBFramer (NALs -> access units) -> libavcodec h264 -> RGB -> on_frame

Why not `CodecContext.parse()`: FFmpeg's H.264 parser only knows a frame has
ended when the next one starts, so every frame waits one frame interval
(+33 ms at 30 FPS; measured in tests/integration/video). Here the end of an
access unit is known from the stream itself:

* `mtu`: a chunk shorter than `mtu` ends the AU (what a Tello does: 1460-byte
  datagrams and a shorter last one; `encoder.packetize` does the same);
* `feed(..., end_of_au=True)`: the caller knows (files, tests);
* `idle_flush_s`: no chunk for that long ends the AU (for senders with
  neither; risky on a jittery link: a late tail becomes a decode error);
* otherwise the first NAL of the next AU (SPS/PPS/AUD/SEI, or a slice with
  first_mb_in_slice == 0), i.e. the same one-frame hold as the parser.

libavcodec runs with LOW_DELAY, one thread, and FLAG2_CHUNKS: a frame comes
out as soon as its last macroblock row is decoded, even if an AU was closed
early (a sender that ends every slice with a short datagram), and a picture
whose data is short (truncated or lost slice) never comes out at all.
(`err_detect=explode` is *not* used: measured with FFmpeg 8, explode plus
slices split over packets gives garbage frames without any error.)

Errors are counted, logged at most once per `log_every_s`, and make the
decoder flush libavcodec and drop everything until the next key frame (IDR,
or SPS + intra slices), so no smeared frame reaches the tracker:

* a picture still incomplete when the next one starts (truncated AU, lost
  middle or last datagram: FLAG2_CHUNKS counts the macroblocks);
* bytes without a start code after an end mark (first datagram of a NAL lost);
* a slice starting at MB > 0 with no picture open (lost first slice);
* a frame_num gap (a whole frame lost; FFmpeg would conceal it silently);
* libavcodec errors, or a frame flagged corrupt that was fed in one packet
  (FFmpeg flags multi-packet pictures corrupt spuriously);
* input queue overflow.

Detection is heuristic: damage that still decodes to a full picture (a few
flipped bits in residual data) can get through. The decoder also waits for
a key frame at start.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import av
import numpy as np

from service.video.h264 import AccessUnit, AnnexBFramer

log = logging.getLogger(__name__)

_F = av.codec.context.Flags
_F2 = av.codec.context.Flags2
_STOP = object()  # sentinel


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """One decoded picture.

    rgb: (H, W, 3) uint8 RGB. seq: access-unit number in the stream (counts
    every AU seen, so a gap means frames were dropped; in decode order, which is
    display order except for B-frame streams). t_arrival: monotonic
    time (s) the last chunk of this AU was fed. t_decoded: monotonic time (s)
    the RGB image was ready. key: the frame is a key frame.
    """

    rgb: np.ndarray
    seq: int
    t_arrival: float
    t_decoded: float
    key: bool = False

    @property
    def latency(self) -> float:
        """t_decoded - t_arrival, seconds."""
        return self.t_decoded - self.t_arrival


@dataclass(slots=True)
class DecoderStats:
    """Counters, updated by the decoder thread (read them any time)."""

    chunks: int = 0  # chunks taken from the queue
    bytes: int = 0
    access_units: int = 0
    frames: int = 0  # frames delivered
    errors: int = 0  # error events (each one starts a wait for a key frame)
    dropped: int = 0  # access units not delivered (errors, waiting for a key frame)
    chunks_dropped: int = 0  # chunks refused because the input queue was full
    frames_dropped: int = 0  # output queue full: oldest frame discarded


class _RateLimitedLog:
    """Log one warning per `every_s` seconds, with the count of the suppressed ones."""

    def __init__(self, every_s: float) -> None:
        self.every_s = every_s
        self._last = -1e18
        self._suppressed = 0

    def warn(self, msg: str, *args: object) -> None:
        now = time.monotonic()
        if now - self._last >= self.every_s:
            if self._suppressed:
                log.warning(msg + " (+%d similar suppressed)", *args, self._suppressed)
            else:
                log.warning(msg, *args)
            self._last, self._suppressed = now, 0
        else:
            self._suppressed += 1


class H264Decoder:
    """H.264 Annex-B decoder running in its own thread.

    Args:
        on_frame: called in the decoder thread with each `DecodedFrame`; must not
            block. If None, frames go to an output queue read with `get()`
            (latest wins: the oldest frame is dropped when it is full).
        mtu: chunks shorter than this end an access unit (Tello: 1460).
        idle_flush_s: end the pending access unit after this long without input.
        output_size: (width, height) to scale to in the YUV->RGB conversion
            (one swscale pass, cheaper than a later resize); None keeps the size.
        queue_size: input queue bound in chunks (full: chunk refused, counted, resync).
        out_queue_size: output queue bound in frames when `on_frame` is None.
        framing: "au" (ours, above) or "parser" (FFmpeg's parser; measurement baseline only).
        name: thread name.
        log_every_s: at most one error line per this many seconds.
        summary_every_s: period of the INFO summary line (rate, latency, counters).
    """

    def __init__(
        self,
        on_frame: Callable[[DecodedFrame], None] | None = None,
        *,
        mtu: int | None = None,
        idle_flush_s: float | None = None,
        output_size: tuple[int, int] | None = None,
        queue_size: int = 512,
        out_queue_size: int = 4,
        framing: Literal["au", "parser"] = "au",
        name: str = "h264-decoder",
        log_every_s: float = 2.0,
        summary_every_s: float = 10.0,
    ) -> None:
        if mtu is not None and mtu < 2:
            raise ValueError(f"mtu must be >= 2 or None, got {mtu!r}")
        if idle_flush_s is not None and idle_flush_s <= 0:
            raise ValueError(f"idle_flush_s must be > 0 or None, got {idle_flush_s!r}")
        if framing not in ("au", "parser"):
            raise ValueError(f"framing must be 'au' or 'parser', got {framing!r}")
        if queue_size < 1 or out_queue_size < 1:
            raise ValueError(f"queue sizes must be >= 1, got {queue_size!r}, {out_queue_size!r}")
        self.mtu, self.idle_flush_s, self.output_size = mtu, idle_flush_s, output_size
        self.framing = framing
        self.stats = DecoderStats()
        self._on_frame = on_frame
        self._in: queue.Queue = queue.Queue(queue_size)
        self._out: queue.Queue[DecodedFrame] = queue.Queue(out_queue_size)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._log = _RateLimitedLog(log_every_s)
        self._overflows = 0  # written by the feeding thread only
        self._seen_overflows = 0
        # decoder-thread state
        self._framer = AnnexBFramer()
        self._ctx = self._new_context()
        self._wait_key = True
        self._seq = 0
        self._last_ref_fn: int | None = None
        self._open_pic: int | None = None  # seq of the picture fed last, until its frame is out
        self._pics: dict[int, list] = {}  # seq -> [t_arrival, key, fed in one packet]
        self._reorder = False  # B-frames seen (see _enter_reorder_mode)
        self.summary_every_s = summary_every_s
        self._summary_t = time.monotonic()
        self._summary_lat: list[float] = []

    # -- life cycle ---------------------------------------------------------------------
    def start(self) -> H264Decoder:
        """Start the decoder thread (returns self)."""
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Send the sentinel and join the thread (blocks up to `timeout` s).

        Chunks queued before the sentinel are decoded first."""
        if not self._thread.is_alive():
            return
        while True:
            try:
                self._in.put(_STOP, timeout=0.1)
                break
            except queue.Full:
                if not self._thread.is_alive():
                    return
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.error("decoder thread %s did not stop within %.1f s", self._thread.name, timeout)

    def __enter__(self) -> H264Decoder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    # -- input / output -----------------------------------------------------------------
    def feed(self, chunk: bytes, t_arrival: float | None = None, end_of_au: bool = False) -> bool:
        """Queue a chunk of the byte stream; never blocks.

        Args:
            chunk: any piece of the Annex-B stream (a datagram, a file block).
            t_arrival: monotonic arrival time (s); default now.
            end_of_au: this chunk ends an access unit.

        Returns:
            False if the queue was full and the chunk was dropped (the decoder
            then resynchronises at the next key frame).
        """
        t = time.monotonic() if t_arrival is None else t_arrival
        try:
            self._in.put_nowait((bytes(chunk), t, end_of_au))
            return True
        except queue.Full:
            self._overflows += 1
            return False

    @property
    def backlog(self) -> int:
        """Chunks queued and not yet taken by the decoder thread (approximate; never blocks)."""
        return self._in.qsize()

    def get(self, timeout: float | None = None) -> DecodedFrame | None:
        """Next frame from the output queue (when no `on_frame`); None on timeout."""
        try:
            return self._out.get(timeout=timeout)
        except queue.Empty:
            return None

    # -- decoder thread -----------------------------------------------------------------
    @staticmethod
    def _new_context(low_delay: bool = True) -> av.CodecContext:
        ctx = av.CodecContext.create("h264", "r")
        if low_delay:
            ctx.flags |= _F.low_delay
        ctx.flags2 |= _F2.chunks
        ctx.thread_count = 1
        return ctx

    def _run(self) -> None:
        log.debug("decoder thread started (framing=%s, mtu=%s)", self.framing, self.mtu)
        while True:
            timeout = self.idle_flush_s if self._framer.pending else None
            try:
                item = self._in.get(timeout=timeout)
            except queue.Empty:  # idle gap: the pending AU is complete
                self._handle_aus(self._framer.end(time.monotonic()))
                continue
            if item is _STOP:
                break
            chunk, t, end = item
            try:
                self._process(chunk, t, end)
            except Exception:  # never let the thread die on bad input
                log.exception("unexpected error in the decoder thread; resynchronising")
                self._error("unexpected error")
        if self.framing == "au":
            self._handle_aus(self._framer.end(time.monotonic()))
        log.debug("decoder thread stopped: %s", self.stats)

    def _process(self, chunk: bytes, t: float, end: bool) -> None:
        st = self.stats
        st.chunks += 1
        st.bytes += len(chunk)
        if self._overflows != self._seen_overflows:
            st.chunks_dropped += self._overflows - self._seen_overflows
            self._seen_overflows = self._overflows
            self._error("input queue full, chunks dropped")
        if self.framing == "parser":
            self._process_parser(chunk, t)
            return
        end = end or (self.mtu is not None and len(chunk) < self.mtu)
        aus = self._framer.push(chunk, t, end)
        for e in self._framer.take_errors():
            self._error(e)
        self._handle_aus(aus)

    def _error(self, what: str) -> None:
        self.stats.errors += 1
        self._log.warn("H.264 stream error: %s; dropping frames until the next key frame", what)
        if not self._wait_key:
            self._wait_key = True
        self._ctx.flush_buffers()
        self._open_pic = None
        self._pics.clear()

    def _handle_aus(self, aus: list[AccessUnit]) -> None:
        for e in self._framer.take_errors():
            self._error(e)
        for au in aus:
            self._handle_au(au)

    def _handle_au(self, au: AccessUnit) -> None:
        st = self.stats
        slices = au.slices
        first = slices[0].slice if slices else None
        bad = next((n.error for n in au.nals if n.error), None)
        if bad:
            self._error(f"bad NAL header: {bad}")
            st.dropped += 1
            return
        continuation = first is not None and first.first_mb != 0
        if continuation and self._open_pic is None:
            if not self._wait_key:
                self._error("slice does not start at macroblock 0 (lost packet?)")
            st.dropped += 1
            return
        if continuation:  # rest of a picture whose AU was closed early (e.g. one slice per datagram)
            seq = self._open_pic  # type: ignore[assignment]
            pic = self._pics.get(seq)
            if pic is not None:
                pic[0], pic[2] = au.t_arrival, False
            self._decode(au.data, seq)
            return
        # a new picture
        self._seq += 1
        st.access_units += 1
        if not self._reorder and any(n.slice is not None and n.slice.slice_type % 5 == 1 for n in slices):
            self._enter_reorder_mode()
        if self._open_pic is not None and not self._reorder:  # previous picture's MB count short
            self._error("picture incomplete (lost or truncated slice)")
            st.dropped += 1
        key = au.is_key
        fn = first.frame_num if first is not None else None
        if not key and not self._wait_key and fn is not None and self._last_ref_fn is not None:
            sps = self._framer.sps.get(self._framer.pps.get(first.pps_id, -1))  # type: ignore[union-attr]
            expected = (self._last_ref_fn + 1) % (1 << sps.log2_max_frame_num) if sps else fn
            if fn != expected and not (sps and sps.gaps_allowed):
                self._error(f"frame_num {fn}, expected {expected} (lost frame?)")
        if self._wait_key and not key:
            st.dropped += 1
            return
        if key and self._wait_key:
            self._wait_key = False
            log.debug("key frame at seq %d: decoding", self._seq)
        if slices and slices[0].ref_idc and fn is not None:
            self._last_ref_fn = fn
        self._open_pic = self._seq
        self._pics[self._seq] = [au.t_arrival, key, True]
        if len(self._pics) > 64:  # reorder mode: pictures that never came out
            for old in sorted(self._pics)[:-64]:
                del self._pics[old]
        self._decode(au.data, self._seq)

    def _enter_reorder_mode(self) -> None:
        """B-frames seen: frames now leave the decoder later than their last slice, so
        "incomplete picture" cannot be told apart; reopen libavcodec without LOW_DELAY
        and wait for a key frame (one GOP lost, once)."""
        log.warning("H.264 stream has B-frames: adds reorder delay; incomplete-picture check off")
        self._reorder = True
        self._ctx = self._new_context(low_delay=False)
        self._wait_key = True
        self._open_pic = None
        self._pics.clear()

    def _decode(self, data: bytes, seq: int) -> None:
        pkt = av.Packet(data)
        pkt.pts = seq
        try:
            frames = self._ctx.decode(pkt)
        except av.FFmpegError as e:
            self._error(f"decoder: {e}")
            self.stats.dropped += 1
            return
        for f in frames:
            self._deliver(f)

    def _deliver(self, f: av.VideoFrame) -> None:
        seq = int(f.pts) if f.pts is not None else self._seq
        t_arr, key, one_packet = self._pics.pop(seq, (time.monotonic(), False, False))
        if self._open_pic == seq:
            self._open_pic = None
        # FFmpeg flags frames assembled from several packets as corrupt spuriously; trust the
        # flag only for pictures fed in one packet.
        if f.is_corrupt and one_packet:
            self._error(f"decoder flagged frame {seq} corrupt")
            self.stats.dropped += 1
            return
        if self._wait_key:
            self.stats.dropped += 1
            return
        if self.output_size is not None:
            w, h = self.output_size
            rgb = f.to_ndarray(format="rgb24", width=w, height=h)
        else:
            rgb = f.to_ndarray(format="rgb24")
        self._emit(DecodedFrame(rgb, seq, t_arr, time.monotonic(), key))

    def _emit(self, frame: DecodedFrame) -> None:
        self.stats.frames += 1
        self._summary_lat.append(frame.t_decoded - frame.t_arrival)
        if frame.t_decoded - self._summary_t >= self.summary_every_s:
            lat = sorted(self._summary_lat)
            log.info("%s: %.1f frames/s, latency median %.1f ms max %.1f ms; %s",
                     self._thread.name, len(lat) / (frame.t_decoded - self._summary_t),
                     lat[len(lat) // 2] * 1e3, lat[-1] * 1e3, self.stats)
            self._summary_t, self._summary_lat = frame.t_decoded, []
        if self._on_frame is not None:
            try:
                self._on_frame(frame)
            except Exception:
                log.exception("on_frame callback failed")
            return
        while True:
            try:
                self._out.put_nowait(frame)
                return
            except queue.Full:
                try:
                    self._out.get_nowait()
                    self.stats.frames_dropped += 1
                except queue.Empty:
                    pass

    # -- baseline: FFmpeg's parser ------------------------------------------------------
    _parser_t_prev = 0.0

    def _process_parser(self, chunk: bytes, t: float) -> None:
        """Measurement baseline: `CodecContext.parse` holds each frame until the next starts."""
        try:
            pkts = self._ctx.parse(chunk)
        except av.FFmpegError as e:
            self._error(f"parser: {e}")
            return
        for p in pkts:
            self._seq += 1
            self.stats.access_units += 1
            try:
                frames = self._ctx.decode(p)
            except av.FFmpegError as e:
                self._error(f"decoder: {e}")
                continue
            for f in frames:
                rgb = f.to_ndarray(format="rgb24")
                # the packet's last byte came with the previous chunk (the parser saw the next start)
                self._emit(DecodedFrame(rgb, self._seq, self._parser_t_prev, time.monotonic()))
        self._parser_t_prev = t
