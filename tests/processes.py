"""Stopping the processes a test started, so that none outlives it."""
from __future__ import annotations

import signal
import subprocess
import time
from typing import Optional


def stop_processes(*procs: subprocess.Popen, timeout_s: float = 30.0) -> list[Optional[int]]:
    """SIGINT every one of ``procs`` still running (once: a second SIGINT means "kill" to our
    daemons), then their exit codes; one that has not exited within ``timeout_s`` of the
    signal is killed and gets None (the caller's assertion on its code then fails, with no leak)."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + timeout_s
    codes: list[Optional[int]] = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=max(0.0, deadline - time.monotonic())))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)
            codes.append(None)
    return codes


def stop_process(proc: subprocess.Popen, timeout_s: float = 30.0) -> Optional[int]:
    """`stop_processes` for one process."""
    return stop_processes(proc, timeout_s=timeout_s)[0]
