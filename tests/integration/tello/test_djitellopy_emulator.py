"""The unmodified djitellopy client and our video path against `sim.tello`."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from polling import wait_until

from service.video.sources import TelloSource
from service.video.testing import free_udp_port
from sim.tello.emulator import EmulatorConfig, TelloEmulator

W, H = 320, 240


def red_pixels(rgb: np.ndarray) -> int:
    """Pixels of the emulator's red target box (RGB order: a BGR swap makes them blue)."""
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return int(np.count_nonzero((r > 170) & (g < 90) & (b < 90)))


def test_connect_battery_video_rc_land(emulator, djitellopy_ports):
    control_port, state_port = djitellopy_ports
    src = TelloSource("127.0.0.1", drone_port=emulator.port, local_control_port=control_port,
                      state_port=state_port, video_port=emulator.config.video_port, video_host="127.0.0.1")
    frames = []
    got = threading.Event()

    def on_frame(f):
        frames.append(f)
        if len(frames) >= 10:
            got.set()

    try:
        tello = src.connect()  # "command" + waits for a state packet
        assert tello.get_battery() == 87  # from the state packet
        assert tello.query_battery() == 87  # "battery?"
        assert tello.query_sdk_version() == "20"
        src.start(on_frame)  # binds the video port, then "streamon"
        assert emulator.stream_on
        assert got.wait(10), f"only {len(frames)} frames"
        f = frames[-1]
        assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
        st = src.video.decoder.stats
        assert st.errors == 0 and st.frames >= 10

        tello.takeoff()
        assert emulator.state.flying
        assert wait_until(lambda: tello.get_height() >= 70)  # state packets at 10 Hz
        n = len(frames)
        assert wait_until(lambda: len(frames) > n + 3)
        assert red_pixels(frames[-1].rgb) > 200  # the target straight ahead, in RGB

        yaw0, h0 = tello.get_yaw(), tello.get_height()
        img0 = frames[-1].rgb
        for _ in range(10):  # 1 s of "turn right and climb"; rc gets no reply
            tello.send_rc_control(0, 0, 50, 60)
            time.sleep(0.1)
        assert wait_until(lambda: tello.get_yaw() > yaw0 + 20)  # + clockwise
        assert wait_until(lambda: tello.get_height() > h0 + 20)
        tello.send_rc_control(0, 0, 0, 0)
        n = len(frames)
        assert wait_until(lambda: len(frames) > n + 3)
        assert np.abs(frames[-1].rgb.astype(int) - img0).mean() > 5  # the view moved
        lat = np.array([f.latency for f in frames]) * 1e3
        print(f"\nemulator -> djitellopy-controlled video, {W}x{H}: recv->RGB median {np.median(lat):.2f} ms, "
              f"p95 {np.percentile(lat, 95):.2f} ms, frames {len(frames)}, yaw {yaw0}->{tello.get_yaw()}")

        tello.land()
        assert not emulator.state.flying
        assert wait_until(lambda: tello.get_height() == 0)
    finally:
        src.stop()
    assert "streamoff" in emulator.commands
    port = emulator.config.video_port
    assert not [t.name for t in threading.enumerate() if t.name in (f"h264-decoder-{port}", f"udp-h264-{port}")]


def test_the_tello_vehicle_reads_its_motion_from_the_state_packets(emulator, djitellopy_ports):
    from service.config import RcConfig
    from service.vehicle import TelloVehicle
    control_port, state_port = djitellopy_ports
    src = TelloSource("127.0.0.1", drone_port=emulator.port, local_control_port=control_port,
                      state_port=state_port, video_port=emulator.config.video_port, video_host="127.0.0.1")
    vehicle, plain = TelloVehicle(RcConfig(), src, motion_telemetry=True), TelloVehicle(RcConfig(), src)
    try:
        assert vehicle.motion() is None   # not connected yet
        src.connect()
        vehicle.takeoff()
        assert wait_until(lambda: vehicle.tello.get_height() >= 70)
        for _ in range(15):   # 1.5 s of "forward 0.5 m/s, right 0.3 m/s, turning right"
            vehicle.send_velocity(np.array([0.5, 0.3, 0.0, 0.35]))
            time.sleep(0.1)
        m = vehicle.motion()
        assert m is not None and m.shape == (4,)
        assert m[0] == pytest.approx(0.5, abs=0.11) and m[1] == pytest.approx(0.3, abs=0.11)  # dm/s packets
        assert abs(m[2]) <= 0.1 and m[3] == pytest.approx(0.35, abs=0.02)
        assert plain.motion() is None, "off by default (a real Tello's axes are undocumented)"
        vehicle.send_velocity(np.array([0.5, 0.0, 0.0, 0.0]))
        vehicle.send_velocity(np.zeros(4))   # a hover right after a command is sent too
        assert wait_until(lambda: emulator.state.rc == (0, 0, 0, 0), timeout=2.0), emulator.state.rc
        vehicle.land()
    finally:
        src.stop()


def test_djitellopy_own_frame_read(djitellopy_ports):
    """djitellopy's BackgroundFrameRead (FFmpeg udp demuxer) also decodes the stream; RGB."""
    from djitellopy import Tello

    _, state_port = djitellopy_ports
    vport = free_udp_port()
    emu = TelloEmulator(EmulatorConfig(port=0, state_port=state_port, video_port=vport,
                                       width=W, height=H, fps=30)).start()
    tello = Tello("127.0.0.1", vs_udp=vport)
    tello.address = ("127.0.0.1", emu.port)
    bfr = None
    try:
        tello.connect()
        tello.takeoff()
        tello.streamon()
        bfr = tello.get_frame_read()
        assert wait_until(lambda: bfr.frame.shape == (H, W, 3), timeout=10)
        assert wait_until(lambda: red_pixels(bfr.frame) > 200, timeout=5)
    finally:
        if bfr is not None:
            bfr.stop()  # its worker leaves on the next frame: stop it while frames still come
            bfr.worker.join(5)
        tello.background_frame_read = None
        try:
            tello.end()  # land + streamoff
        finally:
            tello.is_flying = tello.stream_on = False  # so __del__ sends nothing later
            emu.stop()
    assert bfr is not None and not bfr.worker.is_alive()


def test_emulator_main_exits_cleanly_on_sigterm():
    port = free_udp_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    code = ("import sys; from sim.tello.emulator import main; "
            f"sys.exit(main(['--port', '{port}', '--width', '160', '--height', '120', '--log-level', 'WARNING']))")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, cwd=os.path.dirname(os.path.dirname(os.path.dirname(
                             os.path.dirname(os.path.abspath(__file__))))))
    try:
        line = p.stdout.readline()
        assert f"udp://127.0.0.1:{port}" in line, (line, p.stderr.read() if p.poll() is not None else "")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(5)
            s.sendto(b"command", ("127.0.0.1", port))
            assert s.recvfrom(64)[0] == b"ok"
            s.sendto(b"battery?", ("127.0.0.1", port))
            assert s.recvfrom(64)[0] == b"87"
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)
        p.stdout.close()
        p.stderr.close()
