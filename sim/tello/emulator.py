"""Tello SDK emulator on UDP: commands, 10 Hz state, H.264 video (`oavat sim-tello`).

Speaks enough of the Tello SDK 2.0 that the unmodified djitellopy client and
our `service.video` path run against it:

* commands on (host, port) from one client; replies go back to the sender.
  `rc`, `emergency` and `reboot` get no reply (djitellopy sends them without
  reading one; a stray "ok" would be taken as the answer to the next command).
* after the first `command`: state lines at `state_hz` to (client ip, state_port);
* after `streamon`: H.264 (libx264 zerolatency, constrained baseline, IDR +
  SPS/PPS every `gop` frames and at streamon) of `camera(state)`, cut into
  1460-byte datagrams like a Tello, to (client ip, video_port).

Pointing djitellopy at it (djitellopy binds 0.0.0.0:`Tello.CONTROL_UDP_PORT`
itself and sends to (host, that same port)): set `Tello.CONTROL_UDP_PORT`,
`Tello.STATE_UDP_PORT` before the first `Tello()`, create `Tello("127.0.0.1")`,
then set `tello.address = ("127.0.0.1", emulator_port)`; see
`service.video.sources.TelloSource`, which does this.

Faults (`TelloEmulator.faults`, `EmulatorFaults`; `--lose-commands` / `--lose-replies` /
`--refuse`): a Wi-Fi link loses commands and replies, and a Tello answers "error" to a command it
will not carry out; the service must stay safe through each, and tests drive the real djitellopy
client through them.

Threads: command receiver, state sender, video sender (all named, joined by `stop()`).
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from service.video.encoder import TELLO_MTU, H264Encoder, packetize
from sim.tello.drone import Drone, DroneLimits, DroneState
from sim.tello.scene import PanoramaCamera

log = logging.getLogger(__name__)

NO_REPLY = ("rc", "emergency", "reboot")  # sent without waiting: never answered


def _finite(text: str) -> float:
    """A command argument as a finite float; ValueError otherwise (``inf``, ``nan``, ``1e400``)."""
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(f"not a finite number: {text!r}")
    return v


Camera = Callable[[DroneState], np.ndarray]


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """Ports, video format and timing of the emulator.

    port: where commands are received (not 8889 on the same host as djitellopy,
    which binds 0.0.0.0:8889; 0: any free port, ``TelloEmulator.port`` after start).
    state_port / video_port: where the *client* listens (djitellopy's 8890 / 11111 by
    default; a client's ``port`` command moves them).
    """

    host: str = "127.0.0.1"
    port: int = 8899
    state_port: int = 8890
    video_port: int = 11111
    width: int = 960
    height: int = 720
    fps: float = 30.0
    bitrate: int = 2_000_000
    gop: int = 30
    state_hz: float = 10.0
    mtu: int = TELLO_MTU
    sim_hz: float = 100.0
    command_timeout_s: float = 15.0  # land when no command for this long while flying (like a Tello)
    sdk: str = "20"
    serial: str = "0TQZEMUL0001"

    def __post_init__(self) -> None:
        for name, low in (("port", 0), ("state_port", 1), ("video_port", 1)):
            v = getattr(self, name)
            if not low <= v <= 65535:
                raise ValueError(f"{name} must be {low}..65535, got {v!r}")
        if self.gop < 1 or self.bitrate <= 0:
            # checked here: the encoder is made only once streaming starts, in the video thread
            raise ValueError(f"gop must be >= 1 and bitrate > 0, got {self.gop!r}, {self.bitrate!r}")
        for name in ("fps", "state_hz", "sim_hz", "command_timeout_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.width <= 0 or self.height <= 0 or self.width % 2 or self.height % 2:
            raise ValueError(f"width/height must be positive even numbers, got {self.width}x{self.height}")


@dataclass(slots=True)
class EmulatorFaults:
    """Faults the emulator injects; changed at run time by tests (read by the threads at each
    command or packet, so a change applies from the next one).

    lost_commands: commands (first word, lower case) dropped on arrival: neither carried out
        nor answered (the datagram lost on the way to the drone).
    lost_replies: commands carried out whose reply is dropped (lost on the way back).
    refused: commands answered "error" and not carried out (a Tello that will not, e.g. a
        landing refused).
    state_paused: no state packets while True (the link gone one way, or the drone silent).
    """

    lost_commands: set[str] = field(default_factory=set)
    lost_replies: set[str] = field(default_factory=set)
    refused: set[str] = field(default_factory=set)
    state_paused: bool = False


class TelloEmulator:
    """The emulator; `start()` binds and starts the threads, `stop()` joins them.

    Args:
        config: ports and formats.
        camera: frame function (default `PanoramaCamera`); must return
            (config.height, config.width, 3) uint8 RGB.
        limits: drone kinematics.
        faults: faults to inject (default none); also `self.faults`, changeable at run time.
    """

    def __init__(
        self,
        config: EmulatorConfig | None = None,
        camera: Camera | None = None,
        limits: DroneLimits | None = None,
        faults: EmulatorFaults | None = None,
    ) -> None:
        self.config = cfg = config or EmulatorConfig()
        self.faults = faults or EmulatorFaults()
        self.camera: Camera = camera or PanoramaCamera(cfg.width, cfg.height)
        self.drone = Drone(limits or DroneLimits())
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # state + video
        self._client_ip: str | None = None
        self._state_port, self._video_port = cfg.state_port, cfg.video_port
        self._stream_on = False
        self._want_idr = False
        self._last_cmd_t = time.monotonic()
        self._threads: list[threading.Thread] = []
        self.commands: deque[str] = deque(maxlen=1000)  # last datagrams received (lost ones too), for tests and logs
        self.frames_sent = 0
        self.datagrams_sent = 0
        self.port: int = 0

    # -- life cycle ---------------------------------------------------------------------
    def start(self) -> TelloEmulator:
        """Bind (host, port) and start the threads; `.port` is the bound port."""
        cfg = self.config
        self._sock.bind((cfg.host, cfg.port))
        self._sock.settimeout(0.2)
        self.port = self._sock.getsockname()[1]
        for name, fn in (("cmd", self._command_loop), ("state", self._state_loop), ("video", self._video_loop)):
            t = threading.Thread(target=fn, name=f"tello-emu-{name}", daemon=True)
            self._threads.append(t)
            t.start()
        log.info("Tello emulator on udp://%s:%d (state -> :%d, video -> :%d)", cfg.host, self.port,
                 self._state_port, self._video_port)
        return self

    def stop(self) -> None:
        """Stop and join every thread (blocks < 1 s); idempotent."""
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        self._threads.clear()
        self._sock.close()
        self._out.close()

    def __enter__(self) -> TelloEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def state(self) -> DroneState:
        """A consistent snapshot of the drone."""
        with self._lock:
            return self.drone.state

    @property
    def stream_on(self) -> bool:
        return self._stream_on

    # -- commands -----------------------------------------------------------------------
    def _command_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                break
            try:
                text = data.decode("utf-8", "replace").strip()
            except Exception:
                continue
            self.commands.append(text)
            if self._client_ip != addr[0]:
                self._client_ip = addr[0]
            reply = self.handle(text)
            if reply is not None:
                try:
                    self._sock.sendto(reply.encode(), addr)
                except OSError as e:
                    log.warning("reply to %s failed: %s", addr, e)

    def handle(self, text: str) -> str | None:
        """Apply one SDK command; returns the reply, None for no reply."""
        parts = text.split()
        if not parts:
            return "error"
        cmd, args = parts[0].lower(), parts[1:]
        log.debug("command %r", text)
        faults = self.faults
        if cmd in faults.lost_commands:
            log.info("fault: command %r lost", text)
            return None
        self._last_cmd_t = time.monotonic()   # the auto-land's clock: commands the drone got
        if cmd in faults.refused:
            log.info("fault: command %r refused", text)
            return None if cmd in NO_REPLY else "error"
        reply = self._apply(cmd, args, text)
        if reply is not None and cmd in faults.lost_replies:
            log.info("fault: reply %r to %r lost", reply, text)
            return None
        return reply

    def _apply(self, cmd: str, args: list[str], text: str) -> str | None:
        try:
            with self._lock:
                return self._handle_locked(cmd, args)
        except Exception as exc:   # one bad command must not end the command thread
            if not isinstance(exc, (ValueError, IndexError, ArithmeticError)):   # malformed is expected
                log.exception("command %r failed", text)
            # commands the SDK never answers get no reply even when malformed: a stray "error"
            # would be read as the answer to the client's next command
            return None if cmd in NO_REPLY else "error"

    def _handle_locked(self, cmd: str, args: list[str]) -> str | None:
        d, s = self.drone, self.drone.state
        moves = {"forward": (1, 0, 0), "back": (-1, 0, 0), "right": (0, 1, 0),
                 "left": (0, -1, 0), "up": (0, 0, 1), "down": (0, 0, -1)}
        queries = {
            "battery?": lambda: str(int(s.battery)),
            "sdk?": lambda: self.config.sdk,
            "sn?": lambda: self.config.serial,
            "speed?": lambda: "100",
            "time?": lambda: str(int(s.flight_time)),
            "height?": lambda: str(int(round(s.z * 10))),  # dm
            "temp?": lambda: "61",
            "attitude?": lambda: f"pitch:0;roll:0;yaw:{s.tello_yaw_deg()};",
            "baro?": lambda: str(int(round(s.z + 100))),
            "tof?": lambda: f"{int(round(s.z * 1000)) + 100}mm",
            "wifi?": lambda: "90",
            "active?": lambda: "ok",
        }
        if cmd in queries:
            return queries[cmd]()
        if cmd == "rc":
            a, b, c, dd = (int(_finite(v)) for v in args[:4])
            if s.flying:
                d.rc(a, b, c, dd)
            return None
        if cmd in ("emergency", "reboot"):
            d.land()
            return None
        if cmd in ("command", "keepalive", "motoron", "motoroff", "speed", "mon", "moff", "mdirection",
                   "setbitrate", "setresolution", "setfps", "downvision", "wifi", "ap", "ext"):
            return "ok"
        if cmd == "takeoff":
            d.takeoff()
            return "ok"
        if cmd == "land":
            d.land()
            return "ok"
        if cmd == "streamon":
            if not self._stream_on:
                self._want_idr = True
            self._stream_on = True
            return "ok"
        if cmd == "streamoff":
            self._stream_on = False
            return "ok"
        if cmd == "port":
            self._state_port, self._video_port = int(args[0]), int(args[1])
            return "ok"
        if cmd in moves:
            if not s.flying:
                return "error Not flying"
            dist = int(args[0]) / 100.0
            f, r, u = (k * dist for k in moves[cmd])
            d.move_body(f, r, u)
            return "ok"
        if cmd in ("cw", "ccw"):
            if not s.flying:
                return "error Not flying"
            d.rotate(_finite(args[0]) * (1 if cmd == "cw" else -1))
            return "ok"
        if cmd == "go":
            if not s.flying:
                return "error Not flying"
            x, y, z = (int(v) / 100.0 for v in args[:3])
            d.move_body(x, -y, z)  # Tello go: x forward, y left, z up
            return "ok"
        if cmd in ("flip", "curve", "jump", "stop"):
            return "ok" if s.flying else "error Not flying"
        return f"unknown command: {cmd}"

    # -- state --------------------------------------------------------------------------
    def _state_loop(self) -> None:
        sim_dt = 1.0 / self.config.sim_hz
        state_dt = 1.0 / self.config.state_hz
        t_prev = next_state = time.monotonic()
        while not self._stop.wait(sim_dt):
            now = time.monotonic()
            with self._lock:
                if (self.drone.state.flying and now - self._last_cmd_t > self.config.command_timeout_s):
                    log.info("no command for %.0f s: landing", self.config.command_timeout_s)
                    self.drone.land()
                state = self.drone.step(now - t_prev)
            t_prev = now
            if now >= next_state:
                next_state = max(next_state + state_dt, now - state_dt)
                ip = self._client_ip
                if ip is not None and not self.faults.state_paused:
                    try:
                        self._out.sendto(state.tello_state_line().encode(), (ip, self._state_port))
                    except OSError as e:
                        log.debug("state send failed: %s", e)
                    except Exception:   # a state that cannot be written must not end physics or the auto-land
                        log.exception("state packet failed")

    # -- video --------------------------------------------------------------------------
    def _video_loop(self) -> None:
        cfg = self.config
        period = 1.0 / cfg.fps
        enc: H264Encoder | None = None
        next_t = time.monotonic()
        while not self._stop.is_set():
            if not self._stream_on or self._client_ip is None:
                enc = None  # a new stream starts with a fresh encoder (IDR first)
                self._stop.wait(0.02)
                next_t = time.monotonic()
                continue
            if enc is None:
                enc = H264Encoder(cfg.width, cfg.height, cfg.fps, bitrate=cfg.bitrate, gop=cfg.gop)
            # taken before encoding: a streamon that asks for a key frame meanwhile gets the next one
            want_idr, self._want_idr = self._want_idr, False
            try:
                rgb = self.camera(self.state)
                aus = enc.encode(rgb, keyframe=want_idr)
            except Exception:
                log.exception("camera/encoder failed; video stopped")
                self._stream_on = False
                continue
            dest = (self._client_ip, self._video_port)
            for au in aus:
                for pkt in packetize(au, cfg.mtu):
                    try:
                        self._out.sendto(pkt, dest)
                        self.datagrams_sent += 1
                    except OSError as e:
                        log.debug("video send failed: %s", e)
                self.frames_sent += 1
            next_t += period
            now = time.monotonic()
            if next_t < now - period:  # fell behind: skip, do not burst
                next_t = now
            self._stop.wait(max(0.0, next_t - now))


def build_parser() -> argparse.ArgumentParser:
    d = EmulatorConfig()
    p = argparse.ArgumentParser(prog="oavat sim-tello", description="Tello SDK emulator (UDP, loopback by default)")
    p.add_argument("--host", default=d.host, help="address to receive commands on")
    p.add_argument("--port", type=int, default=d.port, help="command port (djitellopy itself binds 8889)")
    p.add_argument("--state-port", type=int, default=d.state_port, help="client's state port")
    p.add_argument("--video-port", type=int, default=d.video_port, help="client's video port")
    p.add_argument("--width", type=int, default=d.width)
    p.add_argument("--height", type=int, default=d.height)
    p.add_argument("--fps", type=float, default=d.fps)
    p.add_argument("--bitrate", type=int, default=d.bitrate, help="bit/s")
    p.add_argument("--gop", type=int, default=d.gop, help="key-frame interval, frames")
    p.add_argument("--camera", default="world", choices=["world", "panorama"],
                   help="world: the simulator (people, obstacles); panorama: a light procedural scene")
    p.add_argument("--map", default="complex_room", help="simulator map for --camera world")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lose-commands", type=_command_set, default=set(), metavar="CMD,...",
                   help="fault: drop these commands on arrival (e.g. takeoff,land)")
    p.add_argument("--lose-replies", type=_command_set, default=set(), metavar="CMD,...",
                   help="fault: carry these commands out but never answer them")
    p.add_argument("--refuse", type=_command_set, default=set(), metavar="CMD,...",
                   help='fault: answer these commands "error" without carrying them out')
    p.add_argument("--log-level", default="INFO")
    return p


def _command_set(text: str) -> set[str]:
    """``"takeoff,Land"`` -> {"takeoff", "land"} (argparse type for the fault options)."""
    cmds = {c.strip().lower() for c in text.split(",") if c.strip()}
    if not cmds:
        raise argparse.ArgumentTypeError("expected comma-separated command names, e.g. takeoff,land")
    return cmds


def main(argv: Sequence[str] | None = None) -> int:
    """Run the emulator until SIGINT/SIGTERM; returns the exit code (0)."""
    a = build_parser().parse_args(argv)
    logging.basicConfig(level=a.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cfg = EmulatorConfig(host=a.host, port=a.port, state_port=a.state_port, video_port=a.video_port,
                         width=a.width, height=a.height, fps=a.fps, bitrate=a.bitrate, gop=a.gop)
    done = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping (again to kill)", signum)
        signal.signal(signal.SIGINT, signal.SIG_DFL)  # a second Ctrl-C kills hard
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        done.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    camera = None
    if a.camera == "world":
        from sim.tello.world_camera import WorldCamera
        camera = WorldCamera(cfg.width, cfg.height, a.map, a.seed)
    faults = EmulatorFaults(lost_commands=a.lose_commands, lost_replies=a.lose_replies, refused=a.refuse)
    emu = TelloEmulator(cfg, camera=camera, faults=faults).start()
    print(f"sim-tello listening on udp://{cfg.host}:{emu.port}", flush=True)
    try:
        while not done.wait(0.5):
            pass
    finally:
        emu.stop()
    log.info("stopped: %d frames, %d datagrams sent", emu.frames_sent, emu.datagrams_sent)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
