"""workers.runtime.WorkerRuntime on a real Zenoh session: one bad queued message fails alone."""
from __future__ import annotations

import threading
import time

from protocol.bus import BusConfig, open_session
from workers.runtime import Input, WorkerRuntime


class _Raw:
    def decode(self, buf: bytes) -> bytes:
        return bytes(buf)


class _Probe:
    """FIFO events echo to `out/<event>`; "bad" raises; every tick steps (and "boom" raises there)."""

    name, trigger = "probe", "tick"

    def __init__(self) -> None:
        self.events: list[bytes] = []

    def inputs(self, keys):
        return {"tick": Input("test/tick", _Raw()), "ev": Input("test/ev", _Raw(), policy="fifo")}

    def on_event(self, name, msg, now):
        self.events.append(msg)
        if msg == b"bad":
            raise ValueError("a malformed event")
        return [(f"test/out/{msg.decode()}", msg)]

    def step(self, trigger, latest, now):
        if trigger == b"boom":
            raise RuntimeError("a failing step")
        return [("test/out/step", trigger)]


def test_a_bad_event_loses_neither_the_events_behind_it_nor_the_step(loopback_endpoint):
    probe = _Probe()
    rt = WorkerRuntime(probe, "t", BusConfig(connect=(loopback_endpoint,)), connect_timeout_s=5.0)
    test = open_session(BusConfig(listen=(loopback_endpoint,)))
    got: list[str] = []
    seen = threading.Event()

    def on_out(sample) -> None:
        got.append(str(sample.key_expr))
        if "test/out/step" in got and "test/out/good-2" in got:
            seen.set()

    test.declare_subscriber("test/out/**", on_out)
    healthy = threading.Event()
    test.declare_subscriber(rt.keys.health("probe"), lambda sample: healthy.set())
    worker = threading.Thread(target=rt.run, daemon=True)
    worker.start()
    try:
        assert healthy.wait(20)                                  # its loop runs: subscribed and publishing
        with rt._lock:   # queue the three at once, as a burst between two loop turns would
            for m in (b"bad", b"good-1", b"good-2"):
                rt._queues["ev"].append(m)
        deadline = time.monotonic() + 20
        while not seen.is_set() and time.monotonic() < deadline:
            test.put("test/tick", b"go")                         # until the routes are up both ways
            seen.wait(0.2)
        assert seen.is_set(), got
        assert probe.events[:3] == [b"bad", b"good-1", b"good-2"]
        assert {"test/out/good-1", "test/out/good-2", "test/out/step"} <= set(got)
        assert rt._stats.errors == 1
        test.put("test/tick", b"boom")                           # a failing step: counted, the loop goes on
        for m in (b"good-3",):
            test.put("test/ev", m)
        deadline = time.monotonic() + 20
        while ("test/out/good-3" not in got or rt._stats.errors < 2) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "test/out/good-3" in got and worker.is_alive()
        assert rt._stats.errors == 2                             # the failing step was run, and counted
    finally:
        rt.stop()
        worker.join(5)
        test.close()
