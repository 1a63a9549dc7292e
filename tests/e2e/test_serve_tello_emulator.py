"""`oavat-serve --source tello` flying `oavat sim-tello`: the unmodified djitellopy client inside
the service, the emulator's H.264 of the simulator camera through our decoder, operator
take-off, commands reaching the emulated drone, and a clean stop of both."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocol.bus import free_tcp_port
from service.video.testing import free_udp_port
from processes import stop_process

pytestmark = pytest.mark.slow
BIN = Path(sys.executable).parent


def _telemetry(ep: str, n: int, env) -> list[dict]:
    out = subprocess.run([str(BIN / "oavat"), "telemetry", "--connect", ep, "--count", str(n), "--seconds", "30"],
                         capture_output=True, text=True, timeout=60, env=env)
    assert out.returncode == 0, out.stderr
    return [json.loads(x) for x in out.stdout.splitlines()]


def test_service_flies_the_emulated_tello(tmp_path):
    env = {**os.environ, "OAVAT_SECRET": "tello-test-secret-0123"}
    emu_port, state_port, video_port, local_port = (free_udp_port() for _ in range(4))
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    emu_log, serve_log = open(tmp_path / "emu.log", "w"), open(tmp_path / "serve.log", "w")
    emu = subprocess.Popen([str(BIN / "oavat"), "sim-tello", "--port", str(emu_port), "--state-port", str(state_port),
                            "--video-port", str(video_port), "--width", "320", "--height", "240",
                            "--camera", "world", "--map", "simple_room", "--log-level", "DEBUG"], stdout=emu_log, stderr=subprocess.STDOUT, env=env)
    serve = None
    serve_code = emu_code = None
    try:
        deadline = time.monotonic() + 30   # listening once it says so (it prints after binding)
        while "sim-tello listening on udp://" not in (tmp_path / "emu.log").read_text():
            assert emu.poll() is None and time.monotonic() < deadline, (tmp_path / "emu.log").read_text()[-2000:]
            time.sleep(0.05)
        sets = {"source.host": "127.0.0.1", "source.tello_command_port": emu_port,
                "source.tello_local_port": local_port, "source.tello_state_port": state_port,
                "source.port": video_port, "source.video_bind": "127.0.0.1", "workers.enabled": ""}
        args = [str(BIN / "oavat-serve"), "--source", "tello", "--listen", ep]
        for k, v in sets.items():
            args += ["--set", f"{k}={v}"]
        serve = subprocess.Popen(args, stdout=serve_log, stderr=subprocess.STDOUT, env=env)
        tel = _telemetry(ep, 15, env)
        assert tel[-1]["frame_rate_hz"] > 10, tel[-1]  # 320x240 video decoded at ~30 FPS
        assert tel[-1]["battery"] > 0  # djitellopy read the emulator's state packets
        for op in ("arm", "takeoff"):
            r = subprocess.run([str(BIN / "oavat"), "operator", "--connect", ep, op],
                               capture_output=True, text=True, timeout=60, env=env)
            assert r.returncode == 0, r.stdout + r.stderr
        tel = _telemetry(ep, 5, env)
        assert tel[-1]["flying"] is True
        # no tracking workers: the merge hovers (fail safe), and says why
        assert tel[-1]["command"]["source"] == "hover"
    finally:
        if serve is not None:
            serve_code = stop_process(serve)
        emu_code = stop_process(emu)
        emu_log.close()
        serve_log.close()
    emu_text = (tmp_path / "emu.log").read_text()
    serve_text = (tmp_path / "serve.log").read_text()
    assert serve_code == 0, serve_text[-3000:]
    assert emu_code == 0, emu_text[-3000:]
    # what the emulated drone was told: take-off, a stream of rc commands, and the land on stop
    assert "command 'takeoff'" in emu_text
    assert emu_text.count("command 'rc ") > 10
    assert "command 'land'" in emu_text
