"""Validated configuration of the ground-station service, layered file -> environment -> CLI.

Each component has one frozen dataclass with its defaults next to it; `__post_init__` names the
bad field and value. `load_config(path, env, overrides)` builds the whole `ServiceConfig`.
Environment variables: `OAVAT_<SECTION>__<FIELD>` (e.g. `OAVAT_MERGE__TRACK_TIMEOUT_S=0.3`) and
`OAVAT_<FIELD>` for top-level fields (`OAVAT_VEHICLE`); other `OAVAT_*` names (`OAVAT_CONFIG`,
`OAVAT_LOG_LEVEL`, a script's own) are not options and are left alone.
"""
from __future__ import annotations

import dataclasses
import difflib
import logging
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional

from protocol.keys import validate_vehicle

log = logging.getLogger(__name__)


def _ports(obj: Any, *names: str) -> None:
    """Each field must be a UDP/TCP port, 1..65535."""
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 65535):
            raise ValueError(f"{type(obj).__name__}.{n} must be a port in 1..65535, got {v!r}")


def _positive(obj: Any, *names: str) -> None:
    """Each field must be a finite number > 0 (an infinite timeout would switch a fail-safe off)."""
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v < math.inf):
            raise ValueError(f"{type(obj).__name__}.{n} must be a finite number > 0, got {v!r}")


@dataclass(frozen=True)
class SourceConfig:
    """Where video comes from. kind: "sim" (in-process simulator = virtual drone), "tello",
    "udp" (raw H.264 datagrams on host:port), "file" (a video file)."""

    kind: str = "sim"
    host: str = "192.168.10.1"  # Tello's address (the emulator: 127.0.0.1); "udp": address to bind
    port: int = 11111  # local video port the drone streams to
    path: str = ""
    fps: float = 30.0
    sim_map: str = "complex_room"
    sim_seed: int = 0
    sim_width: int = 160
    sim_height: int = 120
    tello_command_port: int = 8889  # the drone's command port (`oavat sim-tello` uses 8899)
    tello_local_port: int = 8889  # djitellopy's own command socket
    tello_state_port: int = 8890
    # dead-reckon on the Tello's reported velocities (vgx / vgy / vgz) rather than the commands;
    # off: their axes and signs on a real Tello are undocumented (see TelloVehicle.motion)
    tello_motion_telemetry: bool = False
    video_bind: str = "0.0.0.0"  # where to receive the Tello's video

    def __post_init__(self) -> None:
        if self.kind not in ("sim", "tello", "udp", "file"):
            raise ValueError(f"source.kind must be sim, tello, udp or file, got {self.kind!r}")
        _positive(self, "fps", "sim_width", "sim_height")
        _ports(self, "port", "tello_command_port", "tello_local_port", "tello_state_port")
        if self.kind == "file" and not self.path:
            raise ValueError("source.path is required when source.kind is 'file'")
        if self.kind == "file" and not Path(self.path).expanduser().is_file():
            raise FileNotFoundError(f"source.path: no such video file: {self.path}")


@dataclass(frozen=True)
class MergeConfig:
    """Command merge and watchdog (seconds; monotonic clock).

    track_timeout_s: a track state whose frame arrived longer ago than this means hover.
    plan_timeout_s: a planned path older than this is dropped.
    land_after_no_video_s: no decoded frame for this long means land.
    """

    track_timeout_s: float = 0.35
    plan_timeout_s: float = 3.0
    land_after_no_video_s: float = 3.0
    hover_after_no_video_s: float = 0.3
    max_v_forward: float = 1.0
    max_v_lateral: float = 1.0
    max_v_vertical: float = 0.6
    max_yaw_rate: float = 1.5
    slew_v: float = 4.0  # m/s^2
    slew_yaw: float = 8.0  # rad/s^2

    def __post_init__(self) -> None:
        _positive(self, *[f.name for f in dataclasses.fields(self)])
        if not self.hover_after_no_video_s < self.land_after_no_video_s:
            raise ValueError(f"MergeConfig.hover_after_no_video_s ({self.hover_after_no_video_s}) must be < "
                             f"land_after_no_video_s ({self.land_after_no_video_s}): hover first, then land")


@dataclass(frozen=True)
class RcConfig:
    """Mapping of physical commands to Tello `rc` integers in [-100, 100]: the speed at 100."""

    full_scale_v: float = 1.0  # m/s at rc 100 (horizontal)
    full_scale_vz: float = 1.0  # m/s at rc 100 (vertical)
    full_scale_yaw: float = 1.745  # rad/s at rc 100 (100 deg/s)

    def __post_init__(self) -> None:
        _positive(self, "full_scale_v", "full_scale_vz", "full_scale_yaw")


@dataclass(frozen=True)
class WorkersConfig:
    """Worker processes started by the supervisor and how they are watched."""

    enabled: tuple[str, ...] = ("detection", "tracking", "planner")
    frame_width: int = 320  # workers get a downscaled copy no wider than this
    silent_timeout_s: float = 3.0  # no health report for this long: restart
    restart_backoff_s: float = 0.5
    restart_backoff_max_s: float = 10.0
    stop_timeout_s: float = 3.0
    segmenter: str = "auto"  # "auto": sim labels for the sim source, else the CPU default
    segmenter_weights: str = ""  # yoloe: its weights file; ssd: "graph.pb,graph.pbtxt" ("" = the pip package's)
    descriptor: str = "hsv"
    descriptor_weights: str = ""  # dinov3: Meta's checkpoint file
    tracker: str = "dcf"  # the tracker T: "dcf" (CPU correlation filter) | "ortrack" (a user's checkout)
    ortrack_project: str = ""  # tracker "ortrack": the checkout's root
    ortrack_model: str = "deit_tiny_patch16_224"  # ... its experiments/ortrack/<model>.yaml
    ortrack_weights: str = ""  # ... its checkpoint ("" = the checkout's own default place)
    planner_checkpoint: str = ""  # "" = the shipped checkpoint; "straight" = straight-line baseline
    planner_ddim_steps: int = 0  # DDIM steps per plan; 0 = the checkpoint's own (latency ~ steps)
    # while the target is partly hidden, slide sideways (1 m/s) away from the side it walked behind
    # (algorithms/control/peek.py); the slide has no obstacle sensing of its own: false where there
    # is no room beside the line of sight
    peek: bool = True

    def __post_init__(self) -> None:
        for w in self.enabled:
            if w not in ("detection", "tracking", "planner"):
                raise ValueError(f"workers.enabled: unknown worker {w!r}")
        _positive(self, "frame_width", "silent_timeout_s", "restart_backoff_s",
                  "restart_backoff_max_s", "stop_timeout_s")
        if self.restart_backoff_s > self.restart_backoff_max_s:
            raise ValueError(f"workers.restart_backoff_s ({self.restart_backoff_s}) must be <= "
                             f"workers.restart_backoff_max_s ({self.restart_backoff_max_s})")
        if self.segmenter not in ("auto", "sim", "ssd", "yoloe"):
            raise ValueError(f"workers.segmenter must be auto, sim, ssd or yoloe, got {self.segmenter!r}")
        if self.descriptor not in ("hsv", "dinov3"):
            raise ValueError(f"workers.descriptor must be hsv or dinov3, got {self.descriptor!r}")
        if self.tracker not in ("dcf", "ortrack"):
            raise ValueError(f"workers.tracker must be dcf or ortrack, got {self.tracker!r}")
        if not 0 <= self.planner_ddim_steps <= 100:  # 100: the shipped models' training timesteps
            raise ValueError(f"workers.planner_ddim_steps must be in [0, 100] (0: the checkpoint's own), "
                             f"got {self.planner_ddim_steps}")
        # the weights are local files the user supplies: say so here, not in a worker restarted forever
        needs = [("segmenter_weights", self.segmenter == "yoloe", "workers.segmenter 'yoloe'"),
                 ("descriptor_weights", self.descriptor == "dinov3", "workers.descriptor 'dinov3'"),
                 ("ortrack_project", self.tracker == "ortrack", "workers.tracker 'ortrack'")]
        for name, needed, what in needs:
            if needed and not getattr(self, name):
                raise ValueError(f"{what} needs workers.{name}")
        for name in ("segmenter_weights", "descriptor_weights", "ortrack_weights"):
            for path in filter(None, getattr(self, name).split(",")):
                if not Path(path).expanduser().is_file():
                    raise FileNotFoundError(f"workers.{name}: file not found: {path}")
        if self.ortrack_project and not Path(self.ortrack_project).expanduser().is_dir():
            raise FileNotFoundError(f"workers.ortrack_project: folder not found: {self.ortrack_project}")


@dataclass(frozen=True)
class OperatorConfig:
    """Operator interface: requests must carry HMAC-SHA256 with this secret. An empty secret
    refuses every request (there is no unauthenticated mode); a set one has at least
    ``MIN_SECRET_CHARS`` characters (e.g. ``openssl rand -hex 32``). ``max_clock_skew_s``: how far a
    request's wall-clock stamp may lie from the service's clock, either way (``MAX_SKEW_S`` at most:
    the service remembers every nonce for that long, see `protocol.auth.RequestVerifier`)."""

    MIN_SECRET_CHARS = 16
    MAX_SKEW_S = 300.0

    secret: str = ""
    max_clock_skew_s: float = 30.0

    def __post_init__(self) -> None:
        _positive(self, "max_clock_skew_s")
        if self.max_clock_skew_s > self.MAX_SKEW_S:
            raise ValueError(f"operator.max_clock_skew_s must be <= {self.MAX_SKEW_S:g} s, got {self.max_clock_skew_s}")
        if self.secret and len(self.secret) < self.MIN_SECRET_CHARS:
            raise ValueError(f"operator.secret must have at least {self.MIN_SECRET_CHARS} characters "
                             f"(e.g. `openssl rand -hex 32`), got {len(self.secret)}")


DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)   # the service's endpoint without listen or a zenoh_config file


@dataclass(frozen=True)
class ServiceConfig:
    vehicle: str = "tello"
    bus_mode: str = "router"  # the service routes for its workers and clients
    # endpoints the service listens on; empty: the zenoh_config file's, or DEFAULT_LISTEN without
    # a file (see listen_endpoints)
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    zenoh_config: Optional[str] = None
    telemetry_hz: float = 10.0
    auto_arm: bool = False  # arm and take off as soon as running (the demo does)
    reference_image: str = ""  # target image sent to the detection worker at start (PNG/JPEG)
    source: SourceConfig = field(default_factory=SourceConfig)
    merge: MergeConfig = field(default_factory=MergeConfig)
    rc: RcConfig = field(default_factory=RcConfig)
    workers: WorkersConfig = field(default_factory=WorkersConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)

    def __post_init__(self) -> None:
        validate_vehicle(self.vehicle)
        _positive(self, "telemetry_hz")
        from protocol.bus import BusConfig
        BusConfig(mode=self.bus_mode, listen=self.listen, connect=self.connect)   # mode and endpoints
        if self.reference_image and not Path(self.reference_image).is_file():
            raise FileNotFoundError(f"reference_image not found: {self.reference_image}")
        if self.zenoh_config and not Path(self.zenoh_config).is_file():
            raise FileNotFoundError(f"zenoh_config not found: {self.zenoh_config}")

    def listen_endpoints(self) -> tuple[str, ...]:
        """Where the service's session listens: ``listen`` when set, else the ``zenoh_config``
        file's endpoints for ``bus_mode``, else ``DEFAULT_LISTEN`` (no file). Reads the file."""
        if self.listen:
            return self.listen
        if self.zenoh_config:
            from protocol.bus import file_listen_endpoints
            return file_listen_endpoints(self.zenoh_config, self.bus_mode)
        return DEFAULT_LISTEN

    def worker_endpoints(self) -> tuple[str, ...]:
        """What the service's own workers and local clients connect to: its listen endpoints
        as seen from this host (0.0.0.0 -> 127.0.0.1), else the router it connects to."""
        from protocol.bus import local_endpoints
        return local_endpoints(self.listen_endpoints()) or self.connect


# OAVAT_* variables that are not options: read by the daemon (log level, --config, the secret)
_ENV_NOT_OPTIONS = ("OAVAT_LOG_LEVEL", "OAVAT_SECRET", "OAVAT_CONFIG")

_SECTIONS = {"source": SourceConfig, "merge": MergeConfig, "rc": RcConfig,
             "workers": WorkersConfig, "operator": OperatorConfig}


def _coerce(cls: type, name: str, value: Any) -> Any:
    """``value`` (TOML's, or the environment's / the command line's text) as the option's type, the
    type of its default; ValueError naming the option otherwise (TOML's ``secret = 12345`` or
    ``frame_width = 320.0`` would otherwise reach the code as the wrong type)."""
    fld = {f.name: f for f in dataclasses.fields(cls)}.get(name)
    if fld is None:
        raise ValueError(f"unknown option {cls.__name__}.{name}")
    default = fld.default if fld.default is not dataclasses.MISSING else fld.default_factory()
    if not isinstance(value, str):
        return _typed(cls, name, default, value)
    text = value.strip()
    try:
        if isinstance(default, bool):
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError("expected true/false, yes/no, on/off or 1/0")
        if isinstance(default, int):
            as_float = float(text)
            if not as_float.is_integer():
                raise ValueError("expected a whole number")
            return int(as_float)
        if isinstance(default, float):
            return float(text)
    except ValueError as exc:
        raise ValueError(f"option {cls.__name__}.{name}: cannot read {value!r}: {exc}") from None
    if isinstance(default, tuple):
        return tuple(v.strip() for v in value.split(",") if v.strip())
    return value


def _typed(cls: type, name: str, default: Any, value: Any) -> Any:
    """A non-text value checked against the default's type (bool is not a number here)."""
    what = f"option {cls.__name__}.{name}"
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        raise ValueError(f"{what}: expected true or false, got {value!r}")
    if isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ValueError(f"{what}: expected a whole number, got {value!r}")
    if isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ValueError(f"{what}: expected a number, got {value!r}")
    if isinstance(default, tuple):
        if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
            return tuple(v.strip() for v in value if v.strip())
        raise ValueError(f"{what}: expected a list of strings, got {value!r}")
    if isinstance(default, str) or default is None:   # None: an optional path (zenoh_config)
        if isinstance(value, str) or (default is None and value is None):
            return value
        raise ValueError(f"{what}: expected a string, got {value!r}")
    return value


def _merge(base: dict[str, Any], cls: type, updates: Mapping[str, Any]) -> None:
    for key, value in updates.items():
        if key in _SECTIONS and cls is ServiceConfig:
            section = base.setdefault(key, {})
            if not isinstance(value, Mapping):
                raise ValueError(f"config section [{key}] must be a table, got {value!r}")
            for k, v in value.items():
                section[k] = _coerce(_SECTIONS[key], k, v)
        else:
            base[key] = _coerce(cls, key, value)


def load_config(path: Optional[str | Path] = None, env: Optional[Mapping[str, str]] = None,
                overrides: Optional[Mapping[str, Any]] = None) -> ServiceConfig:
    """Build a ServiceConfig: defaults <- TOML file <- OAVAT_* environment <- `overrides`.

    `overrides` uses dotted names ("merge.track_timeout_s": 0.3) or top-level names.
    Raises ValueError naming the bad option, FileNotFoundError for a missing file.
    """
    raw: dict[str, Any] = {}
    if path:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"config file not found: {p}")
        with p.open("rb") as fh:
            _merge(raw, ServiceConfig, tomllib.load(fh))
    env = os.environ if env is None else env
    top_level = {f.name for f in dataclasses.fields(ServiceConfig)} - set(_SECTIONS)
    for name, value in env.items():
        if not name.startswith("OAVAT_") or name in _ENV_NOT_OPTIONS:
            continue
        dotted = name[len("OAVAT_"):].lower().replace("__", ".")
        if "." not in dotted and dotted not in top_level:
            # another OAVAT_* variable (a tool's, a script's), not a config option; but say so
            # when it looks like a misspelt one (OAVAT_TELEMETRY_HZZ would change nothing)
            near = difflib.get_close_matches(dotted, sorted(top_level | set(_SECTIONS)), n=1, cutoff=0.8)
            if near:
                log.warning("%s is not a configuration option (did you mean OAVAT_%s%s?); ignored",
                            name, near[0].upper(), "__FIELD" if near[0] in _SECTIONS else "")
            continue
        _apply_dotted(raw, dotted, value)
    if "OAVAT_SECRET" in env:
        raw.setdefault("operator", {})["secret"] = env["OAVAT_SECRET"]
    for dotted, value in (overrides or {}).items():
        _apply_dotted(raw, dotted, value)
    sections = {k: _SECTIONS[k](**raw.pop(k)) for k in list(raw) if k in _SECTIONS}
    return ServiceConfig(**raw, **sections)


def _apply_dotted(raw: dict[str, Any], dotted: str, value: Any) -> None:
    section, _, name = dotted.rpartition(".")
    if section:
        if section not in _SECTIONS:
            raise ValueError(f"unknown config section {section!r} in {dotted!r}")
        raw.setdefault(section, {})[name] = _coerce(_SECTIONS[section], name, value)
    else:
        raw[name] = _coerce(ServiceConfig, name, value)
