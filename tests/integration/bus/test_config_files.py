"""The deploy/zenoh files with real sessions: a worker handed the service's router file connects
as a client instead of fighting the router for its port, and the service listens where its file says."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from protocol.bus import BusConfig, file_listen_endpoints, free_tcp_port, local_endpoints, open_session
from service.config import DEFAULT_LISTEN, ServiceConfig
from service.daemon import worker_commands

ZENOH = Path(__file__).resolve().parents[3] / "deploy" / "zenoh"


def _router_file(tmp_path, port: int) -> str:
    """deploy/zenoh/one-host.json5 on a free port (the shipped file's 7447 may be taken here)."""
    text = (ZENOH / "one-host.json5").read_text().replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
    path = tmp_path / "one-host.json5"
    path.write_text(text)
    return str(path)


def test_a_client_given_the_router_s_file_listens_on_nothing(tmp_path):
    port = free_tcp_port()
    conf = _router_file(tmp_path, port)
    client = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",), config_file=conf)
    assert json.loads(client.to_zenoh().get_json("listen/endpoints")) == []
    router = open_session(BusConfig(mode="router", config_file=conf))   # listens as the file says
    try:
        session = open_session(client, retry_s=5.0)                     # was: "Address already in use"
        session.close()
    finally:
        router.close()


def test_the_service_listens_where_its_file_says_unless_told_otherwise(tmp_path):
    split = str(ZENOH / "split-service.json5")
    assert file_listen_endpoints(split, "router") == ("tcp/0.0.0.0:7447",)
    cfg = ServiceConfig(zenoh_config=split)
    assert cfg.listen_endpoints() == ("tcp/0.0.0.0:7447",)
    assert cfg.worker_endpoints() == ("tcp/127.0.0.1:7447",)        # local workers reach it on loopback
    assert ServiceConfig().listen_endpoints() == DEFAULT_LISTEN        # no file: the default
    told = ServiceConfig(zenoh_config=split, listen=("tcp/127.0.0.1:7500",))
    assert told.listen_endpoints() == ("tcp/127.0.0.1:7500",)         # an explicit listen wins
    bus = BusConfig(mode="router", listen=cfg.listen_endpoints(), config_file=split)
    assert json.loads(bus.to_zenoh().get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    assert local_endpoints(("tcp/[::]:1", "tcp/10.1.2.3:2")) == ("tcp/[::1]:1", "tcp/10.1.2.3:2")


def test_workers_connect_to_the_service_s_file_endpoints(tmp_path):
    port = free_tcp_port()
    cfg = ServiceConfig(zenoh_config=_router_file(tmp_path, port))
    argv = worker_commands(cfg, "sim")["tracking"]
    assert argv[argv.index("--connect") + 1] == f"tcp/127.0.0.1:{port}"
    assert argv[argv.index("--bus-mode") + 1] == "client"


def test_a_missing_zenoh_file_is_named():
    with pytest.raises(FileNotFoundError, match="zenoh_config not found"):
        ServiceConfig(zenoh_config="/nonexistent/zenoh.json5")
