"""One runtime shared by every worker process (dora-rs style: one loop per process).

    open the Zenoh session -> declare the liveliness token oavat/<vehicle>/alive/<name>
    -> subscribe (latest-wins slots, or FIFO queues for events that must not be lost)
    -> loop: wait for the trigger input, drain events into `logic.on_event`, call the pure
       `logic.step(trigger, latest, now)`, publish what it returns, report health.

Zenoh callbacks only decode and store (never block, never call back into Zenoh). The worker's
logic is a plain object tested without any of this (see tests/unit/workers).
"""
from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Protocol

import zenoh

from protocol import Health, Keys, encode
from protocol.bus import BusConfig, BusUnavailable, add_bus_args, bus_from_args, open_session

log = logging.getLogger(__name__)


class Decoder(Protocol):
    def decode(self, buf: bytes) -> Any: ...


@dataclass(frozen=True)
class Input:
    """A subscription: `key` on the bus, `decoder` to validate it, and its queueing policy.

    policy "latest": one slot, newer samples replace older ones (frames, states);
    policy "fifo": a bounded queue (`depth`), each message delivered to `on_event` (targets, resets).
    """

    key: str
    decoder: Decoder
    policy: str = "latest"
    depth: int = 64

    def __post_init__(self) -> None:
        if self.policy not in ("latest", "fifo"):
            raise ValueError(f"Input.policy must be 'latest' or 'fifo', got {self.policy!r}")


Output = tuple[str, Any]  # (key, protocol message or raw bytes)


class WorkerLogic(Protocol):
    """What a worker provides: its inputs, the name of the one that triggers a step, and `step`."""

    name: str
    trigger: str

    def inputs(self, keys: Keys) -> dict[str, Input]: ...

    def on_event(self, name: str, msg: Any, now: float) -> list[Output]: ...

    def step(self, trigger: Any, latest: dict[str, Any], now: float) -> list[Output]: ...

    # optional: request/reply endpoints, answered from the worker loop (never a Zenoh thread)
    # def queries(self, keys: Keys) -> dict[str, str]: ...
    # def on_query(self, name: str, payload: bytes, now: float) -> tuple[bool, bytes, list[Output]]: ...


class FrameNumbering:
    """Spots a restarted service: its frame numbers (``frame_seq``) start again from 1, so a
    worker that outlived it (a remote one) must forget what it remembers by frame number."""

    def __init__(self) -> None:
        self.last = -1

    def restarted(self, frame_seq: int) -> bool:
        """True when ``frame_seq`` is lower than the last one seen (frames arrive in order)."""
        back = frame_seq < self.last
        self.last = frame_seq
        return back


@dataclass
class _Stats:
    steps: int = 0
    errors: int = 0
    latencies_ms: deque = field(default_factory=lambda: deque(maxlen=512))
    window_start: float = field(default_factory=time.monotonic)
    window_steps: int = 0


class WorkerRuntime:
    """Runs one `WorkerLogic` on the bus until `stop()` (thread-safe) or a signal.

    `run()` blocks the calling thread. A step that raises is logged (with traceback, rate-limited),
    counted, and the loop goes on; the worker never dies from a bad input.
    """

    def __init__(self, logic: WorkerLogic, vehicle: str, bus: BusConfig,
                 health_period_s: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 connect_timeout_s: float = 0.0) -> None:
        """``connect_timeout_s``: keep trying to reach the router for this long at start (s)."""
        self.logic = logic
        self.keys = Keys(vehicle)
        self.bus = bus
        self.connect_timeout_s = connect_timeout_s
        self.health_period_s = health_period_s
        self.clock = clock
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._lock = threading.Lock()
        self._latest: dict[str, Any] = {}
        self._fresh: set[str] = set()
        self._queues: dict[str, deque] = {}
        self._queries: deque = deque(maxlen=16)
        self._stats = _Stats()
        self._seq = 0
        self._dropped_events = 0
        self._last_error_log = -1e9   # clock time of the last logged failure (rate limit)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()

    def _callback(self, name: str, inp: Input) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            msg = inp.decoder.decode(sample.payload.to_bytes())
            if msg is None:
                return
            with self._lock:
                if inp.policy == "latest":
                    self._latest[name] = msg
                    self._fresh.add(name)
                else:
                    q = self._queues[name]
                    if len(q) == q.maxlen:
                        self._dropped_events += 1
                    q.append(msg)
            self._wake.set()
        return on_sample

    def _query_callback(self, name: str) -> Callable[[zenoh.Query], None]:
        def on_query(query: zenoh.Query) -> None:
            if len(self._queries) >= (self._queries.maxlen or 0):
                # a full queue would silently drop the oldest request: refuse this one at once
                query.reply_err(b"busy: too many requests pending")
                query.drop()
                return
            self._queries.append((name, query))  # answered from the loop; held until then
            self._wake.set()
        return on_query

    def _answer(self, name: str, query: zenoh.Query, now: float) -> list[Output]:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            ok, reply, outputs = self.logic.on_query(name, payload, now)
        except Exception as exc:  # a bad request gets an error reply, never a dead worker
            log.exception("worker %s: query %s failed", self.logic.name, name)
            ok, reply, outputs = False, f"{type(exc).__name__}: {exc}".encode(), []
        try:
            if ok:
                query.reply(query.key_expr, reply)
            else:
                query.reply_err(reply)
        finally:
            query.drop()
        return outputs

    def _guarded(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)``, or None when it raises: a bad input must not kill the worker. Errors
        are counted (``Health.errors``) and logged at most every 5 s."""
        try:
            return fn(*args)
        except Exception:
            self._stats.errors += 1
            now = self.clock()
            if now - self._last_error_log > 5.0:
                log.exception("worker %s: %s failed (errors so far: %d)", self.logic.name, what, self._stats.errors)
                self._last_error_log = now
            return None

    def _publish(self, session: zenoh.Session, outputs: list[Output]) -> None:
        for key, msg in outputs:
            payload = msg if isinstance(msg, (bytes, bytearray, memoryview)) else encode(msg)
            session.put(key, bytes(payload))

    def _health(self, now: float) -> Health:
        st = self._stats
        lat = sorted(st.latencies_ms)
        span = max(now - st.window_start, 1e-6)
        rate = st.window_steps / span
        st.window_start, st.window_steps = now, 0
        self._seq += 1
        return Health(worker=self.logic.name, pid=os.getpid(), steps=st.steps, rate_hz=rate,
                      p50_ms=lat[len(lat) // 2] if lat else 0.0,
                      p99_ms=lat[min(len(lat) - 1, int(0.99 * len(lat)))] if lat else 0.0,
                      errors=st.errors, dropped=self._dropped_events, seq=self._seq, stamp=now)

    def run(self) -> None:
        inputs = self.logic.inputs(self.keys)
        if self.logic.trigger not in inputs:
            raise ValueError(f"worker {self.logic.name}: trigger {self.logic.trigger!r} is not an input")
        for name, inp in inputs.items():
            if inp.policy == "fifo":
                self._queues[name] = deque(maxlen=inp.depth)
        session = open_session(self.bus, retry_s=self.connect_timeout_s)
        try:
            token = session.liveliness().declare_token(self.keys.alive(self.logic.name))
            subs = [session.declare_subscriber(inp.key, self._callback(name, inp))
                    for name, inp in inputs.items()]
            queries = getattr(self.logic, "queries", lambda keys: {})(self.keys)
            for qname, qkey in queries.items():
                subs.append(session.declare_queryable(qkey, self._query_callback(qname)))
            log.info("worker %s up (pid %d) on %s", self.logic.name, os.getpid(), self.keys.vehicle)
            next_health = self.clock()
            parent = os.getppid()
            while not self._stop.is_set():
                if os.getppid() != parent:  # the supervisor died: never outlive it
                    log.warning("worker %s: parent process gone, stopping", self.logic.name)
                    break
                self._wake.wait(timeout=0.1)
                self._wake.clear()
                now = self.clock()
                with self._lock:
                    events = [(n, q.popleft()) for n, q in self._queues.items() for _ in range(len(q))]
                    pending_queries = [self._queries.popleft() for _ in range(len(self._queries))]
                    trigger = self._latest.get(self.logic.trigger) if self.logic.trigger in self._fresh else None
                    self._fresh.discard(self.logic.trigger)
                    latest = dict(self._latest)
                # each query, each queued event and the step fail alone: one bad message loses
                # neither the others queued behind it nor what was already answered
                outputs: list[Output] = []
                for qname, query in pending_queries:
                    outputs += self._guarded(f"query {qname}", self._answer, qname, query, now) or []
                for name, msg in events:
                    outputs += self._guarded(f"event {name}", self.logic.on_event, name, msg, now) or []
                if trigger is not None:
                    t0 = time.perf_counter()
                    stepped = self._guarded("step", self.logic.step, trigger, latest, now)
                    if stepped is not None:
                        outputs += stepped
                        self._stats.steps += 1
                        self._stats.window_steps += 1
                        self._stats.latencies_ms.append((time.perf_counter() - t0) * 1e3)
                self._guarded("publish", self._publish, session, outputs)
                if now >= next_health:
                    session.put(self.keys.health(self.logic.name), encode(self._health(now)))
                    next_health = now + self.health_period_s
            for sub in subs:
                sub.undeclare()
            token.undeclare()
        finally:
            session.close()
            log.info("worker %s stopped", self.logic.name)


def worker_main(make_logic: Callable[[argparse.Namespace], WorkerLogic],
                add_args: Optional[Callable[[argparse.ArgumentParser], None]] = None,
                argv: Optional[list[str]] = None) -> int:
    """Entry point shared by `python -m workers.<name>`: parse args, install signal handlers, run."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--vehicle", default="tello")
    parser.add_argument("--log-level", default=os.environ.get("OAVAT_LOG_LEVEL", "INFO"))
    add_bus_args(parser)
    if add_args:
        add_args(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(process)d %(name)s %(levelname)s %(message)s")
    try:
        logic = make_logic(args)  # loads models and weights: what is missing is said here, once
    except (ValueError, OSError, RuntimeError, ImportError) as exc:
        logging.getLogger(__name__).error("cannot start: %s: %s", type(exc).__name__, exc)
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    runtime = WorkerRuntime(logic, args.vehicle, bus_from_args(args), connect_timeout_s=args.connect_timeout)

    def on_signal(signum, _frame):  # second signal: default action (hard kill)
        signal.signal(signum, signal.SIG_DFL)
        runtime.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        runtime.run()
    except BusUnavailable as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0
