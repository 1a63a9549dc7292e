"""Zenoh session set-up shared by the service, the workers and the clients.

Config is layered: an optional Zenoh JSON5 file, then explicit endpoints, then `KEY:VALUE`
overrides (the zenoh-python examples' `--cfg`). Multicast scouting is off unless asked for, so
tests and deployments connect only through configured endpoints.

Topology: the service's session is a Zenoh *router*; workers and clients are *clients* of it
(or of another router it is connected to). Two zenoh *peers* that do not listen cannot reach
each other through a third peer, so worker-to-worker results (detections -> tracking) need
the router.
"""
from __future__ import annotations

import json
import socket
import time
from dataclasses import dataclass, field
from typing import Optional

import zenoh


@dataclass(frozen=True)
class BusConfig:
    """How to open a Zenoh session.

    mode: "peer" or "client". listen/connect: endpoint strings such as "tcp/127.0.0.1:7447".
    config_file: a Zenoh JSON5 file applied first. overrides: ("key/path", "json5 value") pairs.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Optional[str] = None
    multicast_scouting: bool = False
    overrides: tuple[tuple[str, str], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"bus mode must be peer, client or router, got {self.mode!r}")
        for ep in self.listen + self.connect:
            if "/" not in ep:
                raise ValueError(f"endpoint must look like 'tcp/HOST:PORT', got {ep!r}")

    def to_zenoh(self) -> zenoh.Config:
        """The Zenoh config: the file, then mode and scouting, then endpoints, then overrides.
        Explicit ``listen`` endpoints replace the file's; without them a client listens on
        nothing (a worker handed the service's router file must not try to open the router's
        port), and a peer or router keeps the file's (none without a file)."""
        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.listen or not self.config_file or self.mode == "client":
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        for key, value in self.overrides:
            conf.insert_json5(key, value)
        return conf

    def to_args(self) -> list[str]:
        """CLI arguments that reproduce this config in a child process (see `add_bus_args`)."""
        args = ["--bus-mode", self.mode]
        for ep in self.listen:
            args += ["--listen", ep]
        for ep in self.connect:
            args += ["--connect", ep]
        if self.config_file:
            args += ["--zenoh-config", self.config_file]
        for key, value in self.overrides:
            args += ["--cfg", f"{key}:{value}"]
        return args


def file_listen_endpoints(config_file: str, mode: str) -> tuple[str, ...]:
    """The endpoints a Zenoh JSON5 file has a session of ``mode`` listen on (its
    ``listen/endpoints``: a list, or a map from mode to list); () when it names none.

    Raises:
        ValueError: the file cannot be read as a Zenoh config.
    """
    try:
        value = json.loads(zenoh.Config.from_file(config_file).get_json("listen/endpoints"))
    except (zenoh.ZError, ValueError, OSError) as exc:
        raise ValueError(f"cannot read the listen endpoints of zenoh config {config_file!r}: {exc}") from exc
    if isinstance(value, dict):
        value = value.get(mode, [])
    return tuple(str(v) for v in value or ())


def local_endpoints(endpoints: tuple[str, ...]) -> tuple[str, ...]:
    """Endpoints a process on the same host connects to, for endpoints a router listens on: the
    unspecified addresses (0.0.0.0, [::]) become loopback (127.0.0.1, [::1])."""
    out = []
    for ep in endpoints:
        proto, _, rest = ep.partition("/")
        host, sep, port = rest.rpartition(":")
        if host in ("0.0.0.0", ""):
            host = "127.0.0.1"
        elif host in ("[::]", "::"):
            host = "[::1]"
        out.append(f"{proto}/{host}{sep}{port}" if sep else ep)
    return tuple(out)


class BusUnavailable(ConnectionError):
    """No Zenoh router/peer could be reached at the configured endpoints."""


def open_session(config: BusConfig, retry_s: float = 0.0) -> zenoh.Session:
    """Open a Zenoh session (blocks until the runtime is up, ~10-100 ms).

    A client whose router is not up yet retries for `retry_s` seconds, then raises
    BusUnavailable naming the endpoints.
    """
    deadline = time.monotonic() + retry_s
    while True:
        try:
            return zenoh.open(config.to_zenoh())
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                raise BusUnavailable(f"cannot open a zenoh {config.mode} session "
                                     f"(connect {list(config.connect)}, listen {list(config.listen)}): {exc}") from exc
            time.sleep(0.2)


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """An ephemeral TCP port that was free a moment ago (for tests and local set-ups)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def add_bus_args(parser) -> None:  # argparse.ArgumentParser; untyped to keep protocol light
    parser.add_argument("--bus-mode", default="client", choices=["peer", "client", "router"],
                        help="zenoh mode (workers and clients: client of the service's router)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--zenoh-config", default=None, metavar="FILE")
    parser.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                        help="keep trying to reach the router for this long (s)")
    parser.add_argument("--cfg", action="append", default=[], metavar="KEY:VALUE",
                        help="zenoh config override, e.g. --cfg 'transport/shared_memory/enabled:false'")


def bus_from_args(args) -> BusConfig:
    overrides: list[tuple[str, str]] = []
    for item in args.cfg:
        key, sep, value = item.partition(":")
        if not sep:
            raise ValueError(f"--cfg takes KEY:VALUE, got {item!r}")
        overrides.append((key, value))
    return BusConfig(mode=args.bus_mode, listen=tuple(args.listen), connect=tuple(args.connect),
                     config_file=args.zenoh_config, overrides=tuple(overrides))


