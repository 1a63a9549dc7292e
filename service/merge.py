"""The command merge: at every frame, the newest results become one velocity command.

Pure and synchronous (called from the hot loop, ~50 µs): it never waits for a worker. Inputs are
stored as they arrive; `command(now)` decides from their ages:

    no video for land_after_no_video_s           -> land
    no video for hover_after_no_video_s          -> hover
    track state missing or its frame too old     -> hover (watchdog)
    phase "plan" with a fresh active path        -> path follower
    phase "plan", fresh "direct" (line clear;    -> box controller on the (coasting) box, swept by the scan
      only from a planner worker run with --direct)
    phase "track"/"predict" with a box           -> box controller on the box extrapolated to now,
                                                    plus the tracking worker's sideways speed (the peek)
    otherwise ("detect", plan not ready, ...)     -> hover

Ages are measured against the service's own arrival stamp of the frame a result refers to, so a
worker on another host (another monotonic clock) is judged correctly. Output is clipped to the
speed limits and slew-limited with the measured dt.
"""
from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass
from typing import Optional, Protocol

import numpy as np

from algorithms.planning.camera import PinholeCamera
from algorithms.planning.follower import integrate_pose
from algorithms.planning.recovery import LookScan, box_turned_by, target_ground_point
from algorithms.types import normalize_box
from protocol import PlannedPath, TrackState
from service.config import MergeConfig

log = logging.getLogger(__name__)


class BoxController(Protocol):
    """Box -> action (`algorithms.control.follow.FollowController`). `box` [cx, cy, w, h] px of
    an image of `image_size` (W, H); dt seconds."""

    def reset(self) -> None: ...

    def act(self, box: Optional[np.ndarray], image_size: tuple[int, int], dt: float) -> np.ndarray: ...


class PathTracker(Protocol):
    """Follows a body-frame path (`algorithms.planning.follower.PathFollower`): `reset(waypoints
    (T, 2) m, look_at (2,) m or None)`, `step(dt > 0, pose_delta, look_at) -> action`, its
    odometry the `pose_delta` (dx, dy m, dyaw rad since the previous step, in the previous body
    frame) or, without one, its own previous command (once `done` it hovers, still turning
    towards `look_at`); `done`."""

    done: bool

    def reset(self, path: np.ndarray, look_at: Optional[np.ndarray] = None) -> None: ...

    def step(self, dt: float, pose_delta: Optional[np.ndarray] = None,
             look_at: Optional[np.ndarray] = None) -> np.ndarray: ...


@dataclass(frozen=True)
class Command:
    action: np.ndarray  # (4,) [v_forward, v_lateral, v_vertical, yaw_rate]
    source: str  # "track" | "plan" | "hover" | "land"
    reason: str
    frame_seq: int


class FrameClock:
    """Remembers the service's arrival stamp of the last `capacity` frame sequence numbers."""

    def __init__(self, capacity: int = 512) -> None:
        self._arrivals: OrderedDict[int, float] = OrderedDict()
        self.capacity = capacity
        self.last_seq = -1
        self.last_arrival: Optional[float] = None

    def add(self, seq: int, arrival: float) -> None:
        self._arrivals[seq] = arrival
        if len(self._arrivals) > self.capacity:
            self._arrivals.popitem(last=False)
        self.last_seq, self.last_arrival = seq, arrival

    def arrival(self, seq: int) -> Optional[float]:
        return self._arrivals.get(seq)


def extrapolate_box(state: TrackState, dt: float) -> Optional[np.ndarray]:
    """The state's box moved `dt` seconds ahead with its constant-velocity Kalman state."""
    if state.kalman is not None and len(state.kalman) == 8:
        k = np.asarray(state.kalman, dtype=np.float64)
        box = k[:4] + k[4:] * dt
    elif state.box is not None:
        box = np.asarray(state.box, dtype=np.float64)
    else:
        return None
    if not np.all(np.isfinite(box)) or box[2] <= 0 or box[3] <= 0:
        return None
    return box


class CommandMerger:
    def __init__(self, cfg: MergeConfig, controller: BoxController,
                 follower: Optional[PathTracker] = None, scan: Optional[LookScan] = None,
                 scan_pursuit: bool = True) -> None:
        """``scan``: how the point a recovery path faces swings about the prediction (the
        lock-step `RecoveryController`'s default; ``LookScan(0)`` = off); ``scan_pursuit``: it
        swings the direct pursuit of a "direct" plan too (as `RecoveryController`'s default)."""
        self.cfg = cfg
        self.controller = controller
        self.follower = follower
        self.scan = scan if scan is not None else LookScan()
        self.scan_pursuit = scan_pursuit
        self._camera = PinholeCamera()   # the camera target_ground_point assumes (Tello-like)
        self._plan_since: Optional[float] = None   # when this loss's PLAN phase began (the scan's clock)
        self.frames = FrameClock()
        self.track: Optional[TrackState] = None
        self.plan: Optional[PlannedPath] = None
        self._following_plan: Optional[tuple[int, int]] = None   # (plan_id, frame_seq) being followed
        self._last_action = np.zeros(4)
        self._motion: Optional[np.ndarray] = None   # what the vehicle flies now (on_motion)
        self._last_time: Optional[float] = None
        self._limits = np.array([cfg.max_v_forward, cfg.max_v_lateral, cfg.max_v_vertical, cfg.max_yaw_rate])
        self._slew = np.array([cfg.slew_v, cfg.slew_v, cfg.slew_v, cfg.slew_yaw])

    # -- inputs (latest wins; out-of-order results are ignored) ------------------------------
    def on_frame(self, seq: int, arrival: float) -> None:
        self.frames.add(seq, arrival)

    def _newer(self, frame_seq: int, held: Optional[int]) -> bool:
        """A result for ``frame_seq`` replaces the one held for frame ``held``: it is about a frame
        this service sent (never one from the future: a worker's leftover from an earlier run would
        shadow every real result) and newer, or the held one's frame is forgotten (stale anyway)."""
        if frame_seq > self.frames.last_seq:
            return False
        return held is None or frame_seq >= held or self.frames.arrival(held) is None

    def on_track(self, state: TrackState) -> None:
        if state.frame_width <= 0 or state.frame_height <= 0:
            log.warning("track state for frame %d ignored: frame size %dx%d", state.frame_seq,
                        state.frame_width, state.frame_height)
            return
        if self._newer(state.frame_seq, None if self.track is None else self.track.frame_seq):
            self.track = state

    def on_plan(self, path: PlannedPath) -> None:
        if self._newer(path.frame_seq, None if self.plan is None else self.plan.frame_seq):
            self.plan = path

    def on_motion(self, motion: Optional[np.ndarray]) -> None:
        """What the vehicle flies now, (4,) [v_forward, v_lateral, v_vertical m/s, yaw_rate
        rad/s]: its velocity telemetry or, where it reports none, the command last sent (after
        the merge's limits and the vehicle's own quantisation). The path follower dead-reckons
        on it until the next command, so a drone a wall holds back does not think it flew on
        along the path. None or non-finite values: forgotten (the follower falls back on its
        own commands)."""
        m = None if motion is None else np.asarray(motion, dtype=np.float64).reshape(-1)
        self._motion = m.copy() if m is not None and m.shape == (4,) and np.all(np.isfinite(m)) else None

    # -- decision ------------------------------------------------------------------------------
    def _age(self, frame_seq: int, now: float) -> float:
        arrival = self.frames.arrival(frame_seq)
        return float("inf") if arrival is None else now - arrival

    def _no_video(self, now: float) -> bool:
        last = self.frames.last_arrival
        return last is None or now - last > self.cfg.land_after_no_video_s

    def _decide(self, now: float, dt: float) -> tuple[np.ndarray, str, str, int]:
        cfg, zero = self.cfg, np.zeros(4)
        last = self.frames.last_arrival
        if last is None or self._no_video(now):
            return zero, "land", "no video", self.frames.last_seq
        if now - last > cfg.hover_after_no_video_s:
            return zero, "hover", "video stale", self.frames.last_seq
        st = self.track
        if st is None:
            return zero, "hover", "no track state", self.frames.last_seq
        age = self._age(st.frame_seq, now)
        if age > cfg.track_timeout_s:
            return zero, "hover", f"track state stale ({age * 1e3:.0f} ms)", st.frame_seq
        if st.phase == "plan":
            if self._plan_since is None:
                self._plan_since = now
            action, source, reason, frame_seq = self._follow_plan(now, dt, st)
            if source != "track":
                # a path (or nothing) flies: the box PIDs start afresh on re-acquisition, with no
                # integral, derivative or slew base from before the loss (only direct pursuit uses them)
                self.controller.reset()
            return action, source, reason, frame_seq
        self._following_plan, self._plan_since = None, None
        if st.phase in ("track", "predict"):
            box = extrapolate_box(st, age)
            if box is not None:
                action = self.controller.act(box, (st.frame_width, st.frame_height), dt)
                if st.lateral:   # the pipeline's slide round the edge the target went behind
                    action = np.asarray(action, dtype=np.float64).copy()
                    action[1] += float(st.lateral)   # non-finite: refused below (hover)
                return action, "track", st.phase, st.frame_seq
        self.controller.reset()
        return zero, "hover", f"phase {st.phase}", st.frame_seq

    def _follow_plan(self, now: float, dt: float, st: TrackState) -> tuple[np.ndarray, str, str, int]:
        zero, plan = np.zeros(4), self.plan
        if self.follower is None:
            return zero, "hover", "lost, no planner", st.frame_seq
        t_scan = 0.0 if self._plan_since is None else now - self._plan_since
        if plan is not None and plan.status == "direct":
            if self._age(plan.frame_seq, now) > self.cfg.plan_timeout_s:
                return zero, "hover", "plan stale", st.frame_seq
            box = extrapolate_box(st, self._age(st.frame_seq, now))
            if box is not None:   # the planner saw nothing to plan around: pursue the prediction
                self._following_plan = None
                if self.scan_pursuit:   # swept like a path's faced point: walkers turn round corners
                    box = box_turned_by(box, self.scan.angle(t_scan), st.frame_width, self._camera.hfov_rad)
                return self.controller.act(box, (st.frame_width, st.frame_height), dt), "track", \
                    f"plan {plan.plan_id}: direct pursuit", st.frame_seq
        if plan is None or plan.status != "active" or not plan.waypoints:
            why = plan.reason if plan is not None and plan.reason else "waiting for plan"
            return zero, "hover", why, st.frame_seq
        if self._age(plan.frame_seq, now) > self.cfg.plan_timeout_s:
            return zero, "hover", "plan stale", st.frame_seq
        step = max(dt, 1e-3)
        # the motion flown since the last command, unless the path starts here and now
        # a path is known by its id and its frame: a restarted planner counts its ids from 0 again
        key = (plan.plan_id, plan.frame_seq)
        delta = None if self._motion is None or key != self._following_plan else \
            integrate_pose(np.zeros(3), self._motion, step)
        if key != self._following_plan:
            look = None if plan.look_at is None else \
                self.scan.swing(np.asarray(plan.look_at, dtype=np.float64), t_scan)
            self.follower.reset(np.asarray(plan.waypoints, dtype=np.float64), look_at=look)
            self._following_plan = key
        # a coasting (world-frame) prediction walks on between plans: keep facing where it is now
        # (swept by the scan: the walker mostly turns round the corner it vanished behind)
        look = None
        if plan.look_at is not None and st.box is not None and st.box[3] > 0:
            look = self.scan.swing(target_ground_point(normalize_box(st.box, st.frame_width, st.frame_height)),
                                   t_scan)
        action = self.follower.step(step, pose_delta=delta, look_at=look)   # once done: hover, turning to look_at
        if self.follower.done:
            if plan.look_at is None:
                return zero, "hover", "plan finished", plan.frame_seq
            return action, "plan", f"plan {plan.plan_id} finished, facing the target", plan.frame_seq
        return action, "plan", f"plan {plan.plan_id}", plan.frame_seq

    def command(self, now: float) -> Command:
        """The command for this instant (monotonic seconds). Non-blocking."""
        dt = 0.0 if self._last_time is None else max(0.0, now - self._last_time)
        self._last_time = now
        try:
            action, source, reason, frame_seq = self._decide(now, dt)
        except Exception as exc:  # a malformed result must not take the fail-safes with it
            log.error("merge failed on the current results (dropped): %s: %s", type(exc).__name__, exc)
            self.track, self.plan = None, None
            self.controller.reset()
            action, source = np.zeros(4), ("land" if self._no_video(now) else "hover")
            reason, frame_seq = f"merge failed: {type(exc).__name__}", self.frames.last_seq
        action = np.asarray(action, dtype=np.float64)
        if not np.all(np.isfinite(action)):
            action, source, reason = np.zeros(4), "hover", "non-finite action refused"
        action = np.clip(action, -self._limits, self._limits)
        if source in ("track", "plan") and dt > 0:
            step = self._slew * dt
            action = np.clip(action, self._last_action - step, self._last_action + step)
        else:
            action = np.zeros(4)  # hover/land: stop at once (fail safe), no slew
        self._last_action = action
        return Command(action=action, source=source, reason=reason, frame_seq=frame_seq)
