"""Vehicles the service commands. `send_velocity` never blocks; take-off/land may (seconds):
the service calls those from a worker thread (`asyncio.to_thread`)."""
from __future__ import annotations

import logging
import threading
from typing import Optional, Protocol

import numpy as np

from service.config import RcConfig
from service.rc import to_rc

log = logging.getLogger(__name__)


class Vehicle(Protocol):
    flying: bool

    def send_velocity(self, action: np.ndarray) -> tuple[int, int, int, int]: ...

    def takeoff(self) -> None: ...

    def land(self) -> None: ...

    def emergency(self) -> None: ...

    def battery(self) -> int: ...

    def close(self) -> None: ...


class RecordingVehicle:
    """A vehicle with no hardware (video from a file or UDP, benchmarks): keeps the last command
    and a count; take-off and landing only flip `flying`."""

    def __init__(self, rc: RcConfig) -> None:
        self.rc_cfg = rc
        self.flying = False
        self.last_rc: tuple[int, int, int, int] = (0, 0, 0, 0)
        self.commands = 0
        self._lock = threading.Lock()

    def send_velocity(self, action: np.ndarray) -> tuple[int, int, int, int]:
        rc = to_rc(action, self.rc_cfg)
        with self._lock:
            self.last_rc, self.commands = rc, self.commands + 1
        return rc

    def takeoff(self) -> None:
        self.flying = True

    def land(self) -> None:
        self.flying = False

    def emergency(self) -> None:
        self.flying = False

    def battery(self) -> int:
        return -1

    def close(self) -> None:
        pass


class TelloVehicle:
    """A DJI Tello through djitellopy (real or our emulator: `host`, ports as configured).

    `send_velocity` is one UDP datagram (`rc a b c d`); djitellopy expects no reply to it.
    """

    def __init__(self, rc: RcConfig, host: str = "192.168.10.1", command_port: int = 8889,
                 state_port: int = 8890, video_port: int = 11111) -> None:
        from djitellopy import Tello

        Tello.CONTROL_UDP_PORT = command_port
        Tello.STATE_UDP_PORT = state_port
        Tello.VS_UDP_PORT = video_port
        self.rc_cfg = rc
        self.tello = Tello(host=host)
        self.flying = False

    def connect(self, start_video: bool = True) -> None:
        """Blocks up to a few seconds (command handshake)."""
        self.tello.connect()
        if start_video:
            self.tello.streamon()

    def send_velocity(self, action: np.ndarray) -> tuple[int, int, int, int]:
        rc = to_rc(action, self.rc_cfg)
        self.tello.send_rc_control(*rc)
        return rc

    def takeoff(self) -> None:
        self.tello.takeoff()
        self.flying = True

    def land(self) -> None:
        try:
            self.tello.land()
        finally:
            self.flying = False

    def emergency(self) -> None:
        try:
            self.tello.emergency()
        finally:
            self.flying = False

    def battery(self) -> int:
        try:
            return int(self.tello.get_battery())
        except Exception:  # state not received yet
            return -1

    def close(self) -> None:
        try:
            self.tello.streamoff()
        except Exception as exc:
            log.debug("streamoff on close failed: %s", exc)
        self.tello.end()
