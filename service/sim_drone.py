"""The simulator as a virtual drone: one object is both the vehicle and its camera.

A thread steps `sim.TrackingWorld` in real time at 1 / dt, flying the last command received
(hovering in place while not flying), and hands every rendered frame and its category label
image to `on_frame(rgb, arrival, labels)`. Commands go through the same Tello `rc` quantisation
as a real drone, so the demo exercises the mapping too.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Optional

import cv2
import numpy as np

from service.config import RcConfig
from service.rc import rc_to_action, to_rc

log = logging.getLogger(__name__)

FrameCallback = Callable[[np.ndarray, float, Optional[np.ndarray]], None]


def reference_with_mask(world) -> tuple[np.ndarray, np.ndarray]:
    """The world's target reference image (RGB (H, W, 3) uint8) and the target's mask (H, W) bool.

    The reference is rendered on the renderer's plain backdrop; pixels that differ from the
    backdrop colour (read at the image corners) are the target.
    """
    rgb = world.reference_image()
    corners = np.stack([rgb[0, 0], rgb[0, -1], rgb[-1, 0], rgb[-1, -1]]).astype(np.int16)
    backdrop = np.median(corners, axis=0)
    mask = np.abs(rgb.astype(np.int16) - backdrop).sum(axis=2) > 12
    if not mask.any():
        raise ValueError("the reference image shows no target (all backdrop)")
    return rgb, mask


def reference_cutout(world) -> bytes:
    """PNG bytes of the world's reference image with alpha = target mask (what an operator sends)."""
    rgb, mask = reference_with_mask(world)
    bgra = np.dstack([cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), (mask * 255).astype(np.uint8)])
    ok, png = cv2.imencode(".png", bgra)
    if not ok:
        raise RuntimeError("PNG encoding of the reference image failed")
    return png.tobytes()


TRACE_STEPS = 36_000   # ~20 min at 30 FPS of positions kept; a daemon runs for hours
TRACE_FRAMES = 64      # frames kept (the first ones: the demo's strip)


@dataclass
class SimTrace:
    """What happened, for summaries and plots (world frame m): the last `TRACE_STEPS` steps and
    the first `TRACE_FRAMES` kept frames, so that a long-running daemon does not grow."""

    drone: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=TRACE_STEPS))
    target: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=TRACE_STEPS))
    visible: deque[bool] = field(default_factory=lambda: deque(maxlen=TRACE_STEPS))
    rewards: deque[float] = field(default_factory=lambda: deque(maxlen=TRACE_STEPS))
    collisions: int = 0
    frames: list[np.ndarray] = field(default_factory=list)


class SimDrone:
    """Vehicle + camera. `start(on_frame)` runs the simulation thread; `stop()` joins it."""

    def __init__(self, world, rc: RcConfig, keep_frames_every: int = 0, realtime: bool = True) -> None:
        self.world = world
        self.rc_cfg = rc
        self.flying = False
        self.realtime = realtime
        self.trace = SimTrace()
        self.keep_frames_every = keep_frames_every
        self._action = np.zeros(4)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._battery = 100.0
        self.steps = 0
        self._episode_logged = False
        self.obs, self.info = world.reset()

    # -- vehicle ---------------------------------------------------------------------------------
    def send_velocity(self, action: np.ndarray) -> tuple[int, int, int, int]:
        rc = to_rc(action, self.rc_cfg)
        with self._lock:
            self._action = rc_to_action(rc, self.rc_cfg)
        return rc

    def takeoff(self) -> None:
        time.sleep(0.2)  # a real take-off blocks for seconds; the service calls this in a thread
        self.flying = True

    def land(self) -> None:
        with self._lock:
            self._action = np.zeros(4)
        self.flying = False

    def emergency(self) -> None:
        self.land()

    def battery(self) -> int:
        return int(self._battery)

    def motion(self) -> Optional[np.ndarray]:
        """What the simulated drone flew in its last step (the world's ``info["flown"]``: the
        command, unless a limit clipped it or an obstacle stopped it); never blocks."""
        return np.asarray(self.info.get("flown", (0.0, 0.0, 0.0, 0.0)), dtype=np.float64)

    def close(self) -> None:
        self.stop()

    # -- camera ----------------------------------------------------------------------------------
    def start(self, on_frame: FrameCallback) -> None:
        self._thread = threading.Thread(target=self._run, args=(on_frame,), name="sim-drone", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def _run(self, on_frame: FrameCallback) -> None:
        try:
            self._loop(on_frame)
        except Exception:
            # the camera stops with the world: the service's watchdog sees no video and lands
            log.exception("simulated drone stopped after %d steps", self.steps)

    def _loop(self, on_frame: FrameCallback) -> None:
        dt = self.world.config.dt
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                action = self._action.copy() if self.flying else np.zeros(4)
            obs, reward, terminated, truncated, info = self.world.step(action)
            self.steps += 1
            if self.flying:
                self._battery = max(0.0, self._battery - dt / 12.0)  # ~20 min of flight
            st = self.world.state
            tr = self.trace
            tr.drone.append((st.drone.x, st.drone.y))
            tr.target.append((st.target[0], st.target[1]))
            tr.visible.append(bool(info["visible"]))
            tr.rewards.append(float(reward))
            tr.collisions = int(info.get("collisions", tr.collisions))
            if (self.keep_frames_every and self.steps % self.keep_frames_every == 0
                    and len(tr.frames) < TRACE_FRAMES):
                tr.frames.append(obs.rgb.copy())
            self.obs, self.info = obs, info
            on_frame(obs.rgb, time.monotonic(), obs.labels)
            if (terminated or truncated) and not self._episode_logged:
                # a benchmark would end the episode here; the virtual drone flies on
                self._episode_logged = True
                log.info("benchmark episode would end after %d steps (%s); the world continues",
                         self.steps, "target lost 50 steps" if terminated else "max steps")
            if self.realtime:
                next_t += dt
                delay = next_t - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
                else:
                    next_t = time.monotonic()  # fell behind: do not try to catch up
