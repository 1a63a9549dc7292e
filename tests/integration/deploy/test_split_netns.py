"""Split set-up: a worker on "another machine" (its own network namespace, reached over a veth
link) connects to the service's router only through the configured endpoint, and the loop
detection (local) -> tracking (remote) -> command (service) works across it."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from processes import stop_processes

pytestmark = pytest.mark.slow
BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[3]


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@pytest.fixture
def worker_host():
    """A network namespace with a veth link to this host: (namespace, host ip, namespace ip)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 to make a network namespace")
    tag = os.getpid() % 200 + 20
    ns, va, vb = f"oavat-w{tag}", f"oav{tag}a", f"oav{tag}b"
    host_ip, ns_ip = f"10.251.{tag}.1", f"10.251.{tag}.2"
    subprocess.run(["ip", "netns", "del", ns], capture_output=True)
    try:
        _ip("netns", "add", ns)
        _ip("link", "add", va, "type", "veth", "peer", "name", vb)
        _ip("link", "set", vb, "netns", ns)
        _ip("addr", "add", f"{host_ip}/24", "dev", va)
        _ip("link", "set", va, "up")
        _ip("netns", "exec", ns, "ip", "addr", "add", f"{ns_ip}/24", "dev", vb)
        _ip("netns", "exec", ns, "ip", "link", "set", vb, "up")
        _ip("netns", "exec", ns, "ip", "link", "set", "lo", "up")
    except subprocess.CalledProcessError as exc:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot make a network namespace here: {exc.stderr.decode().strip()}")
    yield ns, host_ip, ns_ip
    subprocess.run(["ip", "netns", "del", ns], capture_output=True)
    subprocess.run(["ip", "link", "del", va], capture_output=True)


def test_remote_tracking_worker_in_its_own_namespace(worker_host, tmp_path):
    from protocol.bus import free_tcp_port
    from service.sim_drone import reference_cutout
    from sim import TrackingWorld, WorldConfig

    ns, host_ip, _ = worker_host
    ep = f"tcp/{host_ip}:{free_tcp_port()}"
    env = {**os.environ, "OAVAT_SECRET": "split-test-secret-0123", "PYTHONPATH": str(REPO)}
    with TrackingWorld(WorldConfig(map_name="simple_room", seed=0)) as world:
        world.reset(0)
        (tmp_path / "target.png").write_bytes(reference_cutout(world))
    logs = {n: open(tmp_path / f"{n}.log", "w") for n in ("serve", "worker")}
    serve = subprocess.Popen([str(BIN / "oavat-serve"), "--source", "sim", "--listen", ep,
                              "--set", "workers.enabled=detection", "--set", "source.sim_map=simple_room",
                              "--set", "source.fps=10", "--set", "auto_arm=true"],
                             stdout=logs["serve"], stderr=subprocess.STDOUT, env=env)
    worker = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "workers.tracking",
                               "--connect", ep, "--connect-timeout", "60"],
                              stdout=logs["worker"], stderr=subprocess.STDOUT, env=env, cwd=REPO)
    try:
        r = subprocess.run([str(BIN / "oavat"), "operator", "--connect", ep, "set-target", str(tmp_path / "target.png")],
                           capture_output=True, text=True, timeout=90, env=env)
        assert r.returncode == 0, r.stdout + r.stderr
        deadline, tel = time.monotonic() + 60, {}
        while time.monotonic() < deadline:
            out = subprocess.run([str(BIN / "oavat"), "telemetry", "--connect", ep, "--count", "5", "--seconds", "20"],
                                 capture_output=True, text=True, timeout=60, env=env)
            lines = [json.loads(x) for x in out.stdout.splitlines()]
            # tracked by the remote worker, and the command came from its track state
            good = [t for t in lines if t["phase"] == "track" and t["command"]["source"] == "track"
                    and t["workers"].get("tracking") == "remote"]
            if good:
                tel = good[0]
                break
        assert tel, f"the remote tracking worker never drove the commands; last telemetry: {lines[-1:]}"
        assert tel["workers"]["detection"] == "running"
    finally:
        codes = stop_processes(worker, serve)
        for f in logs.values():
            f.close()
    assert codes[1] == 0, (tmp_path / "serve.log").read_text()[-2000:]
