"""djitellopy against the Tello emulator on loopback, on ephemeral ports.

djitellopy binds its local command and state ports once per process (first
`Tello()`), from the class attributes; later instances reuse them. So the
ports are chosen once per session, or taken from a djitellopy that another
test already initialised.
"""

from __future__ import annotations

import logging

import pytest

from service.video.testing import free_udp_port
from sim.tello.emulator import EmulatorConfig, TelloEmulator


@pytest.fixture(scope="session")
def djitellopy_ports() -> tuple[int, int]:
    """(local control port, state port) djitellopy uses in this process."""
    import djitellopy.tello as dt
    from djitellopy import Tello

    Tello.LOGGER.setLevel(logging.WARNING)
    if dt.threads_initialized:
        return dt.client_socket.getsockname()[1], Tello.STATE_UDP_PORT
    Tello.CONTROL_UDP_PORT = free_udp_port("0.0.0.0")
    Tello.STATE_UDP_PORT = free_udp_port("0.0.0.0")
    return Tello.CONTROL_UDP_PORT, Tello.STATE_UDP_PORT


@pytest.fixture()
def emulator(djitellopy_ports):
    """A started `TelloEmulator` (320x240 at 30 FPS) sending state to djitellopy's state port."""
    _, state_port = djitellopy_ports
    emu = TelloEmulator(EmulatorConfig(port=0, state_port=state_port, video_port=free_udp_port(),
                                       width=320, height=240, fps=30)).start()
    yield emu
    emu.stop()
