"""Diagnoses, not trackers: the pipeline with one of its parts replaced by the simulator's ground
truth (`oavat-true-trail`, the `oavat-oracle-*` / `oavat-filter-*` hand-overs, `oavat-map-slide`),
to find where a gain lives before an estimator of it is built (algorithms/README.md, rounds 27-35).
Blocking, one pipeline step per ``act``.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from bench.oracles import OraclePeek, true_trail_lateral
from bench.policies import PipelinePolicy


class PipelineTrueTrail(PipelinePolicy):
    """The full pipeline, its lateral speed in TRACK / PREDICT (world-frame filter initialised, as
    `PipelineConfig.trail` does it) replaced by the trail's on the ground-truth target positions
    and drone pose; its own trail stays off."""

    def reset(self, world, obs, info) -> None:
        from algorithms.control.trail import TrailConfig, TrailFollower
        super().reset(world, obs, info)
        self.true_trail = TrailFollower(TrailConfig(enabled=True))

    def act(self, obs, info) -> np.ndarray:
        from algorithms.tracking.state_machine import Phase
        a = np.array(super().act(obs, info), dtype=np.float64)
        lateral = true_trail_lateral(self.true_trail, info)   # crumbs every step, like oracle-trail
        ground = self.pipe.ground
        if self.pipe.state.phase in (Phase.TRACK, Phase.PREDICT) and ground is not None and ground.initialized:
            a[1] = lateral
        return a


class PipelineGuidedWhen(PipelinePolicy):
    """Diagnosis: the full pipeline runs every step (its state goes on from what is flown), but on
    the steps ``when`` picks a guide flies instead (algorithms/README.md, thirty-fourth round).

    ``when``: "hidden" (the target's true visible fraction under the peek's ``max_visible``);
    "partly" (hidden, but the visible fraction still at or over the SR metric's threshold, 0.2:
    partly covered); "out" (under that threshold);
    "long" (truly out of sight, under the SR metric's visibility threshold, for
    ``LONG_HIDDEN_STEPS`` steps or more); "onset" (hidden, not yet long); "lost" (the pipeline is
    not in TRACK); "cue" (the pipeline's own judgement of the onset: PREDICT, or TRACK with the
    peek's partly-hidden box test, `OAVATPipeline.peek_hidden`; its peek runs at speed 0 so
    that it judges without sliding). ``guide``: "truth" (the oracle-peek, `OraclePeek`) or
    "filter" (the same control law on the pipeline's world-frame filter: P on its range and
    bearing, the peek's side from its velocity, the pipeline's altitude command); and that law
    with some of its inputs from the ground truth instead (thirty-fifth round; `LAW_INPUTS`:
    range, bearing, side, each "filter" or "truth")."""

    LAW_INPUTS = {"filter": ("filter", "filter", "filter"),
                  "filter-true-side": ("filter", "filter", "truth"),
                  "truth-filter-side": ("truth", "truth", "filter"),
                  "true-bearing": ("filter", "truth", "filter"),
                  "true-range": ("truth", "filter", "filter")}
    GUIDES = ("truth", *LAW_INPUTS)
    TRIGGERS = ("hidden", "partly", "out", "long", "onset", "lost", "cue")

    LONG_HIDDEN_STEPS = 10   # 1 s at the simulator's 0.1 s step: the coasting's error passes ~1 m

    def __init__(self, when: str, guide: str = "truth") -> None:
        if when not in self.TRIGGERS:
            raise ValueError(f"when must be one of {', '.join(map(repr, self.TRIGGERS))}, got {when!r}")
        if guide not in self.GUIDES:
            raise ValueError(f"guide must be one of {', '.join(map(repr, self.GUIDES))}, got {guide!r}")
        super().__init__(peek=when == "cue")
        self.when, self.guide = when, guide

    def reset(self, world, obs, info) -> None:
        from algorithms.control.peek import PeekConfig, PeekController
        super().reset(world, obs, info)
        self.oracle = OraclePeek()
        self.oracle.reset(world, obs, info)
        self.filter_peek = PeekController(PeekConfig(enabled=True))
        self._dt = float(world.config.dt)
        self._cue, self._out_of_sight = False, 0
        self._in_sight = float(world.metrics_cfg.visible_fraction_threshold)   # the SR metric's (0.2)
        if self.when == "cue":
            self.pipe.peek = PeekController(PeekConfig(enabled=True, speed_mps=0.0))

    def _pipeline_hidden(self) -> bool:
        from algorithms.tracking.state_machine import Phase
        phase = self.pipe.state.phase
        if phase in (Phase.TRACK, Phase.PREDICT):
            hidden = self.pipe.peek_hidden(phase)
            if hidden is not None:   # None: no detection ran this step, the last judgement stands
                self._cue = hidden
        else:
            self._cue = False
        return self._cue

    def _filter_guide(self, fallback: np.ndarray, info: dict) -> np.ndarray:
        from algorithms.control.peek import cross_speed, hidden_side_from_motion
        from sim.camera import bearing_and_range   # the simulator's own rho / theta, which the oracle steers on
        ground, odom = self.pipe.ground, self.pipe.odometry
        if ground is None or not ground.initialized:
            return fallback
        range_from, bearing_from, side_from = self.LAW_INPUTS[self.guide]
        rho, theta = bearing_and_range(odom.x, odom.y, odom.yaw, *map(float, ground.position))
        rho = float(info["rho"]) if range_from == "truth" else rho
        theta = float(info["theta"]) if bearing_from == "truth" else theta
        law = self.oracle.policy
        if side_from == "truth":
            cross = self.oracle.cross   # the oracle-peek's own, from this step's truth
        else:
            cross = cross_speed(ground.position, ground.velocity, np.array([odom.x, odom.y]))
        side = hidden_side_from_motion(True, cross, self.filter_peek.config)
        return np.array([law.k_rho * (rho - law.d_star), self.filter_peek.update(side, self._dt),
                         fallback[2], law.k_theta * theta])

    def act(self, obs, info) -> np.ndarray:
        from algorithms.tracking.state_machine import Phase
        a = np.array(super().act(obs, info), dtype=np.float64)
        guide = self.oracle.act(obs, info)   # every step, so its motion estimate stays current
        vf = float(info["visible_fraction"])
        self._out_of_sight = self._out_of_sight + 1 if vf < self._in_sight else 0
        gone_long = self._out_of_sight >= self.LONG_HIDDEN_STEPS
        hidden = vf < self.oracle.peek.config.max_visible
        if self.when == "hidden":
            take = hidden
        elif self.when == "partly":
            take = hidden and vf >= self._in_sight
        elif self.when == "out":
            take = vf < self._in_sight
        elif self.when == "long":
            take = gone_long
        elif self.when == "onset":
            take = hidden and not gone_long
        elif self.when == "cue":
            take = self._pipeline_hidden()
        else:
            take = self.pipe.state.phase is not Phase.TRACK
        if not take:
            self.filter_peek.reset()
            return a
        return guide if self.guide == "truth" else self._filter_guide(a, info)


def rotation(yaw: float) -> np.ndarray:
    """(2, 2) counter-clockwise rotation by ``yaw`` rad."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def odometry_in_world(drone_pose: Any, odometry: Any) -> tuple[float, np.ndarray]:
    """(yaw rad, (2,) offset m): world = R(yaw) @ p + offset for a point p of the pipeline's
    odometry frame at this step, from the simulator's true ``drone_pose`` (x, y, z, yaw) and the
    pipeline's `Odometry` (x, y, yaw) of the same instant (its drift then does not count)."""
    yaw = float(drone_pose[3]) - float(odometry.yaw)
    offset = np.asarray(drone_pose[:2], dtype=np.float64) - rotation(yaw) @ np.array([float(odometry.x), float(odometry.y)])
    return yaw, offset


class PipelineMapSlide(PipelinePolicy):
    """Diagnosis: the full pipeline, its world-frame filter's coasting (every step outside TRACK)
    turned along the simulator's true obstacles, grown as for the walkers' own paths, instead of
    running into them (`algorithms.tracking.obstacle_coast.slide_step`): what a map of the
    obstacles would be worth to the coasting (algorithms/README.md, thirty-fifth round). The
    filter's odometry frame is placed in the world by the true drone pose at each step."""

    def reset(self, world, obs, info) -> None:
        from sim.world import walkable_grid
        super().reset(world, obs, info)
        self._is_free = walkable_grid(world.occupancy_grid()).is_free   # where the walkers' A* runs
        self._pose = info["drone_pose"]
        self._wrapped = None
        self.slides = 0   # coasting steps the map turned

    def _rotation(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, d): world = R @ odometry + d at this step (`odometry_in_world`)."""
        a, d = odometry_in_world(self._pose, self.pipe.odometry)
        return rotation(a), d

    def _wrap(self, ground) -> None:
        from algorithms.tracking.obstacle_coast import slide_step
        plain = ground.predict

        def predict(dt: float, coasting: bool = False) -> None:
            if not coasting or not ground.initialized or not dt > 0:
                plain(dt, coasting)
                return
            p0, v0 = ground.position, ground.velocity
            plain(dt, coasting)
            r, d = self._rotation()
            p1, v1 = slide_step(r @ p0 + d, r @ v0, dt, self._is_free)
            if np.array_equal(v1, r @ v0):   # the plain step was free (or nothing to slide along)
                return
            decay = math.exp(-dt / ground.config.velocity_tau_s)
            ground.set_motion(r.T @ (p1 - d), r.T @ v1 * decay)
            self.slides += 1

        ground.predict = predict
        self._wrapped = ground

    def act(self, obs, info) -> np.ndarray:
        self._pose = info["drone_pose"]
        ground = self.pipe.ground
        if ground is not None and ground is not self._wrapped:
            self._wrap(ground)
        return super().act(obs, info)
