"""TelloVehicle's bookkeeping, pure logic against a stand-in for djitellopy's Tello (the same
behaviours through the real client and the emulator's link faults:
`tests/integration/tello/test_vehicle_faults.py`)."""
from __future__ import annotations

import numpy as np
import pytest

from service.config import RcConfig
from service.vehicle import TelloVehicle


class _Tello:
    """djitellopy's Tello as TelloVehicle uses it: a state dict, rc sent without a reply."""

    def __init__(self, state: dict | None) -> None:
        self.state, self.sent = state, []

    def get_current_state(self) -> dict:
        if self.state is None:
            raise KeyError("no state packet yet")
        return self.state

    def send_command_without_return(self, command: str) -> None:
        self.sent.append(command)


class _Source:
    def __init__(self, tello: _Tello) -> None:
        self.tello = tello


def test_every_velocity_is_sent_even_back_to_back():
    t = _Tello({"h": 80})
    v = TelloVehicle(RcConfig(), _Source(t))
    assert v.send_velocity(np.array([0.5, 0.0, 0.0, 0.0])) == (0, 50, 0, 0)
    v.send_velocity(np.zeros(4))
    assert t.sent == ["rc 0 50 0 0", "rc 0 0 0 0"]


def test_motion_telemetry_goes_quiet_when_the_state_packets_stop():
    clock = [100.0]
    t = _Tello({"h": 80, "vgx": 5, "vgy": 0, "vgz": 0})
    v = TelloVehicle(RcConfig(), _Source(t), motion_telemetry=True, clock=lambda: clock[0])
    assert v.motion()[0] == pytest.approx(0.5)
    clock[0] += 0.4
    assert v.motion() is not None                # the same packet, still recent
    clock[0] += 0.2
    assert v.motion() is None                    # 0.6 s without a new packet: the link may be gone
    t.state = {"h": 80, "vgx": 3, "vgy": 0, "vgz": 0}
    assert v.motion()[0] == pytest.approx(0.3)   # a new packet (djitellopy makes a new dict each)
