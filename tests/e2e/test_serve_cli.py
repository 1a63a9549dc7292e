"""The console scripts as a user runs them: `oavat-serve`, `oavat telemetry`, `oavat operator`.

Starts the daemon as a subprocess on an ephemeral loopback port, reads telemetry and asks for
status with the real clients, then SIGINT: the daemon must exit 0 and leave no worker behind.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocol.bus import free_tcp_port
from processes import stop_process

pytestmark = pytest.mark.slow
BIN = Path(sys.executable).parent


def _exe(name: str) -> str:
    path = BIN / name
    return str(path) if path.exists() else shutil.which(name)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def test_serve_telemetry_operator_and_clean_sigint(tmp_path):
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "OAVAT_SECRET": "e2e-test-secret-0123", "OAVAT_LOG_LEVEL": "INFO"}
    log = open(tmp_path / "serve.log", "w")
    serve = subprocess.Popen([_exe("oavat-serve"), "--source", "sim", "--listen", ep,
                              "--set", "workers.enabled=detection,tracking", "--set", "source.fps=10"],
                             stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        tel = subprocess.run([_exe("oavat"), "telemetry", "--connect", ep, "--count", "3", "--seconds", "60"],
                             capture_output=True, text=True, timeout=90, env=env)
        assert tel.returncode == 0, tel.stderr
        lines = [json.loads(x) for x in tel.stdout.splitlines()]
        assert len(lines) == 3 and all(m["kind"] == "telemetry" and m["vehicle"] == "tello" for m in lines)
        ok = subprocess.run([_exe("oavat"), "operator", "--connect", ep, "status"],
                            capture_output=True, text=True, timeout=60, env=env)
        assert ok.returncode == 0, ok.stdout + ok.stderr
        assert json.loads(ok.stdout.splitlines()[-1])["status"]["lifecycle"] == "running"
        refused = subprocess.run([_exe("oavat"), "operator", "--connect", ep, "--secret", "nope", "arm"],
                                 capture_output=True, text=True, timeout=60, env=env)
        assert refused.returncode == 1 and "refused" in refused.stdout
        deadline = time.monotonic() + 60
        while len(_children(serve.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        workers = _children(serve.pid)
        assert len(workers) >= 2
    finally:
        code = stop_process(serve)
        log.close()
    text = (tmp_path / "serve.log").read_text()
    assert code == 0, text[-3000:]
    assert "service stopped" in text
    for pid in workers:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
