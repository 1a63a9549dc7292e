"""Kalman tracking worker: `python -m workers.tracking`.

Per frame: the correlation-filter tracker with confidence c_t and the confidence-aware Kalman
filter (Algorithm 1), driven by the tracking state machine (detect -> track -> predict -> plan).
Acquisition and re-detection come from the detection worker's `Detections` (its best match
above eta_s); the tracker is initialised on the exact frame the match was made on and caught up
over the frames since. The tracker's appearance term is the detection worker's similarity of the
candidate that overlaps the tracked box. Publishes one `TrackState` per frame.
"""
from __future__ import annotations

import argparse
import time
from collections import OrderedDict
from typing import Any, Optional

import numpy as np

from algorithms.pipeline import TrackingStage
from algorithms.tracking.kalman import KalmanConfig
from algorithms.tracking.sot import DCFConfig
from algorithms.tracking.state_machine import Phase, StateMachineConfig, TrackStateMachine
from algorithms.types import iou_matrix
from protocol import Detections, FrameDecoder, Keys, MessageDecoder, PrototypeUpdate, TrackState
from workers.runtime import Input, Output, worker_main


class TrackingLogic:
    name = "tracking"
    trigger = "frame"

    def __init__(self, kalman_mode: str = "confidence", eta_c: float = 0.5, plan_after: int = 10,
                 give_up_after: int = 300, history: int = 32, max_detection_lag: int = 12) -> None:
        self.eta_c = eta_c
        self.stage = TrackingStage(DCFConfig(), KalmanConfig(mode=kalman_mode, eta_c=eta_c))
        self.stage.tracker.appearance = self._appearance
        self.sm = TrackStateMachine(StateMachineConfig(plan_after=plan_after, give_up_after=give_up_after))
        self.frames: OrderedDict[int, tuple[float, np.ndarray]] = OrderedDict()
        self.history = history
        self.max_detection_lag = max_detection_lag
        self._det: Optional[Detections] = None
        self._used_det = -1
        self._last_stamp: Optional[float] = None
        self._current_seq = -1
        self._seq = 0
        self._key_state = ""

    def bind(self, keys: Keys) -> "TrackingLogic":
        self._key_state = keys.track_state
        return self

    def inputs(self, keys: Keys) -> dict[str, Input]:
        return {"frame": Input(keys.frame, FrameDecoder()),
                "detections": Input(keys.detections, MessageDecoder(Detections)),
                "prototype": Input(keys.prototype, MessageDecoder(PrototypeUpdate), policy="fifo")}

    def on_event(self, name: str, msg: Any, now: float) -> list[Output]:
        if name == "prototype" and msg.source == "offline":  # a new target: start over
            self.sm.reset()
            self.stage.kalman.clear()
            self._used_det = -1
        return []

    def _appearance(self, frame: np.ndarray, box: np.ndarray) -> Optional[float]:
        det = self._det
        if det is None or self._current_seq - det.frame_seq > 3:
            return None  # no recent appearance evidence: PSR alone decides
        if not det.candidates:
            return 0.0  # nothing of the category where we look: occluded or gone
        boxes = np.array([c.box for c in det.candidates], dtype=np.float64)
        ious = iou_matrix(box, boxes)[0]
        j = int(np.argmax(ious))
        return float(det.candidates[j].similarity) if ious[j] >= 0.3 else 0.0

    def _acquire(self, det: Detections) -> bool:
        """Initialise on the detection's own frame, then catch up to the present."""
        stored = self.frames.get(det.frame_seq)
        if stored is None or det.best is None:
            return False
        self.stage.acquire(stored[1], np.asarray(det.candidates[det.best].box, dtype=np.float64))
        prev = stored[0]
        for seq, (stamp, pixels) in self.frames.items():
            if seq > det.frame_seq and seq != self._current_seq:
                self.stage.track(pixels, max(stamp - prev, 0.0))
                prev = stamp
        self._catchup_stamp = prev
        return True

    def step(self, trigger: Any, latest: dict[str, Any], now: float) -> list[Output]:
        t0 = time.perf_counter()
        header, pixels = trigger
        seq, stamp = header.frame_seq, header.stamp
        self._current_seq = seq
        self.frames[seq] = (stamp, pixels)
        while len(self.frames) > self.history:
            self.frames.popitem(last=False)
        dt = 0.0 if self._last_stamp is None else max(stamp - self._last_stamp, 0.0)
        self._last_stamp = stamp
        det = latest.get("detections")
        self._det = det
        phase = self.sm.phase
        conf = 0.0
        if phase == Phase.TRACK:
            out = self.stage.track(pixels, dt)
            conf = out.confidence
            events = self.sm.step(confident=conf >= self.eta_c)
        else:
            matched = False
            fresh = (det is not None and det.best is not None and det.frame_seq > self._used_det
                     and seq - det.frame_seq <= self.max_detection_lag)
            if fresh and self._acquire(det):
                self._used_det = det.frame_seq
                matched, conf = True, 1.0
                self.stage.track(pixels, max(stamp - self._catchup_stamp, 0.0))
            elif self.stage.kalman.initialized:
                self.stage.coast(dt)
            events = self.sm.step(matched=matched)
            if self.sm.phase == Phase.DETECT and phase != Phase.DETECT:
                self.stage.kalman.clear()
        box = self.stage.kalman.box
        kalman = None
        if box is not None:
            kalman = tuple(float(v) for v in np.concatenate([box, self.stage.kalman.velocity]))
        self._seq += 1
        h, w = pixels.shape[:2]
        state = TrackState(
            phase=self.sm.phase.value, frame_width=w, frame_height=h,
            box=None if box is None else tuple(float(v) for v in box), confidence=float(conf), kalman=kalman,
            lost_frames=self.sm.lost_frames, events=[f"{e.src.value}->{e.dst.value}:{e.reason}" for e in events],
            latency_ms=(time.perf_counter() - t0) * 1e3, seq=self._seq, stamp=now, frame_seq=seq)
        return [(self._key_state, state)]


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--kalman", default="confidence", choices=["confidence", "linear", "none"])
    p.add_argument("--eta-c", type=float, default=0.5)
    p.add_argument("--plan-after", type=int, default=10, help="lost frames before the PLAN phase")
    p.add_argument("--give-up-after", type=int, default=300)


def _make(args: argparse.Namespace) -> TrackingLogic:
    return TrackingLogic(args.kalman, args.eta_c, args.plan_after, args.give_up_after).bind(Keys(args.vehicle))


def main(argv: Optional[list[str]] = None) -> int:
    return worker_main(_make, _args, argv)


if __name__ == "__main__":
    raise SystemExit(main())
