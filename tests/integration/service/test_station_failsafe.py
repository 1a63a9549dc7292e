"""The service's fail-safes when its own parts fail: a result that breaks the merge, a landing
the vehicle does not confirm, a stop while flying. The real station and its simulated drone, no
workers (their results are injected the way the Zenoh callbacks hand them over)."""
from __future__ import annotations

import asyncio
import contextlib
import time

import numpy as np
import pytest
from asyncwait import wait_for

from protocol import TrackState
from protocol.bus import free_tcp_port
from service.config import load_config
from service.daemon import assemble

pytestmark = pytest.mark.slow


def _cfg():
    return load_config(env={}, overrides={
        "listen": f"tcp/127.0.0.1:{free_tcp_port()}", "source.kind": "sim", "source.fps": 15,
        "source.sim_map": "simple_room", "operator.secret": "unit-test-secret-0123", "auto_arm": True, "workers.enabled": ""})


def test_a_broken_merge_and_a_failed_landing_leave_the_watchdog_landing_the_drone():
    async def scenario():
        asm = assemble(_cfg())
        st, drone = asm.station, asm.sim_drone
        sent: list[tuple[float, str, str, tuple]] = []
        st.on_command = lambda msg, action: sent.append((time.monotonic(), msg.source, msg.reason, msg.rc))
        lands: list[float] = []
        real_land = drone.land

        def flaky_land():  # the first landing is never confirmed (djitellopy gave up)
            lands.append(time.monotonic())
            if len(lands) == 1:
                raise RuntimeError("no answer to 'land'")
            real_land()
        drone.land = flaky_land
        await st.start()
        try:
            await asyncio.to_thread(asm.start_source)
            await wait_for(lambda: drone.flying, 20, "take-off")
            # a result the controller cannot digest: the merge drops it and hovers, every frame
            # is still commanded, and the watchdog lives on
            st.merger.controller.act = lambda *a, **k: (_ for _ in ()).throw(ValueError("bad box"))
            st._on_track(TrackState(phase="track", frame_width=160, frame_height=120, box=(80.0, 60.0, 10.0, 30.0),
                                    frame_seq=st._seq))
            await wait_for(lambda: any("merge failed" in r for _, _, r, _ in sent), 10, "merge failure seen")
            watchdog = next(t for t in st._tasks if t.get_name() == "watchdog")
            # video stops: hover, then land; the first landing fails, the watchdog tries again
            t_stop = time.monotonic()             # before: the last frame comes no earlier than this
            await asyncio.to_thread(asm.stop_source)
            await wait_for(lambda: len(lands) >= 2 and not drone.flying, 20, "landed on the second try")
            assert lands[0] - t_stop > 2.5        # land_after_no_video_s = 3 s after the last frame
            assert not watchdog.done()
            # nothing but zeros went out once the landing began
            assert all(rc == (0, 0, 0, 0) for t, _, _, rc in sent if t >= lands[0])
        finally:
            await st.stop()
        assert st.lifecycle.value == "stopped"

    asyncio.run(scenario())


@contextlib.asynccontextmanager
async def _flying_station():
    """The station with its simulated drone, started, auto-armed and flying; stopped on exit."""
    asm = assemble(_cfg())
    st, drone = asm.station, asm.sim_drone
    await st.start()
    await asyncio.to_thread(asm.start_source)
    try:
        await wait_for(lambda: drone.flying, 20, "take-off")
        yield st, drone
    finally:
        await asyncio.to_thread(asm.stop_source)
        await st.stop()


def test_stopping_while_flying_hovers_and_lands_before_anything_else_goes_out():
    async def scenario():
        async with _flying_station() as (st, drone):
            st._on_track(TrackState(phase="track", frame_width=160, frame_height=120, box=(150.0, 60.0, 10.0, 30.0),
                                    frame_seq=st._seq))
            sent: list[str] = []
            st.on_command = lambda msg, action: sent.append(msg.source)
            await st.stop()   # video still flowing, a track state asking to turn
            assert not drone.flying and sent == []
            assert np.all(drone._action == 0)

    asyncio.run(scenario())


def test_a_stopping_station_refuses_operator_commands_but_answers_status():
    from protocol.auth import make_request

    async def scenario():
        async with _flying_station() as (st, drone):
            stopping = asyncio.get_running_loop().create_task(st.stop())
            await asyncio.sleep(0)            # stop() has begun: hover, then land
            assert st.lifecycle.value == "stopping"
            for op in ("arm", "takeoff", "land"):
                reply = await st._dispatch(make_request(op, "s"))
                assert not reply.ok and "refused" in reply.message
            status = await st._dispatch(make_request("status", "s"))
            assert status.ok
            await stopping
            assert not drone.flying
            reply = await st._dispatch(make_request("takeoff", "s"))   # stopped: still refused
            assert not reply.ok and not drone.flying

    asyncio.run(scenario())


def test_the_watchdog_does_not_restart_workers_while_the_station_stops():
    from service.app import Lifecycle

    class _Supervisor:   # what the watchdog calls; counts the polls
        polls = 0

        def poll(self):
            self.polls += 1

    async def scenario():
        asm = assemble(_cfg())
        st = asm.station
        await st.start()
        try:
            st.supervisor = sup = _Supervisor()
            await wait_for(lambda: sup.polls >= 2, 5, "polled while running")
            st.lifecycle = Lifecycle.STOPPING   # as stop() sets it before hovering and landing
            polls = sup.polls
            await asyncio.sleep(0.5)
            assert sup.polls == polls
        finally:
            st.lifecycle = Lifecycle.RUNNING
            st.supervisor = None
            await st.stop()

    asyncio.run(scenario())
