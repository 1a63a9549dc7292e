"""TelloVehicle and TelloSource with the unmodified djitellopy client, through the emulator's
link faults (`sim.tello.emulator.EmulatorFaults`): a lost reply, a lost command, a refused
landing, state packets that stop."""
from __future__ import annotations

import time

import numpy as np
import pytest

from polling import wait_until

from service.config import RcConfig
from service.vehicle import TelloVehicle
from service.video.sources import TelloSource
from sim.tello.emulator import EmulatorFaults


@pytest.fixture()
def source(emulator, djitellopy_ports):
    control_port, state_port = djitellopy_ports
    src = TelloSource("127.0.0.1", drone_port=emulator.port, local_control_port=control_port,
                      state_port=state_port, video_port=emulator.config.video_port, video_host="127.0.0.1")
    yield src
    emulator.faults = EmulatorFaults()   # none: the landing on stop goes through
    src.stop()


@pytest.fixture()
def short_takeoff_timeout(monkeypatch):
    """djitellopy waits 20 s per take-off try (3 tries); these tests 1 s (it takes whole seconds)."""
    from djitellopy import Tello
    monkeypatch.setattr(Tello, "TAKEOFF_TIMEOUT", 1)


def sent(emulator, command: str) -> int:
    return sum(1 for c in emulator.commands if c.split()[0] == command)


def test_a_take_off_whose_reply_is_lost_counts_as_flying_so_it_can_land(emulator, source, short_takeoff_timeout):
    vehicle = TelloVehicle(RcConfig(), source)
    source.connect()
    emulator.faults.lost_replies.add("takeoff")
    with pytest.raises(Exception, match="takeoff"):
        vehicle.takeoff()
    assert sent(emulator, "takeoff") == 3              # djitellopy's retries
    assert emulator.state.flying and vehicle.flying    # the state packet's height says airborne
    vehicle.land()
    assert not emulator.state.flying and not vehicle.flying


def test_a_take_off_lost_on_the_way_leaves_it_on_the_ground_and_not_flying(emulator, source, short_takeoff_timeout):
    vehicle = TelloVehicle(RcConfig(), source)
    source.connect()
    emulator.faults.lost_commands.add("takeoff")
    with pytest.raises(Exception, match="takeoff"):
        vehicle.takeoff()
    assert not emulator.state.flying
    assert not vehicle.flying                          # h 0 in the state packets: known on the ground


def test_without_any_state_packet_an_unconfirmed_take_off_counts_as_flying(emulator, source, short_takeoff_timeout):
    vehicle = TelloVehicle(RcConfig(), source)
    emulator.faults.state_paused = True
    source.connect(wait_for_state=False)
    emulator.faults.lost_commands.add("takeoff")
    with pytest.raises(Exception, match="takeoff"):
        vehicle.takeoff()
    assert vehicle.flying                              # not known to be on the ground: landing stays possible


def test_a_landing_refused_on_shutdown_is_logged_and_not_repeated(emulator, source, caplog):
    vehicle = TelloVehicle(RcConfig(), source)
    source.connect()
    vehicle.takeoff()
    emulator.faults.refused.add("land")
    with caplog.at_level("ERROR", logger="service.video.sources"):
        source.stop()
    assert "landing on shutdown failed" in caplog.text
    assert sent(emulator, "land") == 3                 # djitellopy's tries, none more from end()
    assert emulator.state.flying                       # the emulator's auto-land would bring it down
    assert source.tello is None


def test_motion_telemetry_goes_quiet_when_the_state_packets_stop(emulator, source):
    vehicle = TelloVehicle(RcConfig(), source, motion_telemetry=True)
    source.connect()
    vehicle.takeoff()
    vehicle.send_velocity(np.array([0.5, 0.0, 0.0, 0.0]))
    assert wait_until(lambda: (m := vehicle.motion()) is not None and m[0] > 0.3, timeout=3.0)
    emulator.faults.state_paused = True
    assert wait_until(lambda: vehicle.motion() is None, timeout=2.0)   # STATE_STALE_S after the last packet
    time.sleep(0.2)
    assert vehicle.motion() is None
    emulator.faults.state_paused = False
    assert wait_until(lambda: vehicle.motion() is not None, timeout=1.0)
    vehicle.land()
