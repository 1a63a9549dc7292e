"""Recovery behaviour in the PLAN phase: when to (re)plan, and lock-step plan-and-follow.

`PlanSchedule` is the policy shared by the planner worker (service) and `RecoveryController`
(lock-step benchmarks): plan on entering PLAN, re-plan every `replan_every` lost frames
(receding horizon), give up after `max_plans` plans in one loss and hover.

`RecoveryController` is the pipeline's planner hook for lock-step runs (`OAVATPipeline(...,
planner=hook)`): `hook(image, box_norm, dt, plan_box) -> action`, plans with a `Planner` (on
`plan_box`, the pipeline's box between the last sighting and the prediction) and follows the
path with the pure-pursuit `PathFollower`, dead-reckoning on the motion the vehicle reports
(`executed_action`, e.g. the simulator's `info["flown"]`) or, without one, on its own commands.
The pipeline calls `reset()` when the PLAN phase ends, so a new loss starts a new schedule.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Optional

import numpy as np

from algorithms.planning.camera import PinholeCamera
from algorithms.planning.follower import FollowerConfig, PathFollower, integrate_pose
from algorithms.planning.planner import GuidanceConfig, Planner
from algorithms.types import validate_action


@dataclass
class PlanSchedule:
    """Counts the frames of one loss. `tick()` per lost frame -> "plan", "give_up" or None."""

    replan_every: int = 10
    max_plans: int = 5

    def __post_init__(self) -> None:
        if self.replan_every < 1 or self.max_plans < 1:
            raise ValueError(f"replan_every and max_plans must be >= 1, got {self.replan_every}, {self.max_plans}")
        self.reset()

    def reset(self) -> None:
        self.frames_since_plan: Optional[int] = None
        self.plans = 0
        self.gave_up = False

    def tick(self) -> Optional[str]:
        if self.gave_up:
            return None
        if self.frames_since_plan is not None:
            self.frames_since_plan += 1
        if self.frames_since_plan is None or self.frames_since_plan >= self.replan_every:
            if self.plans >= self.max_plans:
                self.gave_up = True
                return "give_up"
            self.plans += 1
            self.frames_since_plan = 0
            return "plan"
        return None


class RecoveryController:
    """Planner + path follower as one lock-step hook. Blocking: a plan costs ~10-40 ms (CPU)."""

    accepts_dt = True        # the pipeline passes the frame's dt ...
    accepts_plan_box = True  # ... and the box to condition the planner on (PipelineConfig.plan_box_lead)
    accepts_executed_action = True  # ... and the motion flown since the previous frame, when known

    def __init__(self, planner: Planner, dt: float = 0.1, schedule: Optional[PlanSchedule] = None,
                 follower: Optional[FollowerConfig] = None, seed: int = 0, face_target: bool = True,
                 camera: Optional[PinholeCamera] = None, track_look_at: bool = True,
                 direct_when_clear: bool = False, scan: Optional["LookScan"] = None,
                 scan_pursuit: bool = True) -> None:
        """``face_target``: follow each path holonomically while facing where the box puts the
        target (``PathFollower`` look-at mode; back-projected with ``camera``), else unicycle;
        ``track_look_at``: that point follows every frame's box, not only the one planned on;
        ``direct_when_clear``: at a plan tick whose straight line to the target (less a
        ``standoff_m``) the planner's critic predicts clear, return None (the caller pursues);
        off by default since session 16 (every plan tick plans: occlusion maps 85 -> 95 of
        180 episodes, distractor maps 152 -> 148; algorithms/README.md, sixteenth round);
        ``scan``: how the look-at point swings about the prediction (default ``LookScan()``;
        ``LookScan(0)`` = off); ``scan_pursuit``: the scan also swings the direct pursuit
        (`pursuit_look_rad`), its clock running through pursuit and paths alike."""
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        self.scan = scan if scan is not None else LookScan()
        self._t = 0.0   # s since this loss's PLAN phase began (the scan's clock)
        self.planner, self.dt = planner, dt
        self.face_target, self.track_look_at = face_target, track_look_at
        self.direct_when_clear, self.standoff_m = direct_when_clear, 1.0
        self.scan_pursuit, self._pursuing = scan_pursuit, False
        self.direct_plans = 0   # plan ticks of this loss handed to direct pursuit (line predicted clear)
        self.camera = camera or PinholeCamera()
        self.schedule = schedule or PlanSchedule()
        self.follower = PathFollower(follower)
        self._active = False
        self._seed = seed
        self.plans_made = 0
        self.last_path = None

    @classmethod
    def from_checkpoint(cls, path: str | FsPath, dt: float = 0.1, num_steps: Optional[int] = None,
                        samples: int = 5, critic: str | FsPath | None = None,
                        guidance: GuidanceConfig | None = None, sight_select: bool = True,
                        **kw) -> "RecoveryController":
        """The shipped planner as the service runs it: medoid of `samples` draws per plan (of
        those the free-space `critic` checkpoint predicts clear, when given, and of those the
        ones whose end it predicts to see the box's target unless ``sight_select`` is False;
        `guidance`: the draws guided off the critic's predicted obstacles while sampling)."""
        from algorithms.planning.planner import DiffusionPlanner
        return cls(DiffusionPlanner.load(path, num_steps=num_steps, samples=samples, critic=critic, guidance=guidance,
                                         sight_select=sight_select), dt=dt, **kw)

    def reset(self) -> None:
        """The PLAN phase ended (re-acquired or gave up): the next loss plans afresh."""
        self.schedule.reset()
        self._active = self._pursuing = False
        self.direct_plans = 0
        self._t = 0.0

    def __call__(self, image_rgb: np.ndarray, box_norm: np.ndarray, dt: Optional[float] = None,
                 plan_box: Optional[np.ndarray] = None,
                 executed_action: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
        """One PLAN frame -> (4,) action, or None (the caller pursues the prediction).

        box_norm: (4,) normalised predicted box: the faced point and the direct-line check;
        plan_box: (4,) normalised box the planner is conditioned on (default ``box_norm``);
        dt: seconds since the previous frame (default the constructor's);
        executed_action: (4,) the motion flown since the previous frame ([v_f, v_l, v_v m/s,
        yaw_rate rad/s], what a vehicle's velocity telemetry reports): the follower's odometry,
        so that a drone held back by a wall knows it did not move along the path (None: the
        follower assumes its previous command was flown)."""
        decision = self.schedule.tick()
        step = self.dt if dt is None or dt <= 0 else dt
        self._pursuing = False
        if decision == "plan" and self.direct_when_clear and \
                direct_line_clear(self.planner, image_rgb, box_norm, self.standoff_m, self.camera):
            # nothing predicted between the drone and where the target should be: no obstacle to
            # plan around, so the caller pursues directly until the next plan tick (None)
            self._active, self.direct_plans = False, self.direct_plans + 1
            return self._pursue(step)
        if decision == "plan":
            self._seed += 1
            path = self.planner.plan(image_rgb, box_norm if plan_box is None else plan_box, seed=self._seed)
            self.follower.reset(path.waypoints, look_at=self.look_at(box_norm) if self.face_target else None)
            self.last_path, self._active = path, True
            self.plans_made += 1
        elif decision == "give_up":
            self._active = False
        if not self._active:
            # gave up: hover; between plan ticks of a direct pursuit: the caller's pursuit
            return self._pursue(step) if self.direct_plans and not self.schedule.gave_up else np.zeros(4)
        # at the end of the path the follower hovers there (still facing the target) until the next plan
        # the box may move between plans (a world-frame prediction walks on): face where it is now
        look = self.look_at(box_norm) if self.face_target and self.track_look_at and decision != "plan" else None
        self._t += step
        delta = None
        if executed_action is not None and decision != "plan":
            # a path planned on this frame starts where the drone is now: what was flown before
            # the frame is already behind it
            delta = integrate_pose(np.zeros(3), validate_action(executed_action, "executed_action"), step)
        return self.follower.step(step, pose_delta=delta, look_at=look)

    def _pursue(self, step: float) -> Optional[np.ndarray]:
        """Hand this frame to the caller's direct pursuit (None), the scan's clock running on
        when the scan swings the pursuit too."""
        self._pursuing = True
        if self.scan_pursuit:
            self._t += step
        return None

    def pursuit_look_rad(self) -> float:
        """While the caller pursues directly (the last call returned None), the angle (rad, + =
        left) by which to turn the pursuit off the prediction: the scan's, with ``scan_pursuit``;
        0 otherwise."""
        return self.scan.angle(self._t) if self.scan_pursuit and self._pursuing else 0.0

    def look_at(self, box_norm: np.ndarray) -> np.ndarray:
        """(2,) body-frame metres to face: where the box puts the target, swung by the scan."""
        return self.scan.swing(target_ground_point(box_norm, self.camera), self._t)


@dataclass(frozen=True)
class LookScan:
    """Sweep of the point a recovery path keeps the camera on: rotated about the drone by
    ``amplitude_deg * sin(2 pi (t - delay_s) / period_s)`` once t, the seconds since the loss's
    PLAN phase began, reaches ``delay_s`` (not at all before).

    Why: a walker mostly vanishes by turning round the corner of the obstacle it goes behind,
    while the constant-velocity prediction runs straight on (traced with ``oavat bench track
    --failures``); facing only the prediction, a drone that reaches the corner looks away from
    the target. Sweeping +-35 deg widens what it sees from +-35 deg to about +-60 deg around the
    prediction. The delay leaves the first second to the prediction (a target that re-emerges
    where expected): sweeping from the start cost the distractor maps 0.72 -> 0.66 (seeds
    1000-4009, 120 episodes). With the delay: distractor maps 0.72 -> 0.73, occlusion maps (seeds
    2000-2029, 90 episodes) 0.42 -> 0.46. Since session 14 it also swings the direct pursuit
    of the prediction (`RecoveryController(scan_pursuit=True)`), which ~40 % of the distractor
    maps' PLAN frames fly: a walker who turned round a building's corner was pursued straight
    on. ``amplitude_deg`` 0 = off."""

    amplitude_deg: float = 35.0
    period_s: float = 2.5
    delay_s: float = 1.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.amplitude_deg < 90.0 and self.period_s > 0.0 and self.delay_s >= 0.0):
            raise ValueError(f"LookScan needs 0 <= amplitude_deg < 90, period_s > 0 and delay_s >= 0, got "
                             f"{self.amplitude_deg!r}, {self.period_s!r}, {self.delay_s!r}")

    def angle(self, t_s: float) -> float:
        """Offset (rad, + = counter-clockwise, to the left) at ``t_s`` seconds."""
        if t_s < self.delay_s:
            return 0.0
        return math.radians(self.amplitude_deg) * math.sin(2.0 * math.pi * (t_s - self.delay_s) / self.period_s)

    def swing(self, point: np.ndarray, t_s: float) -> np.ndarray:
        """(2,) body-frame point (x forward, y left, m) rotated about the drone by ``angle(t_s)``."""
        p = np.asarray(point, dtype=np.float64).reshape(2)
        a = self.angle(t_s)   # 0 before the delay or with amplitude 0: the point unchanged
        c, s = math.cos(a), math.sin(a)
        return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


def box_turned_by(box: np.ndarray, angle_rad: float, frame_width: int, hfov_rad: float) -> np.ndarray:
    """``box`` [cx, cy, w, h] px moved sideways so that centring it turns the camera by
    ``angle_rad`` (+ = left, counter-clockwise) for a pinhole camera of horizontal FOV
    ``hfov_rad`` and an image ``frame_width`` px wide: how the look scan swings a box pursuit."""
    out = np.array(box, dtype=np.float64)
    if angle_rad != 0.0:
        out[0] -= 0.5 * frame_width / math.tan(hfov_rad / 2) * math.tan(angle_rad)
    return out


def direct_line_clear(planner: Planner, image_rgb: np.ndarray, box_norm: np.ndarray, standoff_m: float = 1.0,
                      camera: Optional[PinholeCamera] = None) -> bool:
    """True when the planner's free-space critic predicts the straight line from the drone to
    ``standoff_m`` short of where the box puts the target clear: a plan tick that should pursue
    directly rather than plan. False for a planner without a critic (``line_clear`` None)."""
    check = getattr(planner, "line_clear", None)
    if check is None:
        return False
    goal = target_ground_point(box_norm, camera)
    goal = goal * max(0.0, 1.0 - standoff_m / max(float(np.linalg.norm(goal)), 1e-6))
    return bool(check(image_rgb, goal))


def target_ground_point(box_norm: np.ndarray, camera: Optional[PinholeCamera] = None,
                        max_range_m: float = 10.0) -> np.ndarray:
    """(2,) body-frame metres (x forward, y left) where a normalised (predicted) person box puts
    the target, range-clipped: the point a recovery path should keep the camera on."""
    p = (camera or PinholeCamera()).box_to_ground_point(box_norm)
    r = float(np.linalg.norm(p))
    return p * (max_range_m / r) if r > max_range_m else p
