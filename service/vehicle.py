"""Vehicles the service commands. `send_velocity` never blocks; take-off/land may (seconds):
the service calls those from a worker thread (`asyncio.to_thread`)."""
from __future__ import annotations

import logging
import math
import threading
import time
from typing import Callable, Optional, Protocol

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

    def motion(self) -> Optional[np.ndarray]:
        """The motion the vehicle reports flying now, (4,) [v_forward, v_lateral, v_vertical m/s,
        yaw_rate rad/s] with the command's signs, or None when it reports none (non-blocking)."""
        ...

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

    def motion(self) -> Optional[np.ndarray]:
        return None   # no hardware: nothing is flown, nothing is measured

    def close(self) -> None:
        pass


class TelloVehicle:
    """A DJI Tello (or our `sim.tello` emulator) through `service.video.sources.TelloSource`:
    djitellopy for commands and state, our own low-latency H.264 path for video.

    `send_velocity` is one UDP datagram (`rc a b c d`); djitellopy expects no reply to it.
    Take-off and landing block until the drone answers (seconds).
    """

    GROUND_HEIGHT_CM = 0   # the state packet's `h` (cm above the take-off point) on the ground
    STATE_STALE_S = 0.5    # no new state packet for this long (they come at 10 Hz): no motion reported

    def __init__(self, rc: RcConfig, source, motion_telemetry: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:  # source: TelloSource
        self.rc_cfg = rc
        self._clock = clock                  # seconds, monotonic (a test's own clock)
        self.source = source
        self.flying = False
        self.motion_telemetry = motion_telemetry
        self._yaw_rate = 0.0   # the last commanded yaw rate (rad/s)
        self._state: Optional[dict] = None   # the last state packet seen (djitellopy: a new dict each)
        self._state_t = -math.inf            # when it was first seen (self._clock())

    @property
    def tello(self):
        if self.source.tello is None:
            raise RuntimeError("Tello not connected yet")
        return self.source.tello

    def send_velocity(self, action: np.ndarray) -> tuple[int, int, int, int]:
        rc = to_rc(action, self.rc_cfg)   # already clamped to -100..100
        # not djitellopy's send_rc_control: it silently drops an rc sent within 1 ms of the previous
        # one by the wall clock, so a hover right after a command (or every command, after the
        # clock steps back) would never be sent while we report it sent
        self.tello.send_command_without_return("rc {} {} {} {}".format(*rc))
        self._yaw_rate = rc[3] / 100.0 * self.rc_cfg.full_scale_yaw
        return rc

    def motion(self) -> Optional[np.ndarray]:
        """With ``motion_telemetry``: the state packet's vgx, vgy, vgz (dm/s; read as forward,
        right, down, the `oavat sim-tello` emulator's axes) and the commanded yaw rate (the
        packet's integer yaw degrees are too coarse to differentiate at 30 Hz). Off (None) by
        default: DJI documents neither the axes nor the signs of vgx / vgy, and users report
        forward flight reading negative vgx (DJITelloPy issue #96); check them on your
        airframe before relying on them. None too before the first state packet, and once
        none has come for ``STATE_STALE_S`` (djitellopy keeps the last one forever: a lost link
        must not read as the drone still flying its last velocity)."""
        if not self.motion_telemetry or self.source.tello is None:
            return None
        try:
            st = self.tello.get_current_state()
            now = self._clock()
            if st is not self._state:
                self._state, self._state_t = st, now
            if now - self._state_t > self.STATE_STALE_S:
                return None
            vx, vy, vz = (float(st[k]) / 10.0 for k in ("vgx", "vgy", "vgz"))
        except Exception:  # no state packet yet, or a malformed one
            return None
        return np.array([vx, vy, -vz, self._yaw_rate])

    def takeoff(self) -> None:
        """Blocks until the drone answers (djitellopy retries). Raises if it never confirms; then
        `flying` is True unless the state packet says the drone is on the ground (a lost reply
        may be all that failed), so that landing, by the watchdog, the operator or a stop, stays
        possible."""
        try:
            self.tello.takeoff()
        except Exception:
            self.flying = not self._on_ground()
            raise
        self.flying = True

    def _on_ground(self) -> bool:
        """True only when the latest state packet says so (height at the ground's)."""
        try:
            return int(self.tello.get_height()) <= self.GROUND_HEIGHT_CM
        except Exception:   # no state packet: not known to be on the ground
            return False

    def land(self) -> None:
        """Blocks until the drone answers (djitellopy retries); raises if it never confirms, and
        then `flying` stays True, so the caller keeps hovering and tries again."""
        self.tello.land()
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
