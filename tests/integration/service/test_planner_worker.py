"""The planner worker as a real process on the bus: it plans when the track state says PLAN,
the service follows the path, and when the worker is SIGKILLed mid-plan the service keeps
commanding (hovering once the path is stale), the supervisor restarts it and planning resumes.

The track states are published by the test (standing in for the tracking worker) so the PLAN
phase can be entered on purpose."""
from __future__ import annotations

import asyncio
import os
import signal
import threading
import time

import pytest
from asyncwait import wait_for

from protocol import FrameDecoder, TrackState, encode
from protocol.bus import BusConfig, free_tcp_port, open_session
from service.config import load_config
from service.daemon import assemble
from workers.planner import DEFAULT_CHECKPOINT

pytestmark = pytest.mark.slow


def test_planner_worker_killed_mid_plan():
    checkpoint = "" if DEFAULT_CHECKPOINT.is_file() else "straight"

    async def scenario():
        cfg = load_config(env={}, overrides={
            "listen": f"tcp/127.0.0.1:{free_tcp_port()}", "source.kind": "sim", "source.fps": 15,
            "source.sim_map": "occlusion_single", "auto_arm": True, "workers.enabled": "planner",
            "workers.planner_checkpoint": checkpoint, "merge.plan_timeout_s": 1.0})
        asm = assemble(cfg)
        st = asm.station
        sources: list[tuple[float, str, str]] = []
        st.on_command = lambda msg, action: sources.append((time.monotonic(), msg.source, msg.reason))
        await st.start()
        stop = threading.Event()
        session = open_session(BusConfig(mode="client", connect=cfg.worker_endpoints()))

        def fake_tracker():  # PLAN phase on every frame, with a predicted box right of centre
            dec = FrameDecoder()
            latest = [None]
            session.declare_subscriber(st.keys.frame, lambda s: latest.__setitem__(0, s.payload.to_bytes()))
            last = -1
            while not stop.wait(0.02):
                got = dec.decode(latest[0]) if latest[0] is not None else None
                if got is None or got[0].frame_seq == last:
                    continue
                last = got[0].frame_seq
                session.put(st.keys.track_state, encode(TrackState(
                    phase="plan", frame_width=got[0].width, frame_height=got[0].height, box=(110.0, 60.0, 12.0, 36.0),
                    kalman=(110.0, 60.0, 12.0, 36.0, 0, 0, 0, 0), lost_frames=20, frame_seq=last)))

        t = threading.Thread(target=fake_tracker, daemon=True)
        try:
            w = st.supervisor.workers["planner"]
            await wait_for(lambda: w.state == "running", 60, "planner up")
            await asyncio.to_thread(asm.start_source)
            t.start()
            await wait_for(lambda: any(s == "plan" for _, s, _ in sources), 30, "following a plan")
            os.kill(w.proc.pid, signal.SIGKILL)
            t_kill = time.monotonic()
            await wait_for(lambda: w.restarts >= 1 and w.state == "running", 60, "planner restarted")
            await wait_for(lambda: any(tt > time.monotonic() - 0.5 and s == "plan" for tt, s, _ in sources[-10:]),
                        30, "planning again")
            after = [x for x in sources if x[0] > t_kill]
            gaps = [b[0] - a[0] for a, b in zip(after, after[1:])]
            assert max(gaps) < 1.0, "the hot loop kept commanding while the planner was dead"
            assert any(s == "hover" for _, s, _ in after), "hovered once the path went stale"
        finally:
            stop.set()
            t.join(timeout=2) if t.is_alive() else None
            session.close()
            await asyncio.to_thread(asm.stop_source)
            await st.stop()

    asyncio.run(scenario())
