"""Starts the worker processes, watches them, restarts the dead or silent ones with backoff.

A worker is *dead* when its process exited, *silent* when no health report came for
`silent_timeout_s` (after a start-up grace period), e.g. a frozen step or a lost Zenoh session
(its liveliness token is recorded in `alive_token` for status only: a token that flaps while a
session reconnects is no reason to kill a worker that still reports).
Either way it is killed (SIGKILL if SIGTERM is ignored) and restarted after a backoff that
doubles up to `restart_backoff_max_s`, reset once the worker has been healthy for a while.
`poll(now)` is synchronous, cheap and never waits on a process (a killed one is reaped by later
polls); the service calls it from its event loop a few times a second.
"""
from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

from service.config import WorkersConfig

log = logging.getLogger(__name__)

STARTUP_GRACE_S = 30.0  # importing torch and opening Zenoh can take seconds on a loaded CPU
WITHHELD_ENV = ("OAVAT_SECRET",)   # environment variables the workers do not get


@dataclass
class WorkerProcess:
    name: str
    argv: list[str]
    proc: Optional[subprocess.Popen] = None
    started_at: float = 0.0
    last_health: Optional[float] = None
    alive_token: bool = False
    restarts: int = 0
    backoff_s: float = 0.0
    restart_at: Optional[float] = None
    state: str = "stopped"  # starting | running | restarting | stopped
    last_reason: str = ""
    history: list[str] = field(default_factory=list)


class Supervisor:
    def __init__(self, cfg: WorkersConfig, commands: dict[str, list[str]],
                 clock: Callable[[], float] = time.monotonic,
                 on_started: Optional[Callable[[str], None]] = None) -> None:
        self.cfg = cfg
        self.clock = clock
        self.on_started = on_started
        self.workers = {name: WorkerProcess(name, argv) for name, argv in commands.items()}
        # killed, not yet reaped: (name, process, when killed, whether its survival was logged)
        self._dying: list[tuple[str, subprocess.Popen, float, bool]] = []

    def _spawn(self, w: WorkerProcess, now: float) -> None:
        # the workers need no operator secret (one of them may run a user's tracker checkout)
        env = {k: v for k, v in os.environ.items() if k not in WITHHELD_ENV}
        w.proc = subprocess.Popen(w.argv, stdin=subprocess.DEVNULL, start_new_session=True, env=env)
        w.started_at, w.last_health, w.state, w.restart_at = now, None, "starting", None
        log.info("started worker %s (pid %d)", w.name, w.proc.pid)

    def start(self) -> None:
        now = self.clock()
        for w in self.workers.values():
            w.backoff_s = self.cfg.restart_backoff_s
            self._spawn(w, now)

    # -- observations (called from the event loop) --------------------------------------------
    def on_health(self, name: str, now: float) -> None:
        w = self.workers.get(name)
        if w is None:
            return
        w.last_health = now
        if w.state == "starting":
            w.state = "running"
            if self.on_started:
                self.on_started(name)
        if now - w.started_at > 10.0:
            w.backoff_s = self.cfg.restart_backoff_s  # healthy for a while: forget old failures

    def on_alive(self, name: str, alive: bool) -> None:
        w = self.workers.get(name)
        if w is not None:
            w.alive_token = alive

    # -- the check -----------------------------------------------------------------------------
    def _kill(self, w: WorkerProcess, now: float) -> None:
        """SIGKILL the worker's process group without waiting (this runs on the service's event
        loop): the process is reaped by later polls (``_reap``)."""
        if w.proc is None or w.proc.poll() is not None:
            return
        try:
            os.killpg(w.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        if w.proc.poll() is None:
            self._dying.append((w.name, w.proc, now, False))

    def _reap(self, now: float) -> None:
        """Collect killed processes that have exited; name once those still there after 2 s
        (e.g. stuck in a driver call: they die when it returns)."""
        still = []
        for name, proc, since, told in self._dying:
            if proc.poll() is not None:
                continue
            if not told and now - since > 2.0:
                log.error("worker %s (pid %d) did not die 2 s after SIGKILL", name, proc.pid)
                told = True
            still.append((name, proc, since, told))
        self._dying = still

    def _fail(self, w: WorkerProcess, reason: str, now: float) -> None:
        self._kill(w, now)
        w.state, w.last_reason = "restarting", reason
        w.restart_at = now + w.backoff_s
        w.history.append(f"{reason}; restart in {w.backoff_s:.1f} s")
        log.warning("worker %s: %s; restarting in %.1f s", w.name, reason, w.backoff_s)
        w.backoff_s = min(w.backoff_s * 2, self.cfg.restart_backoff_max_s)

    def poll(self, now: Optional[float] = None) -> None:
        """Check every worker once; restart the dead and silent. Never waits on a process."""
        now = self.clock() if now is None else now
        self._reap(now)
        for w in self.workers.values():
            if w.state == "stopped":
                continue
            if w.state == "restarting":
                if w.restart_at is not None and now >= w.restart_at:
                    w.restarts += 1
                    self._spawn(w, now)
                continue
            code = w.proc.poll() if w.proc else None
            if code is not None:
                self._fail(w, f"exited with code {code}", now)
            elif w.state == "running" and w.last_health is not None \
                    and now - w.last_health > self.cfg.silent_timeout_s:
                self._fail(w, f"silent for {now - w.last_health:.1f} s", now)
            elif w.state == "starting" and now - w.started_at > STARTUP_GRACE_S:
                self._fail(w, f"no health report {STARTUP_GRACE_S:.0f} s after start", now)

    def status(self) -> dict[str, str]:
        return {n: (w.state if w.state != "restarting" else f"restarting ({w.last_reason})")
                for n, w in self.workers.items()}

    def stop(self, timeout_s: Optional[float] = None) -> None:
        """SIGTERM every worker, wait up to `timeout_s` in all, SIGKILL the rest. Blocks."""
        timeout_s = self.cfg.stop_timeout_s if timeout_s is None else timeout_s
        for w in self.workers.values():
            w.state = "stopped"
            if w.proc is not None and w.proc.poll() is None:
                try:
                    os.killpg(w.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for w in self.workers.values():
            if w.proc is None:
                continue
            try:
                w.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("worker %s ignored SIGTERM; killing", w.name)
                self._kill(w, time.monotonic())
                try:
                    w.proc.wait(timeout=2.0)   # stop() blocks anyway (it runs off the event loop)
                except subprocess.TimeoutExpired:
                    log.error("worker %s (pid %d) did not die after SIGKILL", w.name, w.proc.pid)


def worker_command(module: str, vehicle: str, bus_args: list[str], extra: list[str]) -> list[str]:
    """argv that runs `python -m <module>` with the same interpreter as the service."""
    return [sys.executable, "-m", module, "--vehicle", vehicle, *bus_args, *extra]
