"""Shared pytest fixtures: loopback Zenoh endpoints, the repo's python, clean logging."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def pytest_collection_modifyitems(config, items) -> None:
    """``gpu`` tests skip unless torch sees a CUDA device; ``hardware`` ones unless
    ``OAVAT_TELLO=1`` (a real Tello on the link)."""
    cuda = None
    for item in items:
        if item.get_closest_marker("gpu") is not None:
            if cuda is None:
                import torch
                cuda = bool(torch.cuda.is_available())
            if not cuda:
                item.add_marker(pytest.mark.skip(reason="needs a CUDA device"))
        if item.get_closest_marker("hardware") is not None and os.environ.get("OAVAT_TELLO") != "1":
            item.add_marker(pytest.mark.skip(reason="needs a real Tello (OAVAT_TELLO=1)"))


@pytest.fixture
def loopback_endpoint() -> str:
    from protocol.bus import free_tcp_port

    return f"tcp/127.0.0.1:{free_tcp_port()}"


@pytest.fixture
def python_exe() -> str:
    return sys.executable


@pytest.fixture(autouse=True)
def _no_gpu_env(request, monkeypatch):
    """Everything but a ``gpu`` test runs on the CPU, the worker processes it starts included
    (CUDA_VISIBLE_DEVICES="" unless the caller chose devices): CI's machine has no GPU, and a
    lent one must not change what the rest of the suite computes."""
    if request.node.get_closest_marker("gpu") is not None:
        return
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", os.environ.get("CUDA_VISIBLE_DEVICES", ""))

