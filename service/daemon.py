"""`oavat-serve`: the ground-station daemon.

    oavat-serve [--config oavat.toml] [--source sim|tello|udp|file] [--set SECTION.FIELD=VALUE ...]

Config is layered: defaults <- TOML file <- OAVAT_* environment <- --set / flags
(see deploy/oavat.example.toml). Runs on uvloop until SIGINT/SIGTERM, then stops in stages.
"""
from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
from dataclasses import dataclass
from typing import Any, Callable, Optional

from algorithms.control.follow import FollowController
from algorithms.planning.follower import PathFollower
from protocol.bus import BusConfig
from service.app import GroundStation
from service.config import ServiceConfig, load_config
from service.supervisor import Supervisor, worker_command
from service.vehicle import RecordingVehicle, TelloVehicle

log = logging.getLogger(__name__)


@dataclass
class Assembly:
    """A station and the start/stop of its video source."""

    station: GroundStation
    start_source: Callable[[], None]
    stop_source: Callable[[], None]
    sim_drone: Any = None


def worker_commands(cfg: ServiceConfig, segmenter: str) -> dict[str, list[str]]:
    """argv of each enabled worker, connected to the service's own endpoints."""
    bus_args = BusConfig(mode="client", connect=cfg.worker_endpoints(), config_file=cfg.zenoh_config).to_args()
    w = cfg.workers
    descriptor = ["--descriptor", w.descriptor] + (["--descriptor-weights", w.descriptor_weights]
                                                   if w.descriptor_weights else [])
    tracker = [] if w.tracker == "dcf" else ["--tracker", w.tracker, "--ortrack-project", w.ortrack_project,
                                             "--ortrack-model", w.ortrack_model] + (
        ["--ortrack-weights", w.ortrack_weights] if w.ortrack_weights else [])
    extra = {
        # the tracking worker describes the tracker's box with the detection worker's descriptor
        "detection": ["--segmenter", segmenter] + (["--segmenter-weights", w.segmenter_weights]
                                                   if w.segmenter_weights else []) + descriptor,
        "tracking": descriptor + tracker + ([] if w.peek else ["--no-peek"]),
        "planner": (["--checkpoint", w.planner_checkpoint] if w.planner_checkpoint else [])
        + (["--ddim-steps", str(w.planner_ddim_steps)] if w.planner_ddim_steps else []),
    }
    return {name: worker_command(f"workers.{name}", cfg.vehicle, bus_args, extra[name])
            for name in cfg.workers.enabled}


def _video_pipeline(cfg: ServiceConfig, station_ref: list):
    """A UDP H.264 (own decoder thread) or file source delivering into the station."""
    from service.video.sources import FileSource, UdpH264Source

    def deliver(frame) -> None:
        station_ref[0].submit_frame(frame.rgb, frame.t_arrival)

    if cfg.source.kind == "file":
        src = FileSource(cfg.source.path, fps=cfg.source.fps, loop=True)
    else:
        src = UdpH264Source(cfg.source.host, cfg.source.port)
    return (lambda: src.start(deliver)), src.stop


def assemble(cfg: ServiceConfig, supervise: bool = True) -> Assembly:
    """Build the station for `cfg` (does not start anything)."""
    segmenter = cfg.workers.segmenter
    if segmenter == "auto":
        segmenter = "sim" if cfg.source.kind == "sim" else "ssd"
    supervisor = Supervisor(cfg.workers, worker_commands(cfg, segmenter)) if supervise and cfg.workers.enabled else None
    controller, follower = FollowController(), PathFollower()
    station_ref: list = [None]
    sim_drone = None
    if cfg.source.kind == "sim":
        from sim import TrackingWorld, WorldConfig
        from service.sim_drone import SimDrone

        world = TrackingWorld(WorldConfig(map_name=cfg.source.sim_map, seed=cfg.source.sim_seed,
                                          image_width=cfg.source.sim_width, image_height=cfg.source.sim_height,
                                          dt=1.0 / cfg.source.fps, max_steps=10 ** 9))
        sim_drone = SimDrone(world, cfg.rc, keep_frames_every=max(1, int(cfg.source.fps)))
        vehicle = sim_drone
        start = lambda: sim_drone.start(station_ref[0].submit_frame)  # noqa: E731
        stop = sim_drone.stop
    elif cfg.source.kind == "tello":
        from service.video.sources import TelloSource

        src = TelloSource(cfg.source.host, drone_port=cfg.source.tello_command_port,
                          local_control_port=cfg.source.tello_local_port, state_port=cfg.source.tello_state_port,
                          video_port=cfg.source.port, video_host=cfg.source.video_bind)
        vehicle = TelloVehicle(cfg.rc, src, motion_telemetry=cfg.source.tello_motion_telemetry)
        start = lambda: src.start(lambda f: station_ref[0].submit_frame(f.rgb, f.t_arrival))  # noqa: E731
        stop = src.stop
    else:
        vehicle = RecordingVehicle(cfg.rc)
        start, stop = _video_pipeline(cfg, station_ref)
    station = GroundStation(cfg, vehicle, controller, follower, supervisor)
    station_ref[0] = station
    return Assembly(station, start, stop, sim_drone)


async def serve(cfg: ServiceConfig, seconds: Optional[float] = None) -> int:
    """Run the station until a signal (or ``seconds``). Exit code: 0 stopped, 1 the bus or the
    video source could not start (a port in use, an address this host lacks: logged as one line)."""
    from protocol.bus import BusUnavailable

    try:
        asm = assemble(cfg)
    except OSError as exc:   # e.g. a UDP source bound to an address this host does not have
        hint = " (for udp, source.host is the local address to bind, e.g. 0.0.0.0)" if cfg.source.kind == "udp" else ""
        log.error("cannot set up the source %s (%s): %s%s", cfg.source.kind, cfg.source.host, exc, hint)
        return 1
    st = asm.station
    try:
        await st.start()
    except (BusUnavailable, OSError) as exc:
        log.error("cannot start the station's bus (listen %s): %s", ", ".join(cfg.listen_endpoints()), exc)
        await st.stop()
        await asyncio.to_thread(asm.stop_source)
        return 1
    st.install_signal_handlers()
    try:
        await asyncio.to_thread(asm.start_source)
    except Exception as exc:
        log.error("video source failed to start: %s", exc)
        await st.stop()
        return 1
    try:
        if seconds:
            try:
                await asyncio.wait_for(st.wait_stopped(), timeout=seconds)
            except asyncio.TimeoutError:
                pass
        else:
            await st.wait_stopped()
    finally:
        # the station first: it hovers and lands while the source still carries the link (a
        # Tello's source ends the djitellopy session, landing with no hover before it)
        await st.stop()
        await asyncio.to_thread(asm.stop_source)
    return 0


def parse_args(argv: Optional[list[str]]) -> tuple[ServiceConfig, argparse.Namespace]:
    p = argparse.ArgumentParser(prog="oavat-serve", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=os.environ.get("OAVAT_CONFIG"))
    p.add_argument("--vehicle")
    p.add_argument("--source", choices=["sim", "tello", "udp", "file"])
    p.add_argument("--listen", action="append")
    p.add_argument("--connect", action="append")
    p.add_argument("--secret", help="operator secret (prefer $OAVAT_SECRET)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long (tests, demos)")
    p.add_argument("--log-level", default=os.environ.get("OAVAT_LOG_LEVEL", "INFO"))
    args = p.parse_args(argv)
    overrides: dict[str, Any] = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            p.error(f"--set takes SECTION.FIELD=VALUE, got {item!r}")
        overrides[key] = value
    if args.vehicle:
        overrides["vehicle"] = args.vehicle
    if args.source:
        overrides["source.kind"] = args.source
    if args.listen:
        overrides["listen"] = ",".join(args.listen)
    if args.connect:
        overrides["connect"] = ",".join(args.connect)
    if args.secret:
        overrides["operator.secret"] = args.secret
    return load_config(args.config, overrides=overrides), args


def main(argv: Optional[list[str]] = None) -> int:
    try:
        cfg, args = parse_args(argv)
    except (ValueError, FileNotFoundError) as exc:
        print(f"oavat-serve: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        import uvloop
        return uvloop.run(serve(cfg, args.seconds))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
