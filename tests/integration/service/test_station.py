"""The real service with real worker processes on loopback Zenoh, the simulator as the drone.

Covers: the operator interface with and without a valid credential, setting the target, the
hot loop commanding at frame rate, a worker killed with SIGKILL mid-run (the service never
stops commanding, hovers while the track state is stale, and the supervisor restarts the
worker), malformed messages on the bus, and a clean staged stop with no process left behind.
"""
from __future__ import annotations

import asyncio
import os
import signal
import time

import msgspec
import pytest
from asyncwait import wait_for

from protocol import MessageDecoder, OperatorReply, encode
from protocol.auth import make_request
from protocol.bus import BusConfig, free_tcp_port, open_session
from service.config import load_config
from service.daemon import assemble
from service.operator_client import request
from service.sim_drone import reference_cutout

pytestmark = pytest.mark.slow
SECRET = "station-test-secret-0123"


def _cfg(**extra):
    ov = {"listen": f"tcp/127.0.0.1:{free_tcp_port()}", "source.kind": "sim", "source.fps": 15,
          "source.sim_map": "simple_room", "operator.secret": SECRET, "auto_arm": True,
          "workers.enabled": "detection,tracking"}
    ov.update(extra)
    return load_config(env={}, overrides=ov)


def test_station_with_workers_survives_sigkill_and_refuses_bad_credentials():
    async def scenario():
        cfg = _cfg()
        asm = assemble(cfg)
        st, sup = asm.station, asm.station.supervisor
        bus = BusConfig(mode="client", connect=cfg.worker_endpoints())
        sources: list[tuple[float, str, str]] = []
        flown: list = []

        def on_command(msg, action):
            sources.append((time.monotonic(), msg.source, msg.reason))
            flown.append(msg.flown)
        st.on_command = on_command
        await st.start()
        try:
            await wait_for(lambda: all(w.state == "running" for w in sup.workers.values()), 60, "workers up")
            ref = reference_cutout(asm.sim_drone.world)
            # no credential / wrong secret: refused, nothing changes
            bad = await asyncio.to_thread(request, bus, cfg.vehicle, "set_target", "wrong-secret", ref, 20.0)
            assert bad is not None and not bad.ok and "bad credential" in bad.message
            assert st.status()["target_set"] == "False"
            # a malformed operator payload gets an error reply, not a crash
            s = await asyncio.to_thread(open_session, bus)
            try:
                replies = await asyncio.to_thread(lambda: list(s.get(st.keys.operator("arm"), payload=b"\x00junk", timeout=10)))
                got = [MessageDecoder(OperatorReply).decode(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
                assert got and not got[0].ok and got[0].message == "malformed operator request", got
                # garbage on the result streams is dropped and counted
                for key in (st.keys.track_state, st.keys.plan_path):
                    s.put(key, b"not a message")
                s.put(st.keys.track_state, encode(msgspec.structs.replace(
                    make_request("status", SECRET), v=99)))
            finally:
                s.close()
            good = await asyncio.to_thread(request, bus, cfg.vehicle, "set_target", SECRET, ref, 30.0)
            assert good is not None and good.ok, good
            status = await asyncio.to_thread(request, bus, cfg.vehicle, "status", SECRET, b"", 10.0)
            assert status.ok and status.status["target_set"] == "True"
            await asyncio.to_thread(asm.start_source)
            await wait_for(lambda: any(src == "track" for _, src, _ in sources), 30, "tracking commands")
            assert st._decoders["track"].total >= 2
            # every command carries what the simulated drone reported flying (the tracking
            # worker dead-reckons on it)
            assert all(f is not None and len(f) == 4 for f in flown)

            # SIGKILL the tracking worker mid-run
            victim = sup.workers["tracking"]
            old_pid = victim.proc.pid
            n_before, frames_at_kill = len(sources), st.frames
            t_kill = time.monotonic()
            os.kill(old_pid, signal.SIGKILL)
            await wait_for(lambda: victim.proc is not None and victim.proc.pid != old_pid, 15, "restart")
            await wait_for(lambda: victim.state == "running", 60, "restarted worker healthy")
            await wait_for(lambda: any(t > time.monotonic() - 1 and src == "track" for t, src, _ in sources[-5:]),
                        30, "tracking again after restart")
            after = [s for s in sources[n_before:] if s[0] > t_kill]
            frames_after = st.frames - frames_at_kill
            # it never stopped commanding: a command for every frame that arrived (counted against
            # the frames the station received, not the nominal 15 FPS a loaded machine may miss;
            # up to two in flight across the snapshots)
            assert len(after) >= frames_after - 2, (len(after), frames_after)
            gaps = [b[0] - a[0] for a, b in zip(after, after[1:])]
            assert max(gaps) < 1.0, f"command gap {max(gaps):.2f} s"
            assert any(src == "hover" and "stale" in reason for _, src, reason in after), "hovered while stale"
            assert victim.restarts >= 1
            assert any(any(abs(v) > 1e-3 for v in f) for f in flown), "the drone flew, and said so"
        finally:
            await asyncio.to_thread(asm.stop_source)
            await st.stop()
        pids = [w.proc.pid for w in sup.workers.values() if w.proc]
        for pid in pids:
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)
        assert st.lifecycle.value == "stopped"

    asyncio.run(scenario())
