"""The ground-station service: the 35 FPS hot loop, the Zenoh fan-out and the life cycle.

Threads and loops:
- video sources and the H.264 decoder run in their own threads and hand each decoded frame to
  `submit_frame()` (thread-safe), which schedules `_on_frame` on the asyncio loop;
- Zenoh callbacks (worker results, liveliness, operator queries) only decode and schedule work
  on the loop; they never block;
- everything that may block for long (take-off, landing, forwarding a target image to the
  detection worker) runs in `asyncio.to_thread`, so the hot loop keeps commanding.

Per frame, `_on_frame` does: record the arrival, downscale for the workers, publish the frame
(latest wins, dropped under congestion), ask the merge for a command (extrapolated track state
or active plan; hover when stale), send it to the vehicle, publish it (never dropped).
"""
from __future__ import annotations

import asyncio
import enum
import logging
import signal
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Optional

import cv2
import numpy as np
import zenoh

from protocol import (
    CategoryLabels, FrameHeader, Health, Keys, MessageDecoder, OperatorReply, OperatorRequest,
    PlannedPath, Telemetry, TrackState, VelocityCommand, encode, encode_frame,
)
from protocol.auth import RequestVerifier, sign_reply
from protocol.bus import BusConfig, open_session
from service.config import ServiceConfig
from service.merge import BoxController, Command, CommandMerger, PathTracker
from service.rc import rc_to_action
from service.supervisor import Supervisor
from service.vehicle import Vehicle

log = logging.getLogger(__name__)


class Lifecycle(str, enum.Enum):
    STARTING = "starting"
    RUNNING = "running"
    STOPPING = "stopping"
    STOPPED = "stopped"


def percentile(values: list[float], q: float) -> float:
    if not values:
        return 0.0
    s = sorted(values)
    return float(s[min(len(s) - 1, int(round(q / 100.0 * (len(s) - 1))))])


class GroundStation:
    """One vehicle's service. `await start()`, then frames via `submit_frame`, `await stop()`."""

    def __init__(self, cfg: ServiceConfig, vehicle: Vehicle, controller: BoxController,
                 follower: Optional[PathTracker] = None, supervisor: Optional[Supervisor] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.keys = Keys(cfg.vehicle)
        self.vehicle = vehicle
        self.supervisor = supervisor
        self.clock = clock
        self.merger = CommandMerger(cfg.merge, controller, follower)
        self.lifecycle = Lifecycle.STOPPED
        self.armed = cfg.auto_arm
        self.session: Optional[zenoh.Session] = None
        self.loop: Optional[asyncio.AbstractEventLoop] = None
        self._tasks: set[asyncio.Task] = set()
        self._entities: list[Any] = []
        self._verifier = RequestVerifier(cfg.operator.secret, cfg.operator.max_clock_skew_s, vehicle=cfg.vehicle)
        self._target_image: Optional[bytes] = (
            Path(cfg.reference_image).read_bytes() if cfg.reference_image else None)
        self._landing = False
        self._vehicle_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vehicle")
        self._land_task: Optional[asyncio.Task] = None
        self._seq = 0
        self._cmd_seq = 0
        self._last_command_at = -1e9
        self.last_command: Optional[VelocityCommand] = None
        self.frames = 0
        self.commands = 0
        self.commands_by_source: dict[str, int] = {}
        self.phase_counts: dict[str, int] = {}
        self.latencies_ms: deque[float] = deque(maxlen=20000)
        self.frame_times: deque[float] = deque(maxlen=256)
        self.command_times: deque[float] = deque(maxlen=256)
        self.worker_health: dict[str, tuple[Health, float]] = {}  # name -> (last report, arrival)
        self.on_command: Optional[Callable[[VelocityCommand, np.ndarray], None]] = None
        self._decoders = {
            "track": MessageDecoder(TrackState), "plan": MessageDecoder(PlannedPath),
            "health": MessageDecoder(Health), "op": MessageDecoder(OperatorRequest),
        }
        self._stop_event: Optional[asyncio.Event] = None
        self._events: deque[str] = deque(maxlen=64)

    # -- life cycle ------------------------------------------------------------------------------
    async def start(self) -> None:
        self.lifecycle = Lifecycle.STARTING
        self.loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        bus = BusConfig(mode=self.cfg.bus_mode, listen=self.cfg.listen_endpoints(), connect=self.cfg.connect,
                        config_file=self.cfg.zenoh_config)
        self.session = await asyncio.to_thread(open_session, bus)
        s, k = self.session, self.keys
        self._frame_pub = s.declare_publisher(k.frame, congestion_control=zenoh.CongestionControl.DROP,
                                              priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
        self._labels_pub = s.declare_publisher(k.labels, congestion_control=zenoh.CongestionControl.DROP,
                                               priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
        self._cmd_pub = s.declare_publisher(k.cmd_velocity, congestion_control=zenoh.CongestionControl.BLOCK,
                                            priority=zenoh.Priority.REAL_TIME, express=True)
        self._entities += [
            self._frame_pub, self._labels_pub, self._cmd_pub,
            s.declare_subscriber(k.track_state, self._from_zenoh("track", self._on_track)),
            s.declare_subscriber(k.plan_path, self._from_zenoh("plan", self.merger.on_plan)),
            s.declare_subscriber(k.health_all, self._from_zenoh("health", self._on_health)),
            s.liveliness().declare_subscriber(k.alive_all, self._on_liveliness, history=True),
            s.declare_queryable(k.operator_all, self._on_query),
        ]
        if self.supervisor is not None:
            self.supervisor.on_started = self._on_worker_started
            self.supervisor.start()
        self._spawn(self._telemetry_loop(), "telemetry")
        self._spawn(self._watchdog_loop(), "watchdog")
        self.lifecycle = Lifecycle.RUNNING
        log.info("service %s running", self.cfg.vehicle)
        if self.cfg.auto_arm:
            self._spawn(self._auto_takeoff(), "auto-takeoff")

    def install_signal_handlers(self) -> None:
        """SIGINT/SIGTERM start a staged stop; the handlers remove themselves, so a second
        signal gets the default action (hard kill)."""
        assert self.loop is not None
        for sig in (signal.SIGINT, signal.SIGTERM):
            self.loop.add_signal_handler(sig, self._signal_stop, sig)

    def _signal_stop(self, sig: int) -> None:
        log.info("received %s: stopping", signal.Signals(sig).name)
        assert self.loop is not None
        for s in (signal.SIGINT, signal.SIGTERM):
            self.loop.remove_signal_handler(s)
        self.request_stop()

    def request_stop(self) -> None:
        if self._stop_event is not None:
            self._stop_event.set()

    async def wait_stopped(self) -> None:
        assert self._stop_event is not None
        await self._stop_event.wait()

    async def stop(self) -> None:
        """Staged: hover, land if flying (<= 8 s), stop workers, close Zenoh."""
        if self.lifecycle in (Lifecycle.STOPPING, Lifecycle.STOPPED):
            return
        self.lifecycle = Lifecycle.STOPPING
        try:
            self.vehicle.send_velocity(np.zeros(4))
        except Exception as exc:
            log.warning("hover on stop failed: %s", exc)
        if self.vehicle.flying:
            try:
                landed = await asyncio.wait_for(self._land("service stopping"), timeout=8.0)
            except Exception as exc:
                log.error("landing on stop failed (%s); vehicle may still be flying", type(exc).__name__)
            else:
                if not landed:
                    log.error("landing on stop failed; vehicle may still be flying")
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self.supervisor is not None:
            await asyncio.to_thread(self.supervisor.stop)
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception:
                pass
        self._entities.clear()
        if self.session is not None:
            await asyncio.to_thread(self.session.close)
            self.session = None
        self.vehicle.close()
        # a landing still running on the vehicle thread (past the 8 s above) ends before the source
        # closes the link, which would otherwise land a second time over the same reply socket
        await asyncio.to_thread(self._vehicle_thread.shutdown, True)
        self.lifecycle = Lifecycle.STOPPED
        log.info("service stopped: %d frames, %d commands", self.frames, self.commands)

    def _spawn(self, coro, name: str) -> asyncio.Task:
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.error("task %s failed", task.get_name(), exc_info=task.exception())

    # -- frames: the hot loop ---------------------------------------------------------------------
    def submit_frame(self, rgb: np.ndarray, arrival: float, labels: Optional[np.ndarray] = None) -> None:
        """Thread-safe: hand a decoded RGB frame (H, W, 3) uint8 that arrived at `arrival`."""
        if self.loop is None or self.lifecycle != Lifecycle.RUNNING:
            return
        self.loop.call_soon_threadsafe(self._on_frame, rgb, arrival, labels)

    def _on_frame(self, rgb: np.ndarray, arrival: float, labels: Optional[np.ndarray]) -> None:
        if self.lifecycle != Lifecycle.RUNNING:
            return
        self._seq += 1
        seq = self._seq
        self.frames += 1
        self.frame_times.append(arrival)
        self.merger.on_frame(seq, arrival)
        small = rgb
        h, w = rgb.shape[:2]
        if w > self.cfg.workers.frame_width:
            scale = self.cfg.workers.frame_width / w
            small = cv2.resize(rgb, (self.cfg.workers.frame_width, int(round(h * scale))),
                               interpolation=cv2.INTER_AREA)
        sh, sw = small.shape[:2]
        header = FrameHeader(vehicle=self.cfg.vehicle, wall=time.time(), width=sw, height=sh,
                             scale=sw / w, seq=seq, stamp=arrival, frame_seq=seq)
        self._frame_pub.put(encode_frame(header, small))
        if labels is not None:
            if labels.shape[:2] != (sh, sw):
                labels = cv2.resize(labels, (sw, sh), interpolation=cv2.INTER_NEAREST)
            self._labels_pub.put(encode(CategoryLabels(width=sw, height=sh, data=labels.tobytes(),
                                                       seq=seq, stamp=arrival, frame_seq=seq)))
        self._send(self.merger.command(self.clock()), arrival)

    def _send(self, cmd: Command, arrival: Optional[float]) -> None:
        if self.lifecycle != Lifecycle.RUNNING:
            return  # stop() hovers and lands by itself; no tracking command may go out meanwhile
        source, action, reason = cmd.source, cmd.action, cmd.reason
        if (source == "land" and self.vehicle.flying and not self._landing
                and (self._land_task is None or self._land_task.done())):
            self._land_task = self._spawn(self._land(reason), "watchdog-land")  # one at a time
        if self._landing:  # while the drone lands nothing else is commanded
            source, action, reason = "land", np.zeros(4), "landing"
        if not self.vehicle.flying:
            source, action = ("idle" if source in ("track", "plan") else source), np.zeros(4)
        rc = (0, 0, 0, 0)
        try:
            if self.vehicle.flying and not self._landing:
                rc = self.vehicle.send_velocity(action)
        except Exception as exc:
            log.error("sending the command failed: %s", exc)
        flown = None
        try:
            m = self.vehicle.motion()
            if m is not None and np.all(np.isfinite(m)) and np.shape(m) == (4,):
                flown = tuple(float(v) for v in m)
        except Exception as exc:   # telemetry is a hint for the dead reckoning, never a reason to stop
            log.warning("reading the vehicle's motion failed: %s", exc)
        # the merge's path follower dead-reckons on what is flown: the telemetry, else what was sent
        self.merger.on_motion(flown if flown is not None else
                              (rc_to_action(rc, self.cfg.rc) if self.vehicle.flying else np.zeros(4)))
        now = self.clock()
        self._cmd_seq += 1
        msg = VelocityCommand(v_forward=float(action[0]), v_lateral=float(action[1]),
                              v_vertical=float(action[2]), yaw_rate=float(action[3]), source=source,
                              rc=rc, reason=reason, seq=self._cmd_seq, stamp=now, frame_seq=cmd.frame_seq,
                              flown=flown)
        self._cmd_pub.put(encode(msg))
        self.last_command = msg
        self._last_command_at = now
        self.commands += 1
        self.command_times.append(now)
        self.commands_by_source[source] = self.commands_by_source.get(source, 0) + 1
        phase = self.merger.track.phase if self.merger.track is not None else "none"
        self.phase_counts[phase] = self.phase_counts.get(phase, 0) + 1
        if arrival is not None:
            self.latencies_ms.append((now - arrival) * 1e3)
        if self.on_command is not None:
            self.on_command(msg, action)

    async def _watchdog_loop(self) -> None:
        """Without frames the hot loop does not run: keep commanding (hover, then land) at 10 Hz."""
        while True:
            await asyncio.sleep(0.1)
            try:  # this loop is the fail-safe: nothing that goes wrong in one round may end it
                if self.clock() - self._last_command_at > 0.15:
                    self._send(self.merger.command(self.clock()), None)
                # not while stopping: workers that end then (a signal to the whole process group,
                # or the stop itself) must not be restarted in the middle of the landing
                if self.supervisor is not None and self.lifecycle is not Lifecycle.STOPPING:
                    self.supervisor.poll()
            except Exception:
                log.exception("watchdog round failed (the watchdog keeps running)")

    # -- Zenoh inputs -------------------------------------------------------------------------------
    def _from_zenoh(self, name: str, handler: Callable[[Any], None]) -> Callable[[zenoh.Sample], None]:
        decoder = self._decoders[name]

        def callback(sample: zenoh.Sample) -> None:
            msg = decoder.decode(sample.payload.to_bytes())
            if msg is not None and self.loop is not None and not self.loop.is_closed():
                self.loop.call_soon_threadsafe(handler, msg)
        return callback

    def _on_track(self, state: TrackState) -> None:
        self.merger.on_track(state)
        for event in state.events:
            self._events.append(f"frame {state.frame_seq}: {event}")
            log.info("tracking: %s (frame %d)", event, state.frame_seq)

    def _on_health(self, health: Health) -> None:
        self.worker_health[health.worker] = (health, self.clock())
        if self.supervisor is not None:
            self.supervisor.on_health(health.worker, self.clock())

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        alive = sample.kind == zenoh.SampleKind.PUT
        if self.loop is not None and not self.loop.is_closed():
            self.loop.call_soon_threadsafe(self._on_alive, name, alive)

    def _on_alive(self, name: str, alive: bool) -> None:
        log.info("worker %s %s", name, "is alive" if alive else "went away")
        if self.supervisor is not None:
            self.supervisor.on_alive(name, alive)
        elif alive:
            # remote workers (nothing supervised here): a detection worker that (re)appears gets
            # the target again, as a supervised one does when it is restarted
            self._on_worker_started(name)

    def _on_worker_started(self, name: str) -> None:
        """A (re)started detection worker gets the current target again (the configured one
        at start, or the last one an operator set)."""
        if name == "detection" and self._target_image is not None:
            self._spawn(self._resend_target(self._target_image), "resend-target")

    async def _resend_target(self, image: bytes) -> None:
        ok, message = await self._forward_target(image)
        (log.info if ok else log.error)("target sent to the detection worker: %s", message)

    # -- operator -----------------------------------------------------------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        if self.loop is None or self.loop.is_closed():
            query.drop()
            return
        self.loop.call_soon_threadsafe(lambda: self._spawn(self._handle_query(query), "operator"))

    async def _handle_query(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            req = self._decoders["op"].decode(payload)
            if req is None:
                reply = OperatorReply(request_id="", ok=False, message="malformed operator request")
            else:
                refused = self._verifier.verify(req)
                if refused is not None:
                    log.warning("operator request %s refused: %s", req.op, refused)
                    reply = OperatorReply(request_id=req.request_id, ok=False, message=f"refused: {refused}")
                else:
                    reply = await self._dispatch(req)
                # signed, so that a client can tell the service's answer from anyone else's
                reply = sign_reply(reply, req.nonce, self.cfg.operator.secret)
            query.reply(query.key_expr, encode(reply))
        except Exception:
            log.exception("operator query failed")
            query.reply_err(b"operator request failed in the service (see its log)")
        finally:
            query.drop()

    async def _dispatch(self, req: OperatorRequest) -> OperatorReply:
        op, rid = req.op, req.request_id
        log.info("operator: %s", op)
        if op == "status":
            return OperatorReply(request_id=rid, ok=True, status=self.status())
        if self.lifecycle != Lifecycle.RUNNING and op != "estop":
            # starting or stopping: nothing may take off (or arm) a drone the station will not
            # command; the emergency stop is always obeyed
            return OperatorReply(request_id=rid, ok=False, message=f"service {self.lifecycle.value}: {op} refused")
        if op == "set_target":
            ok, message = await self._forward_target(req.payload)
            if ok:
                self._target_image = req.payload
            return OperatorReply(request_id=rid, ok=ok, message=message)
        if op == "arm":
            self.armed = True
            return OperatorReply(request_id=rid, ok=True, message="armed")
        if op == "disarm":
            if self.vehicle.flying:
                return OperatorReply(request_id=rid, ok=False, message="land first")
            self.armed = False
            return OperatorReply(request_id=rid, ok=True, message="disarmed")
        if op == "takeoff":
            if not self.armed:
                return OperatorReply(request_id=rid, ok=False, message="not armed")
            await self._takeoff()
            return OperatorReply(request_id=rid, ok=self.vehicle.flying, message="flying" if self.vehicle.flying else "take-off failed")
        if op == "land":
            if not self.vehicle.flying:
                return OperatorReply(request_id=rid, ok=True, message="not flying")
            landed = await self._land("operator")
            return OperatorReply(request_id=rid, ok=landed,
                                 message="landed" if landed else "landing failed: still flying, hovering (retrying)")
        if op == "estop":
            self.vehicle.emergency()
            self.armed = False
            return OperatorReply(request_id=rid, ok=True, message="emergency stop: motors off")
        return OperatorReply(request_id=rid, ok=False, message=f"unknown op {op!r}")

    async def _forward_target(self, image: bytes) -> tuple[bool, str]:
        """Ask the detection worker to build the prototype from a reference image (blocks a thread)."""
        assert self.session is not None
        session, key = self.session, self.keys.target

        def ask() -> tuple[bool, str]:
            deadline = time.monotonic() + 30.0  # a (re)starting worker needs a few seconds
            while True:
                for reply in session.get(key, payload=image, timeout=30.0):
                    if reply.ok is not None:
                        return True, reply.ok.payload.to_bytes().decode(errors="replace")
                    return False, reply.err.payload.to_bytes().decode(errors="replace")
                if time.monotonic() > deadline:
                    return False, "no detection worker answered within 30 s"
                time.sleep(0.3)
        return await asyncio.to_thread(ask)

    async def _auto_takeoff(self) -> None:
        """Take off once video flows (without video the watchdog would land at once)."""
        while self.frames == 0:
            await asyncio.sleep(0.05)
        await self._takeoff()

    async def _takeoff(self) -> None:
        if self.vehicle.flying:
            return
        try:
            await self._on_vehicle_thread(self.vehicle.takeoff)
        except Exception as exc:
            log.error("take-off failed: %s%s", exc,
                      "; the drone may be airborne: counted as flying (land to be sure)" if self.vehicle.flying else "")

    async def _on_vehicle_thread(self, call: Callable[[], Any]) -> Any:
        """Run a blocking vehicle call (take-off, landing: seconds) on the vehicle's own thread:
        never queued behind other blocking work (operator requests waiting on a worker share the
        default pool), and one vehicle call at a time."""
        assert self.loop is not None
        return await self.loop.run_in_executor(self._vehicle_thread, call)

    async def _land(self, reason: str) -> bool:
        """Land (blocks a thread for seconds); True once the vehicle confirmed it. While it runs
        no other command goes out; after a failure the vehicle still flies, so the watchdog,
        still seeing "land", tries again."""
        if self._landing:
            while self._landing:  # another landing is under way: its outcome is ours
                await asyncio.sleep(0.05)
            return not self.vehicle.flying
        self._landing = True
        log.warning("landing: %s", reason)
        try:
            await self._on_vehicle_thread(self.vehicle.land)
            return True
        except Exception as exc:
            log.error("landing failed (%s): still flying, hovering; will retry", exc)
            try:
                self.vehicle.send_velocity(np.zeros(4))
            except Exception:
                pass
            return False
        finally:
            self._landing = False

    # -- telemetry ----------------------------------------------------------------------------------
    @staticmethod
    def _rate(times: deque) -> float:
        if len(times) < 2:
            return 0.0
        span = times[-1] - times[0]
        return (len(times) - 1) / span if span > 0 else 0.0

    def status(self) -> dict[str, str]:
        st = self.merger.track
        out = {"lifecycle": self.lifecycle.value, "armed": str(self.armed), "flying": str(self.vehicle.flying),
               "phase": st.phase if st else "none", "frames": str(self.frames), "commands": str(self.commands),
               "target_set": str(self._target_image is not None)}
        if self.supervisor is not None:
            out.update({f"worker.{n}": s for n, s in self.supervisor.status().items()})
        return out

    def telemetry(self) -> Telemetry:
        st = self.merger.track
        lat = list(self.latencies_ms)[-500:]
        return Telemetry(
            vehicle=self.cfg.vehicle, lifecycle=self.lifecycle.value, phase=st.phase if st else "none",
            armed=self.armed, flying=self.vehicle.flying, box=st.box if st else None,
            confidence=st.confidence if st else 0.0, command=self.last_command,
            frame_rate_hz=self._rate(self.frame_times), command_rate_hz=self._rate(self.command_times),
            latency_p50_ms=percentile(lat, 50), latency_p99_ms=percentile(lat, 99),
            battery=self.vehicle.battery(),
            workers=self._worker_states(),
            dropped={n: d.total for n, d in self._decoders.items()}, events=list(self._events),
            stamp=self.clock(), frame_seq=self._seq)

    def _worker_states(self) -> dict[str, str]:
        """Supervised workers by their state; others (remote) by the age of their last health."""
        now = self.clock()
        states = {n: ("remote" if now - h_at < self.cfg.workers.silent_timeout_s else "remote, silent")
                  for n, (h, h_at) in self.worker_health.items()}
        if self.supervisor is not None:
            states.update(self.supervisor.status())
        return states

    async def _telemetry_loop(self) -> None:
        period = 1.0 / self.cfg.telemetry_hz
        next_log = self.clock() + 10.0
        while True:
            await asyncio.sleep(period)
            assert self.session is not None
            tel = self.telemetry()
            self._events.clear()
            self.session.put(self.keys.telemetry, encode(tel))
            if self.clock() >= next_log:  # a periodic summary instead of a line per frame
                next_log = self.clock() + 10.0
                log.info("frames %.1f Hz, commands %.1f Hz, p50 %.1f ms, p99 %.1f ms, phase %s, workers %s",
                         tel.frame_rate_hz, tel.command_rate_hz, tel.latency_p50_ms, tel.latency_p99_ms,
                         tel.phase, tel.workers)
