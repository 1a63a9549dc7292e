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
    """A DJI Tello (or our `sim.tello` emulator) through `service.video.sources.TelloSource`:
    djitellopy for commands and state, our own low-latency H.264 path for video.

    `send_velocity` is one UDP datagram (`rc a b c d`); djitellopy expects no reply to it.
    Take-off and landing block until the drone answers (seconds).
    """

    def __init__(self, rc: RcConfig, source) -> None:  # source: TelloSource
        self.rc_cfg = rc
        self.source = source
        self.flying = False

    @property
    def tello(self):
        if self.source.tello is None:
            raise RuntimeError("Tello not connected yet")
        return self.source.tello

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
        except Exception:  # not connected, or no state packet yet
            return -1

    def close(self) -> None:
        pass  # the source's stop() ends the djitellopy session (lands if flying)
