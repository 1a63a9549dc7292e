"""Emulator command handling and kinematics (no client; `handle()` and `Drone` directly)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.tello.drone import Drone, DroneState
from sim.tello.emulator import EmulatorConfig, TelloEmulator, build_parser
from sim.tello.scene import PanoramaCamera


@pytest.fixture()
def emu():
    e = TelloEmulator(EmulatorConfig(port=0, width=160, height=120))  # not started: no sockets used
    yield e
    e.stop()


def test_queries_and_replies(emu):
    h = emu.handle
    assert h("command") == "ok"
    assert h("battery?") == "87" and h("sdk?") == "20" and h("speed?") == "100"
    assert h("tof?").endswith("mm") and int(h("height?")) == 0
    assert h("rc 10 10 10 10") is None and emu.state.rc == (0, 0, 0, 0)  # no reply; ignored on the ground
    assert h("emergency") is None
    assert h("forward 50") == "error Not flying"
    assert h("bogus") == "unknown command: bogus"
    assert h("rc x") is None and h("rc 1 2 3 x") is None   # malformed, still never answered
    assert h("") == "error"
    assert h("takeoff") == "ok" and emu.state.flying and emu.state.z == pytest.approx(0.8)
    assert h("forward 50") == "ok" and emu.state.x == pytest.approx(0.5)
    assert h("cw 90") == "ok" and emu.state.tello_yaw_deg() == 90
    assert h("port 9000 9001") == "ok" and (emu._state_port, emu._video_port) == (9000, 9001)
    assert h("land") == "ok" and not emu.state.flying


def test_non_finite_numbers_are_refused_and_the_state_stays_writable(emu):
    h = emu.handle
    assert h("takeoff") == "ok"
    assert h("rc inf 0 0 0") is None and h("rc 1e400 0 0 0") is None and h("rc nan 0 0 0") is None
    assert emu.state.rc == (0, 0, 0, 0)          # refused, not applied (and never answered)
    for bad in ("cw nan", "ccw inf", "cw 1e400"):
        assert h(bad) == "error"
    assert math.isfinite(emu.state.yaw)
    emu.state.tello_state_line()                  # what the state thread writes still writes
    assert h("command") == "ok" and h("rc 10 0 0 0") is None and emu.state.rc == (10, 0, 0, 0)


def test_faults_lose_commands_lose_replies_and_refuse(emu):
    h, f = emu.handle, emu.faults
    f.lost_commands.add("takeoff")
    t0 = emu._last_cmd_t
    assert h("takeoff") is None and not emu.state.flying      # lost: not carried out, not answered
    assert emu._last_cmd_t == t0                               # nor keeping the auto-land at bay
    f.lost_commands.clear()
    f.lost_replies.add("takeoff")
    assert h("takeoff") is None and emu.state.flying           # carried out, the reply lost
    f.refused.update({"land", "rc"})
    assert h("land") == "error" and emu.state.flying           # refused: "error", still airborne
    assert h("rc 50 0 0 0") is None and emu.state.rc == (0, 0, 0, 0)   # rc is never answered
    f.refused.clear()
    assert h("land") == "ok" and not emu.state.flying


def test_the_fault_options():
    a = build_parser().parse_args(["--lose-replies", "Takeoff, land", "--refuse", "land"])
    assert a.lose_replies == {"takeoff", "land"} and a.refuse == {"land"} and a.lose_commands == set()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--refuse", ","])


def test_a_video_format_the_encoder_would_refuse_is_refused_at_configuration():
    for kw in ({"gop": 0}, {"bitrate": 0}, {"state_port": 0}, {"video_port": 0}):
        with pytest.raises(ValueError):
            EmulatorConfig(**kw)


def test_rc_kinematics_and_state_line():
    d = Drone()
    d.takeoff()
    d.rc(0, 100, 0, 0)  # full forward, heading +x
    for _ in range(200):
        d.step(0.01)
    s = d.state
    assert s.x == pytest.approx(2.0 - 0.15, abs=0.1) and abs(s.y) < 1e-6  # 2 s at 1 m/s minus lag
    d.rc(50, 0, 0, 100)  # right + clockwise
    for _ in range(100):
        d.step(0.01)
    assert d.state.tello_yaw_deg() > 60 and d.state.yaw < 0  # clockwise = negative math yaw
    line = d.state.tello_state_line()
    fields = dict(kv.split(":") for kv in line.strip().rstrip(";").split(";"))
    assert line.endswith(";\r\n")
    assert set(fields) >= {"mid", "x", "y", "z", "mpry", "pitch", "roll", "yaw", "vgx", "vgy", "vgz", "templ",
                           "temph", "tof", "h", "bat", "baro", "time", "agx", "agy", "agz"}
    from djitellopy import Tello
    state = Tello.parse_state(line)                # djitellopy's own parser: mission pads off
    assert state["mid"] == -1 and state["x"] == -100 and state["h"] == 80
    assert int(fields["h"]) == 80 and int(fields["time"]) in (2, 3)  # whole seconds flown
    d.land()
    assert d.state.z == 0 and d.state.rc == (0, 0, 0, 0)


def test_default_camera_follows_pose():
    cam = PanoramaCamera(160, 120)
    a = cam(DroneState(z=0.8, flying=True))
    b = cam(DroneState(z=0.8, yaw=math.radians(-30), flying=True))
    c = cam(DroneState(z=2.0, flying=True))
    assert a.shape == (120, 160, 3) and a.dtype == np.uint8
    assert np.abs(a.astype(int) - b).mean() > 5 and np.abs(a.astype(int) - c).mean() > 5
    with pytest.raises(ValueError, match="port"):
        EmulatorConfig(port=70000)


def test_the_world_camera_walks_people_in_real_time_however_slowly_frames_come():
    from sim.tello.world_camera import WorldCamera

    cam = WorldCamera(160, 120, map_name="simple_room", seed=3)
    start = cam.world.state.target
    steps = []
    real_walk = cam.world.walk
    cam.world.walk = lambda n=1: steps.append(n) or real_walk(n)
    for k in range(11):                       # 11 frames 0.1 s apart: 1.0 s of emulator time
        cam(DroneState(z=1.0, flying=True, t=0.1 * k))
    assert 29 <= sum(steps) <= 30             # 1 s of the world's 1/30 s steps
    assert cam.world.state.target != start    # and the target walked
