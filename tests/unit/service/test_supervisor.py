"""service.supervisor with real processes: a silent worker is killed and restarted without the
poll (which runs on the service's event loop) ever waiting on a process."""
from __future__ import annotations

import subprocess
import sys
import time

from service.config import WorkersConfig
from service.supervisor import STARTUP_GRACE_S, Supervisor


class _Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_a_silent_worker_is_killed_without_waiting_and_reaped_later(monkeypatch):
    clock = _Clock()
    sup = Supervisor(WorkersConfig(enabled=("tracking",)),
                     {"tracking": [sys.executable, "-c", "import time; time.sleep(60)"]}, clock=clock)
    sup.start()
    w = sup.workers["tracking"]
    first = w.proc
    try:
        waits = []
        real_wait = subprocess.Popen.wait
        monkeypatch.setattr(subprocess.Popen, "wait", lambda self, timeout=None: waits.append(timeout) or
                            real_wait(self, timeout))
        clock.t += STARTUP_GRACE_S + 1            # never reported health: killed
        sup.poll()
        assert waits == [] and w.state == "restarting" and "no health report" in w.last_reason
        deadline = time.monotonic() + 10
        while first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert first.returncode is not None and first.returncode < 0     # SIGKILLed
        clock.t += w.backoff_s + 0.1
        sup.poll()                                 # reaped, and the worker started again
        assert sup._dying == [] and w.state == "starting" and w.proc is not first and w.restarts == 1
        assert waits == []
    finally:
        monkeypatch.undo()
        sup.stop(timeout_s=2.0)
    assert w.proc.poll() is not None


def test_workers_do_not_get_the_operator_secret(monkeypatch, tmp_path):
    monkeypatch.setenv("OAVAT_SECRET", "the-operator-secret-123")
    monkeypatch.setenv("OAVAT_KEPT", "kept")
    out = tmp_path / "env.txt"
    code = f"import os; open({str(out)!r}, 'w').write(os.environ.get('OAVAT_SECRET', '-') + ' ' + os.environ.get('OAVAT_KEPT', '-'))"
    sup = Supervisor(WorkersConfig(enabled=("tracking",)), {"tracking": [sys.executable, "-c", code]})
    sup.start()
    try:
        sup.workers["tracking"].proc.wait(30)
    finally:
        sup.stop()
    assert out.read_text() == "- kept"
