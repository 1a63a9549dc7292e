"""TelloVehicle's bookkeeping when the drone does not confirm (a stand-in for djitellopy's Tello)."""
from __future__ import annotations

import numpy as np
import pytest

from service.config import RcConfig
from service.vehicle import TelloVehicle


class _Tello:
    """djitellopy's Tello as TelloVehicle uses it: take-off that never gets its reply, a state dict."""

    def __init__(self, state: dict | None) -> None:
        self.state, self.sent = state, []

    def takeoff(self) -> None:
        raise RuntimeError("Command 'takeoff' was unsuccessful for 3 tries")

    def get_current_state(self) -> dict:
        if self.state is None:
            raise KeyError("no state packet yet")
        return self.state

    def get_height(self) -> int:   # djitellopy: the state's "h", cm; raises without one
        return self.get_current_state()["h"]

    def send_command_without_return(self, command: str) -> None:
        self.sent.append(command)


class _Source:
    def __init__(self, tello: _Tello) -> None:
        self.tello = tello


@pytest.mark.parametrize("state, flying", [({"h": 80}, True), (None, True), ({"h": 0}, False)])
def test_an_unconfirmed_take_off_counts_as_flying_unless_the_drone_reports_the_ground(state, flying):
    v = TelloVehicle(RcConfig(), _Source(_Tello(state)))
    with pytest.raises(RuntimeError):
        v.takeoff()
    assert v.flying is flying   # flying: the watchdog and the operator can still land it


def test_every_velocity_is_sent_even_back_to_back():
    t = _Tello({"h": 80})
    v = TelloVehicle(RcConfig(), _Source(t))
    assert v.send_velocity(np.array([0.5, 0.0, 0.0, 0.0])) == (0, 50, 0, 0)
    v.send_velocity(np.zeros(4))
    assert t.sent == ["rc 0 50 0 0", "rc 0 0 0 0"]


class _LandingFails:
    """djitellopy's Tello at shutdown: counted flying, its landing never confirmed."""

    def __init__(self) -> None:
        self.is_flying, self.stream_on, self.address, self.calls = True, True, ("127.0.0.1", 8889), []

    def land(self) -> None:
        self.calls.append("land")
        raise RuntimeError("Command 'land' was unsuccessful for 3 tries")

    def end(self) -> None:   # djitellopy's end(): lands if flying, streamoff, swallowing failures
        self.calls.append("end")
        if self.is_flying:
            self.calls.append("land")


def test_a_landing_that_fails_on_shutdown_is_logged_and_not_repeated_by_end(caplog):
    from service.video.sources import TelloSource

    src, tello = TelloSource("127.0.0.1"), _LandingFails()
    src.tello = tello
    with caplog.at_level("ERROR"):
        src.stop()
    assert "landing on shutdown failed" in caplog.text
    assert tello.calls == ["land", "end"] and src.tello is None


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
