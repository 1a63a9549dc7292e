"""Stopping the processes a test started, so that none outlives it."""
from __future__ import annotations

import signal
import subprocess
from typing import Optional


def stop_process(proc: subprocess.Popen, timeout_s: float = 30.0) -> Optional[int]:
    """SIGINT ``proc`` and return its exit code; if it has not exited within ``timeout_s`` it is
    killed and None is returned (the caller's assertion on the code then fails, with no leak)."""
    if proc.poll() is not None:
        return proc.returncode
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
        return None
