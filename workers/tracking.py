"""Kalman tracking worker: `python -m workers.tracking`.

Runs the *same* OA-VAT online loop as the lock-step benchmarks (`algorithms.pipeline.
OAVATPipeline`, Algorithm 1: correlation-filter tracker with confidence c_t, confidence-aware
Kalman filter, drift correction, local-then-global re-detection, phases detect -> track ->
predict -> plan), fed with the detection worker's candidates and features instead of running the
segmenter and descriptor itself:

- `Detections` from the detection worker (boxes + descriptor features of one frame) are handed to
  the pipeline for the next frame it sees (`step(..., detections=...)`); frames without fresh
  detections run the tracker alone, as the lock-step pipeline does between detector frames;
- the prototype is the detection worker's: a new target version starts over, EMA updates (made
  there, off this hot path) replace the vector; this worker never updates it itself. The
  detection worker republishes its prototype every second, so a restarted tracker picks it up;
- the motion the vehicle reported flying (`VelocityCommand.flown` on `cmd/velocity`), else the
  command the service actually sent, drives the pipeline's ego-motion compensation (the yaw in
  the Kalman box, the dead reckoning of the world-frame coasting); of the pipeline's own action
  only the sideways speed goes out (`TrackState.lateral`: the peek's slide, which the service's
  merge adds to its box controller's command; forward, vertical and yaw are the merge's own, on
  the box extrapolated to the present); while coasting the published box is the pipeline's
  prediction (world-frame when `PipelineConfig.ground_coast` is on).

Publishes one `TrackState` per frame.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Any, Optional

import numpy as np

from algorithms.perception.prototype import Prototype
from algorithms.perception.stage import Detections as FrameDetections
from algorithms.pipeline import OAVATPipeline
from algorithms.pipeline_config import PipelineConfig, calibrated_config
from algorithms.tracking.ortrack import ORTrackConfig, ORTrackTracker
from algorithms.tracking.state_machine import StateMachineConfig
from algorithms.types import Candidate
from protocol import Detections, FrameDecoder, Keys, MessageDecoder, PrototypeUpdate, TrackState, VelocityCommand
from workers.components import make_descriptor
from workers.runtime import FrameNumbering, Input, Output, worker_main


class _NoSegmenter:
    """The detection worker segments; the pipeline here only ever gets injected detections."""

    def segment(self, image_rgb: np.ndarray, aux: Any = None) -> list[Candidate]:
        raise RuntimeError("the tracking worker does not segment: detections come from the detection worker")


def to_frame_detections(msg: Detections, dim: int) -> FrameDetections:
    """Wire `Detections` -> the pipeline's detections (boxes px, features (N, D) float32)."""
    n = len(msg.candidates)
    cands = [Candidate(np.asarray(c.box, dtype=np.float64), None, float(c.score)) for c in msg.candidates]
    if msg.feature_dims != dim or len(msg.features) != n * dim * 4:
        raise ValueError(f"detections carry {msg.feature_dims}-D features ({len(msg.features)} bytes) "
                         f"for {n} candidates; the prototype is {dim}-D")
    feats = np.frombuffer(msg.features, dtype="<f4").reshape(n, dim) if n else np.zeros((0, dim), np.float32)
    return FrameDetections(cands, feats.astype(np.float32))


class TrackingLogic:
    name = "tracking"
    trigger = "frame"

    def __init__(self, config: Optional[PipelineConfig] = None, descriptor: str = "hsv",
                 descriptor_weights: str = "", max_detection_lag: int = 6) -> None:
        self.descriptor = make_descriptor(descriptor, descriptor_weights)
        base = calibrated_config(config or PipelineConfig(), self.descriptor.name)
        # EMA is the detection worker's job; this copy of the prototype only follows its updates
        self.config = dataclasses.replace(base, ema=dataclasses.replace(base.ema, mode="none"))
        self.max_detection_lag = max_detection_lag
        self.pipeline: Optional[OAVATPipeline] = None
        self._version = -1  # the detection worker's target version the pipeline tracks
        self._used_det = -1
        self._seq = 0
        self._key_state = ""
        self._numbering = FrameNumbering()

    def bind(self, keys: Keys) -> "TrackingLogic":
        self._key_state = keys.track_state
        return self

    def inputs(self, keys: Keys) -> dict[str, Input]:
        return {"frame": Input(keys.frame, FrameDecoder()),
                "detections": Input(keys.detections, MessageDecoder(Detections)),
                "command": Input(keys.cmd_velocity, MessageDecoder(VelocityCommand)),
                "prototype": Input(keys.prototype, MessageDecoder(PrototypeUpdate), policy="fifo")}

    def on_event(self, name: str, msg: Any, now: float) -> list[Output]:
        if name != "prototype":
            return []
        vec = np.frombuffer(msg.vector, dtype="<f4").astype(np.float32)
        if self.pipeline is None or msg.version != self._version:
            # a new target (or we were restarted): start over on the detection worker's prototype
            proto = Prototype(vec, msg.descriptor or self.descriptor.name, {"version": msg.version})
            self.pipeline = OAVATPipeline(self.config, proto, _NoSegmenter(), self.descriptor)
            self._version, self._used_det = msg.version, -1
        else:
            self.pipeline.detection.updater.set_vector(vec)
        return []

    def step(self, trigger: Any, latest: dict[str, Any], now: float) -> list[Output]:
        t0 = time.perf_counter()
        header, pixels = trigger
        seq = header.frame_seq
        h, w = pixels.shape[:2]
        if self._numbering.restarted(seq) and self.pipeline is not None:
            # the service restarted (new frame numbers, maybe a new clock): start over on the same
            # target, with the prototype as the detection worker last sent it
            proto = Prototype(self.pipeline.detection.prototype, self.descriptor.name, {"version": self._version})
            self.pipeline = OAVATPipeline(self.config, proto, _NoSegmenter(), self.descriptor)
            self._used_det = -1
        if self.pipeline is None:  # no target yet
            self._seq += 1
            return [(self._key_state, TrackState(phase="detect", frame_width=w, frame_height=h,
                                                 seq=self._seq, stamp=now, frame_seq=seq))]
        det_msg: Optional[Detections] = latest.get("detections")
        dets = None
        if (det_msg is not None and self._used_det < det_msg.frame_seq <= seq
                and seq - det_msg.frame_seq <= self.max_detection_lag):
            dets = to_frame_detections(det_msg, self.pipeline.detection.prototype.size)
            self._used_det = det_msg.frame_seq
        cmd: Optional[VelocityCommand] = latest.get("command")
        # the ego-motion the Kalman box and the world-frame coasting must take out: what the
        # vehicle reported flying when the last command went out, else what it was told to fly
        # (hover, idle and land carry their own zeros)
        if cmd is None:
            flown = np.zeros(4)
        elif cmd.flown is not None:
            flown = np.array(cmd.flown, dtype=np.float64)
        else:
            flown = np.array([cmd.v_forward, cmd.v_lateral, cmd.v_vertical, cmd.yaw_rate])
        res = self.pipeline.step(pixels, header.stamp, detections=dets, executed_action=flown)
        kf = self.pipeline.tracking.kalman
        coasting = res.phase.value in ("predict", "plan") and res.predicted_box is not None
        # what the controller and the planner should see: amodal size; while coasting, the
        # pipeline's prediction (the world-frame one when that is on)
        box = self.pipeline.amodal(res.predicted_box if coasting else kf.box)
        plan_box = self.pipeline.amodal(res.plan_box) if coasting else None
        # the image velocity the merge extrapolates with: the box filter's while tracking; none
        # for a coasting prediction (a projection of the ground filter, whose image motion is not
        # that filter's velocity)
        vel = np.zeros(4) if coasting else kf.velocity
        kalman = None if box is None else tuple(float(v) for v in np.concatenate([box, vel]))
        # the box controller's lateral speed is 0 (the paper's PID): the pipeline's is its slide
        lateral = float(res.action[1]) if res.phase.value in ("track", "predict") and np.isfinite(res.action[1]) else 0.0
        self._seq += 1
        return [(self._key_state, TrackState(
            phase=res.phase.value, frame_width=w, frame_height=h,
            box=None if box is None else tuple(float(v) for v in box),
            plan_box=None if plan_box is None else tuple(float(v) for v in plan_box), confidence=float(res.confidence),
            kalman=kalman, lost_frames=self.pipeline.state.lost_frames,
            events=[f"{e.src.value}->{e.dst.value}:{e.reason}" for e in res.events],
            latency_ms=(time.perf_counter() - t0) * 1e3, lateral=lateral, seq=self._seq, stamp=now,
            frame_seq=seq))]


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--kalman", default="confidence", choices=["confidence", "linear", "none"])
    p.add_argument("--eta-c", type=float, default=0.5)
    p.add_argument("--plan-after", type=int, default=10, help="lost frames before the PLAN phase")
    p.add_argument("--give-up-after", type=int, default=300)
    p.add_argument("--descriptor", default="hsv", choices=["hsv", "dinov3"])
    p.add_argument("--descriptor-weights", default="")
    p.add_argument("--tracker", default="dcf", choices=["dcf", "ortrack"],
                   help="the tracker T: the CPU correlation filter, or ORTrack from a checkout")
    p.add_argument("--ortrack-project", default="", help="--tracker ortrack: the checkout's root")
    p.add_argument("--ortrack-model", default="deit_tiny_patch16_224", help="experiments/ortrack/<model>.yaml")
    p.add_argument("--ortrack-weights", default="", help="ORTrack checkpoint (default: the checkout's own place)")
    p.add_argument("--no-peek", dest="peek", action="store_false",
                   help="no sideways slide away from the side a partly hidden target walked behind "
                        "(algorithms/control/peek.py; on by default)")
    p.add_argument("--camera-hfov-deg", type=float, default=70.2,
                   help="horizontal FOV for the ego-motion compensation and the world-frame coasting "
                        "(Tello 70.2; 0 = both off)")


def _make(args: argparse.Namespace) -> TrackingLogic:
    base = PipelineConfig()
    if args.tracker == "ortrack":
        base = dataclasses.replace(base, tracker=ORTrackConfig(args.ortrack_project, model=args.ortrack_model,
                                                               checkpoint=args.ortrack_weights))
    cfg = dataclasses.replace(base, eta_c=args.eta_c, camera_hfov_deg=args.camera_hfov_deg,
                              kalman=dataclasses.replace(base.kalman, mode=args.kalman),
                              peek=dataclasses.replace(base.peek, enabled=args.peek),
                              state=StateMachineConfig(plan_after=args.plan_after, give_up_after=args.give_up_after))
    if isinstance(cfg.tracker, ORTrackConfig):
        ORTrackTracker(cfg.tracker)  # loads the checkout and its weights once now: fail at start, clearly
    return TrackingLogic(cfg, args.descriptor, args.descriptor_weights).bind(Keys(args.vehicle))


def main(argv: Optional[list[str]] = None) -> int:
    return worker_main(_make, _args, argv)


if __name__ == "__main__":
    raise SystemExit(main())
