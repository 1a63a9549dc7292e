"""`oavat demo`: the embedded default — the simulator as a virtual drone, the full service with
its worker processes, one target among look-alike distractors.

    oavat demo [--seconds 30] [--map complex_room] [--fps 15] [--out runs/demo] [--json]

Prints a summary (frames, command rate, tracking phase fractions, latency percentiles, the
simulator's reward) and writes an annotated image strip and a top-down trajectory plot.
`--json` prints the summary as one JSON object on the last line.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import secrets
import sys
import time
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from protocol.bus import BusConfig, free_tcp_port
from service.app import percentile
from service.config import load_config
from service.daemon import assemble
from service.operator_client import request
from service.sim_drone import reference_cutout

log = logging.getLogger(__name__)


def _annotate(frames: list[tuple[np.ndarray, Optional[tuple], str]], path: Path, columns: int = 8) -> None:
    """A strip of frames (upscaled x2) with the tracked box and phase drawn on each."""
    tiles = []
    for rgb, box, phase in frames:
        img = cv2.resize(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
        if box is not None:
            cx, cy, w, h = (2 * v for v in box)
            colour = (0, 220, 0) if phase == "track" else (0, 200, 255)
            cv2.rectangle(img, (int(cx - w / 2), int(cy - h / 2)), (int(cx + w / 2), int(cy + h / 2)), colour, 2)
        cv2.putText(img, phase, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(img)
    if not tiles:
        return
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)]
    cv2.imwrite(str(path), np.vstack(rows))


def _plot_trajectories(trace, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d, t = np.asarray(trace.drone), np.asarray(trace.target)
    if len(d) == 0:
        return
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(t[:, 0], t[:, 1], "-", color="tab:red", label="target")
    ax.plot(d[:, 0], d[:, 1], "-", color="tab:blue", label="drone")
    hidden = ~np.asarray(trace.visible)
    if hidden.any():
        ax.scatter(t[hidden, 0], t[hidden, 1], s=6, color="black", label="target not visible")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


async def run_demo(seconds: float, map_name: str, fps: float, out: Path, seed: int) -> dict:
    port = free_tcp_port()
    secret = secrets.token_hex(16)
    cfg = load_config(env={}, overrides={
        "listen": f"tcp/127.0.0.1:{port}", "source.kind": "sim", "source.sim_map": map_name,
        "source.sim_seed": seed, "source.fps": fps, "operator.secret": secret, "auto_arm": True,
    })
    asm = assemble(cfg)
    st, drone = asm.station, asm.sim_drone
    phases_at_frame: list[tuple[int, Optional[tuple], str]] = []
    st.on_command = lambda msg, action: phases_at_frame.append(
        (drone.steps, st.merger.track.box if st.merger.track else None,
         st.merger.track.phase if st.merger.track else "none"))
    await st.start()
    st.install_signal_handlers()
    bus = BusConfig(mode="client", connect=cfg.worker_endpoints())
    ref = reference_cutout(drone.world)
    t_start = time.monotonic()
    # wait for the detection worker, then hand it the reference through the operator interface
    reply = None
    while time.monotonic() - t_start < 60:
        if st.supervisor and st.supervisor.workers["detection"].state == "running":
            reply = await asyncio.to_thread(request, bus, cfg.vehicle, "set_target", secret, ref, 30.0)
            break
        await asyncio.sleep(0.2)
    if reply is None or not reply.ok:
        await st.stop()
        raise RuntimeError(f"setting the target failed: {reply.message if reply else 'detection worker never came up'}")
    log.info("target set: %s", reply.message)
    await asyncio.to_thread(asm.start_source)
    t0 = time.monotonic()
    try:
        await asyncio.wait_for(st.wait_stopped(), timeout=seconds)
    except asyncio.TimeoutError:
        pass
    elapsed = time.monotonic() - t0
    await asyncio.to_thread(asm.stop_source)
    summary_phase = dict(st.phase_counts)
    lat = list(st.latencies_ms)
    n_cmd = sum(summary_phase.values())
    trace = drone.trace
    await st.stop()

    out.mkdir(parents=True, exist_ok=True)
    by_step = {}
    for step, box, phase in phases_at_frame:
        by_step[step] = (box, phase)
    keep = max(1, int(fps))
    strip = []
    for i, frame in enumerate(trace.frames):
        box, phase = by_step.get((i + 1) * keep, (None, "none"))
        strip.append((frame, box, phase))
    _annotate(strip[:32], out / "strip.png")
    _plot_trajectories(trace, out / "trajectory.png", f"oavat demo on {map_name} ({elapsed:.0f} s)")
    return {
        "frames": st.frames,
        "commands": st.commands,
        "commands_per_s": st.commands / elapsed if elapsed > 0 else 0.0,
        "track_fraction": summary_phase.get("track", 0) / n_cmd if n_cmd else 0.0,
        "phase_fractions": {k: v / n_cmd for k, v in sorted(summary_phase.items())} if n_cmd else {},
        "command_sources": dict(sorted(st.commands_by_source.items())),
        "p50_ms": percentile(lat, 50), "p90_ms": percentile(lat, 90), "p99_ms": percentile(lat, 99),
        "sim_steps": drone.steps,
        "sim_visible_fraction": float(np.mean(trace.visible)) if trace.visible else 0.0,
        "sim_reward_per_step": float(np.mean(trace.rewards)) if trace.rewards else 0.0,
        "collisions": trace.collisions,
        "worker_restarts": {n: w.restarts for n, w in st.supervisor.workers.items()} if st.supervisor else {},
        "map": map_name, "seconds": elapsed,
        "outputs": [str(out / "strip.png"), str(out / "trajectory.png")],
    }


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="oavat demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--map", default="complex_room")
    p.add_argument("--fps", type=float, default=15.0, help="simulated camera rate (real time)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/demo"))
    p.add_argument("--json", action="store_true")
    p.add_argument("--log-level", default="WARNING")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    import uvloop
    try:
        summary = uvloop.run(run_demo(args.seconds, args.map, args.fps, args.out, args.seed))
    except RuntimeError as exc:
        print(f"oavat demo: {exc}", file=sys.stderr)
        return 1
    print(f"oavat demo on {summary['map']}: {summary['frames']} frames, "
          f"{summary['commands_per_s']:.1f} commands/s, tracked {summary['track_fraction']:.0%} of frames, "
          f"latency p50 {summary['p50_ms']:.2f} ms / p99 {summary['p99_ms']:.2f} ms, "
          f"target visible {summary['sim_visible_fraction']:.0%} of sim steps")
    print(f"phases: {summary['phase_fractions']}  commands: {summary['command_sources']}")
    print(f"wrote {', '.join(summary['outputs'])}")
    if args.json:
        print(json.dumps(summary))
    return 0
