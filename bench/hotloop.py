"""`oavat bench hotloop`: latency of the service's hot loop, frame arrival -> command sent.

    oavat bench hotloop --fps 35 --seconds 20 [--stall-seconds 1.5] [--json]

Feeds 960x720 H.264 (libx264 zerolatency, Tello-style 1460-byte datagrams) over loopback UDP
at `--fps` into the real service (UDP source, decoder thread, Zenoh fan-out, command merge)
with a real tracking worker process, fed at 10 Hz by a colour-threshold detector with the real
CPU descriptor (standing in for the detection worker), so the worker really tracks. Four runs, side by side on the same stream:

1. async: the service as deployed; latency = last datagram of a frame -> its command sent;
2. stall: the same, with the tracking worker frozen (SIGSTOP) for `--stall-seconds` mid-run;
3. sync: the paper's shape, one loop that receives, decodes, tracks (correlation filter +
   Kalman + PID) and commands, frame by frame (the cheapest synchronous loop: tracker only);
4. sync+plan: the same loop also running the diffusion planner in line every 10 frames, as a
   synchronous design does while the target is lost.

Prints a table and, last, one JSON object: p50_ms, p99_ms, commands_per_frame, stall_p99_ms,
stall_commands_per_frame, sync_p50_ms, sync_p99_ms, sync_ratio_p99 (sync / async),
sync_recovery_p99_ms, sync_recovery_ratio_p99, ...
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
from typing import Optional

import cv2
import numpy as np

from protocol import CandidateMsg, Detections, FrameDecoder, Keys, PrototypeUpdate, encode
from protocol.bus import BusConfig, free_tcp_port, open_session
from service.app import percentile
from service.config import load_config
from service.daemon import assemble
from service.video.encoder import H264Encoder, packetize
from service.video.testing import test_pattern

log = logging.getLogger(__name__)
W, H = 960, 720


def encode_loop(fps: float, gop: int, n: int) -> list[list[bytes]]:
    """`n` frames (a multiple of `gop`, so the loop restarts on an IDR) as datagram lists."""
    enc = H264Encoder(W, H, fps, bitrate=3_000_000, gop=gop)
    out = []
    for k in range(n):
        (au,) = enc.encode(test_pattern(W, H, k))
        out.append(packetize(au))
    return out


def red_box(rgb: np.ndarray) -> Optional[tuple[float, float, float, float]]:
    """The test pattern's red box: largest blob of its colour, [cx, cy, w, h] px, or None."""
    mask = ((rgb[:, :, 0] > 190) & (rgb[:, :, 1] < 80) & (rgb[:, :, 2] < 60)).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask)
    if n < 2:
        return None
    j = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h, area = stats[j]
    if area < 20:
        return None
    return (float(x + w / 2), float(y + h / 2), float(w), float(h))


class Sender(threading.Thread):
    """Sends the datagrams of each frame at a fixed rate (monotonic schedule, no catch-up bursts)."""

    def __init__(self, frames: list[list[bytes]], port: int, fps: float, seconds: float) -> None:
        super().__init__(name="hotloop-sender", daemon=True)
        self.frames, self.port, self.fps, self.seconds = frames, port, fps, seconds
        self.sent = 0
        self.stop_event = threading.Event()

    def run(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        period = 1.0 / self.fps
        t0 = time.monotonic()
        n = int(self.fps * self.seconds)
        for i in range(n):
            if self.stop_event.is_set():
                break
            delay = t0 + i * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            for dgram in self.frames[i % len(self.frames)]:
                sock.sendto(dgram, ("127.0.0.1", self.port))
            self.sent += 1
        sock.close()


def detector_thread(bus: BusConfig, keys: Keys, stop: threading.Event, rate_hz: float = 10.0) -> threading.Thread:
    """Stands in for the detection worker at its pace (`rate_hz`): the red box by colour, described
    by the real CPU descriptor; the first box becomes the target's prototype (republished each
    second, as the detection worker does), so the tracking worker really tracks."""
    from algorithms.perception.descriptor import HSVStripeDescriptor
    from algorithms.types import Candidate

    def run() -> None:
        session = open_session(bus)
        latest: list = [None]
        dec = FrameDecoder()
        desc = HSVStripeDescriptor()
        session.declare_subscriber(keys.frame, lambda s: latest.__setitem__(0, s.payload.to_bytes()))
        seq, proto, last_proto = 0, None, -1e9
        while not stop.wait(1.0 / rate_hz):
            got = dec.decode(latest[0]) if latest[0] is not None else None
            if got is None:
                continue
            header, pixels = got
            box = red_box(pixels)
            feats = desc.describe(pixels, [Candidate(np.asarray(box))]) if box else np.zeros((0, desc.dim), np.float32)
            if box and proto is None:
                proto = feats[0].astype("<f4")
            if proto is not None and time.monotonic() - last_proto > 1.0:
                last_proto = time.monotonic()
                session.put(keys.prototype, encode(PrototypeUpdate(version=1, dims=desc.dim, vector=proto.tobytes(),
                                                                   source="current", descriptor=desc.name)))
            cands = [CandidateMsg(box=box, similarity=float(feats[0] @ proto))] if box else []
            seq += 1
            session.put(keys.detections, encode(Detections(
                frame_width=header.width, frame_height=header.height, candidates=cands,
                best=0 if cands else None, features=np.ascontiguousarray(feats, "<f4").tobytes(),
                feature_dims=desc.dim, seq=seq, frame_seq=header.frame_seq)))
        session.close()
    t = threading.Thread(target=run, name="hotloop-detector", daemon=True)
    t.start()
    return t


async def run_service(frames: list[list[bytes]], fps: float, seconds: float,
                      stall: Optional[tuple[float, float]]) -> dict:
    """One run of the real service; `stall` = (start offset, duration) s to SIGSTOP the tracker."""
    udp_port = free_tcp_port()
    cfg = load_config(env={}, overrides={
        "listen": f"tcp/127.0.0.1:{free_tcp_port()}", "source.kind": "udp", "source.host": "127.0.0.1",
        "source.port": udp_port, "auto_arm": True, "workers.enabled": "tracking"})
    asm = assemble(cfg)
    st = asm.station
    await st.start()
    stop = threading.Event()
    det = None
    try:
        w = st.supervisor.workers["tracking"]
        deadline = time.monotonic() + 60
        while w.state != "running":
            if time.monotonic() > deadline:
                raise RuntimeError("tracking worker did not come up")
            await asyncio.sleep(0.1)
        det = detector_thread(BusConfig(mode="client", connect=cfg.listen), st.keys, stop)
        await asyncio.to_thread(asm.start_source)
        sender = Sender(frames, udp_port, fps, seconds)
        t_start = time.monotonic()
        sender.start()
        window = None
        if stall is not None:
            await asyncio.sleep(stall[0])
            pid = w.proc.pid
            os.kill(pid, signal.SIGSTOP)
            t_stop = time.monotonic()
            await asyncio.sleep(stall[1])
            os.kill(pid, signal.SIGCONT)
            window = (t_stop, time.monotonic())
        while sender.is_alive():
            await asyncio.sleep(0.1)
        await asyncio.sleep(0.3)
        elapsed = time.monotonic() - t_start
        lat = list(st.latencies_ms)
        # frame-driven commands only (the watchdog's own ticks have no arrival stamp)
        result = {"frames_sent": sender.sent, "frames": st.frames, "commands": len(lat),
                  "p50_ms": percentile(lat, 50), "p90_ms": percentile(lat, 90), "p99_ms": percentile(lat, 99),
                  "max_ms": max(lat) if lat else 0.0, "seconds": elapsed,
                  "sources": dict(st.commands_by_source), "phases": dict(st.phase_counts)}
        if window is not None:
            result["stall_window_s"] = window[1] - window[0]
        return result
    finally:
        stop.set()
        await asyncio.to_thread(asm.stop_source)
        await st.stop()
        if det is not None:
            det.join(timeout=2)


def run_sync(frames: list[list[bytes]], fps: float, seconds: float, planner=None, replan_every: int = 10) -> dict:
    """The paper's shape: receive, decode, track, command, all in one loop. With `planner`, the
    loop also plans in line every `replan_every` frames, as a synchronous design does while the
    target is lost (our real diffusion planner, shipped checkpoint)."""
    import av

    from algorithms.control.follow import FollowController
    from algorithms.tracking.stage import TrackingStage
    from service.config import RcConfig
    from service.rc import to_rc
    from service.video.encoder import TELLO_MTU

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    port = sock.getsockname()[1]
    ctx = av.CodecContext.create("h264", "r")
    ctx.flags |= av.codec.context.Flags.low_delay
    stage, ctrl, rc_cfg = TrackingStage(), FollowController(), RcConfig()
    sender = Sender(frames, port, fps, seconds)
    sender.start()
    lat, buf, tracking, errors = [], [], False, 0
    t_prev = None
    while sender.is_alive() or buf:
        try:
            data, _ = sock.recvfrom(65536)
        except socket.timeout:
            if not sender.is_alive():
                break
            continue
        t_arr = time.monotonic()
        buf.append(data)
        if len(data) >= TELLO_MTU:
            continue  # a short datagram ends the frame (Tello convention)
        au, buf = b"".join(buf), []
        try:
            decoded = ctx.decode(av.Packet(au))
        except av.error.InvalidDataError:
            errors += 1
            continue
        for frame in decoded:
            rgb = frame.to_ndarray(format="rgb24")
            small = cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA)
            dt = 0.0 if t_prev is None else t_arr - t_prev
            t_prev = t_arr
            if not tracking:
                box = red_box(small)
                if box is not None:
                    stage.acquire(small, np.asarray(box))
                    tracking = True
                kbox = stage.kalman.box
            else:
                kbox = stage.track(small, dt).filtered_box
            action = ctrl.act(kbox, (320, 240), max(dt, 1e-3))
            if planner is not None and len(lat) % replan_every == 0:
                planner.plan(cv2.resize(small, (160, 120), interpolation=cv2.INTER_AREA),
                             np.array([0.6, 0.5, 0.1, 0.3]), seed=len(lat))
            to_rc(action, rc_cfg)
            lat.append((time.monotonic() - t_arr) * 1e3)
    sock.close()
    if errors:
        log.warning("sync baseline: %d access units failed to decode", errors)
    return {"frames_sent": sender.sent, "commands": len(lat), "decode_errors": errors, "p50_ms": percentile(lat, 50),
            "p90_ms": percentile(lat, 90), "p99_ms": percentile(lat, 99), "max_ms": max(lat) if lat else 0.0}


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="oavat bench hotloop", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fps", type=float, default=35.0)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--stall-seconds", type=float, default=1.5)
    p.add_argument("--json", action="store_true")
    p.add_argument("--log-level", default="WARNING")
    args = p.parse_args(argv)
    if args.stall_seconds < 1.0:
        p.error("--stall-seconds must be >= 1 (the issue's stalled-worker definition)")
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    gop = int(round(args.fps))
    print(f"encoding {4 * gop} frames of {W}x{H} H.264 ...", flush=True)
    frames = encode_loop(args.fps, gop, 4 * gop)
    import uvloop

    print(f"[1/4] async service, {args.seconds:.0f} s at {args.fps:.0f} FPS ...", flush=True)
    a = uvloop.run(run_service(frames, args.fps, args.seconds, None))
    stall_total = max(args.stall_seconds + 3.0, min(args.seconds, 8.0))
    print(f"[2/4] async service with the tracking worker frozen for {args.stall_seconds:.1f} s ...", flush=True)
    s = uvloop.run(run_service(frames, args.fps, stall_total, (1.5, args.stall_seconds)))
    print("[3/4] synchronous baseline (decode + track + command in one loop) ...", flush=True)
    b = run_sync(frames, args.fps, args.seconds)
    print("[4/4] synchronous baseline planning in line every 10 frames (recovery) ...", flush=True)
    from workers.planner import load_planner
    r = run_sync(frames, args.fps, min(args.seconds, 10.0), planner=load_planner(""))
    out = {
        "fps": args.fps, "seconds": args.seconds, "width": W, "height": H,
        "p50_ms": a["p50_ms"], "p90_ms": a["p90_ms"], "p99_ms": a["p99_ms"], "max_ms": a["max_ms"],
        "commands_per_frame": a["commands"] / a["frames_sent"] if a["frames_sent"] else 0.0,
        "frames_decoded_per_sent": a["frames"] / a["frames_sent"] if a["frames_sent"] else 0.0,
        "stall_p50_ms": s["p50_ms"], "stall_p99_ms": s["p99_ms"], "stall_max_ms": s["max_ms"],
        "stall_commands_per_frame": s["commands"] / s["frames_sent"] if s["frames_sent"] else 0.0,
        "stall_seconds": s.get("stall_window_s", 0.0), "stall_sources": s["sources"],
        "sync_p50_ms": b["p50_ms"], "sync_p99_ms": b["p99_ms"], "sync_max_ms": b["max_ms"],
        "sync_commands_per_frame": b["commands"] / b["frames_sent"] if b["frames_sent"] else 0.0,
        "sync_ratio_p99": b["p99_ms"] / a["p99_ms"] if a["p99_ms"] else 0.0,
        "sync_recovery_p50_ms": r["p50_ms"], "sync_recovery_p99_ms": r["p99_ms"],
        "sync_recovery_ratio_p99": r["p99_ms"] / a["p99_ms"] if a["p99_ms"] else 0.0,
        "phases": a["phases"], "cpu_count": os.cpu_count(),
    }
    print(f"{'run':<10}{'p50 ms':>9}{'p99 ms':>9}{'max ms':>9}{'cmd/frame':>11}")
    rows = (("async", a, out["commands_per_frame"]), ("stall", s, out["stall_commands_per_frame"]),
            ("sync", b, out["sync_commands_per_frame"]),
            ("sync+plan", r, r["commands"] / r["frames_sent"] if r["frames_sent"] else 0.0))
    for name, row, cpf in rows:
        print(f"{name:<10}{row['p50_ms']:>9.2f}{row['p99_ms']:>9.2f}{row['max_ms']:>9.2f}{cpf:>11.3f}")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
