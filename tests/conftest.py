"""Shared pytest fixtures: loopback Zenoh endpoints, the repo's python, clean logging."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def loopback_endpoint() -> str:
    from protocol.bus import free_tcp_port

    return f"tcp/127.0.0.1:{free_tcp_port()}"


@pytest.fixture
def python_exe() -> str:
    return sys.executable


@pytest.fixture(autouse=True)
def _no_gpu_env(monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", os.environ.get("CUDA_VISIBLE_DEVICES", ""))

