"""Detection / prototype-EMA worker: `python -m workers.detection`.

Per frame (latest wins): segment the target's category, describe every candidate, match it to
the online prototype (Eq. 4, near the predicted box first when the target is lost) and publish
`Detections`. Off the hot path, for the frames the tracking worker tracked confidently, it runs
the gated prototype EMA (Eq. 5) and publishes each accepted `PrototypeUpdate`; the people seen
beside the tracked target there teach its distractor memory, which keeps them out of `best` and
out of the EMA (the tracking worker's pipeline keeps a memory of its own, taught the same way).
The reference image arrives on the `detect/target` queryable (the service forwards it).
"""
from __future__ import annotations

import argparse
import logging
import time
from collections import OrderedDict
from typing import Any, Optional

import numpy as np

from algorithms.perception.ema import EMAConfig
from algorithms.perception.prototype import Prototype, build_prototype
from algorithms.perception.segmenter import GivenTarget
from algorithms.perception.stage import Detections as StageDetections, DetectionStage, whole_views
from algorithms.pipeline_config import PipelineConfig, calibrated_config
from protocol import (CandidateMsg, CategoryLabels, Detections, FrameDecoder, Keys, MessageDecoder,
                      PrototypeUpdate, TrackState)
from workers.components import decode_reference, make_descriptor, make_segmenter
from workers.runtime import FrameNumbering, Input, Output, worker_main

log = logging.getLogger(__name__)

PROTOTYPE_REPUBLISH_S = 1.0


class DetectionLogic:
    """Pure worker logic (no Zenoh): see `tests/unit/workers`."""

    name = "detection"

    def __init__(self, segmenter: str = "sim", descriptor: str = "hsv", weights: str = "",
                 descriptor_weights: str = "", eta_s: Optional[float] = None, ema: Optional[EMAConfig] = None,
                 augment: bool = True, history: int = 16) -> None:
        """`eta_s` None and the EMA gates: calibrated for the descriptor (`calibrated_config`)."""
        self.segmenter_name = segmenter
        self.segmenter = make_segmenter(segmenter, weights)
        self.descriptor = make_descriptor(descriptor, descriptor_weights)
        cal = calibrated_config(PipelineConfig(ema=ema or EMAConfig()), self.descriptor.name)
        self.eta_s = cal.eta_s if eta_s is None else eta_s
        self.ema, self.augment = cal.ema, augment
        self.stage: Optional[DetectionStage] = None
        self.version = 0
        self.trigger = "labels" if segmenter == "sim" else "frame"
        self._frames: OrderedDict[int, np.ndarray] = OrderedDict()
        self._dets: OrderedDict[int, StageDetections] = OrderedDict()
        self._history = history
        self._last_ema_frame = -1
        self._last_proto_pub = -1e9
        self._seq = 0
        self._numbering = FrameNumbering()

    def inputs(self, keys: Keys) -> dict[str, Input]:
        ins = {"frame": Input(keys.frame, FrameDecoder()),
               "track": Input(keys.track_state, MessageDecoder(TrackState))}
        if self.segmenter_name == "sim":
            ins["labels"] = Input(keys.labels, MessageDecoder(CategoryLabels))
        return ins

    def queries(self, keys: Keys) -> dict[str, str]:
        return {"target": keys.target}

    # -- the reference image --------------------------------------------------------------------
    def set_target(self, payload: bytes) -> Prototype:
        """Build the offline prototype (Eq. 3) from a reference image. Raises ValueError subclasses
        (NoTargetError, AmbiguousTargetError, undecodable image) with a clear message."""
        rgb, target = decode_reference(payload)
        if target is not None:  # a cut-out: its alpha is the mask, nothing to segment
            proto = build_prototype(rgb, GivenTarget(target), self.descriptor, augment=self.augment)
        elif self.segmenter_name == "sim":
            raise ValueError("with the simulator's segmenter the reference must be a cut-out PNG "
                             "(alpha = target mask)")
        else:
            proto = build_prototype(rgb, self.segmenter, self.descriptor, augment=self.augment)
        self.stage = DetectionStage(self.segmenter, self.descriptor, proto, self.eta_s, self.ema)
        self.version += 1
        return proto

    def on_query(self, name: str, payload: bytes, now: float) -> tuple[bool, bytes, list[Output]]:
        try:
            proto = self.set_target(payload)
        except ValueError as exc:
            return False, f"reference refused: {exc}".encode(), []
        msg = f"prototype v{self.version} ({proto.descriptor_name}, {proto.dim}-D, {proto.metadata.get('n_aug', 0)} augmentations)"
        return True, msg.encode(), [(self._keys_prototype, self._proto_msg("offline", now))]

    _keys_prototype = ""

    def _proto_msg(self, source: str, now: float) -> PrototypeUpdate:
        assert self.stage is not None
        self._seq += 1
        self._last_proto_pub = now
        vec = self.stage.prototype.astype("<f4")
        return PrototypeUpdate(version=self.version, dims=int(vec.size), vector=vec.tobytes(), source=source,
                               descriptor=self.descriptor.name, seq=self._seq, stamp=now)

    def on_event(self, name: str, msg: Any, now: float) -> list[Output]:
        return []

    # -- per frame ------------------------------------------------------------------------------
    def _remember(self, store: OrderedDict, seq: int, value: Any) -> None:
        store[seq] = value
        while len(store) > self._history:
            store.popitem(last=False)

    def step(self, trigger: Any, latest: dict[str, Any], now: float) -> list[Output]:
        frame = latest.get("frame")
        if frame is None:
            return []
        header, pixels = frame
        if self._numbering.restarted(header.frame_seq):  # the service restarted: new frame numbers
            self._frames.clear()
            self._dets.clear()
            self._last_ema_frame = -1
        self._remember(self._frames, header.frame_seq, pixels)
        aux = None
        if self.segmenter_name == "sim":
            labels: CategoryLabels = trigger
            pixels = self._frames.get(labels.frame_seq)
            if pixels is None:
                return []  # its frame is gone (we are behind): skip, the next one will do
            aux = np.frombuffer(labels.data, np.uint8).reshape(labels.height, labels.width)
            frame_seq = labels.frame_seq
        else:
            frame_seq = header.frame_seq
        if self.stage is None:
            return []
        t0 = time.perf_counter()
        track: Optional[TrackState] = latest.get("track")
        outputs: list[Output] = []
        if now - self._last_proto_pub >= PROTOTYPE_REPUBLISH_S:  # a (re)started tracker needs it
            outputs.append((self._keys_prototype, self._proto_msg("current", now)))
        outputs += self._enhance(track, now)
        det = self.stage.detect(pixels, aux)
        self._remember(self._dets, frame_seq, det)
        near = None
        if track is not None and track.phase != "track" and track.box is not None:
            near = np.asarray(track.box, dtype=np.float64)
        known = self.stage.known_distractors(det, whole_views(det.boxes, pixels.shape[1::-1])) if len(det) else None
        res = self.stage.match(det, near=near, allowed=None if known is None else ~known)
        h, w = pixels.shape[:2]
        cands = [CandidateMsg(box=tuple(float(v) for v in c.box), score=float(c.score),
                              similarity=float(res.scores[i])) for i, c in enumerate(det.candidates)]
        self._seq += 1
        feats = np.ascontiguousarray(det.features, dtype="<f4")
        outputs.append((self._keys_detections, Detections(
            frame_width=w, frame_height=h, candidates=cands, best=res.index, prototype_version=self.version,
            latency_ms=(time.perf_counter() - t0) * 1e3, features=feats.tobytes(),
            feature_dims=int(self.descriptor.dim), seq=self._seq, stamp=now, frame_seq=frame_seq)))
        return outputs

    _keys_detections = ""

    def _enhance(self, track: Optional[TrackState], now: float) -> list[Output]:
        """Gated EMA on a confidently tracked frame we still hold (once per frame)."""
        if (self.stage is None or track is None or track.phase != "track" or track.box is None
                or track.frame_seq <= self._last_ema_frame):
            return []
        pixels = self._frames.get(track.frame_seq)
        det = self._dets.get(track.frame_seq)
        if pixels is None:
            return []
        self._last_ema_frame = track.frame_seq
        box = np.asarray(track.box, dtype=np.float64)
        feat, j = self.stage.target_feature(pixels, det, box, 0.5)
        # the people beside the confidently tracked target are not it: the enhancement (and the
        # tracking worker's own memory, taught the same way) will refuse them later
        self.stage.distractors.expire(now)
        self.stage.learn_distractors(det, j, now, whole_views(det.boxes, pixels.shape[1::-1]) if det else None)
        decision = self.stage.enhance(feat, det, box, j)
        if not decision.applied:
            return []
        return [(self._keys_prototype, self._proto_msg(self.stage.updater.config.mode, now))]

    def bind(self, keys: Keys) -> "DetectionLogic":
        self._keys_detections, self._keys_prototype = keys.detections, keys.prototype
        return self


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--segmenter", default="sim", choices=["sim", "ssd", "yoloe"])
    p.add_argument("--segmenter-weights", default="")
    p.add_argument("--descriptor", default="hsv", choices=["hsv", "dinov3"])
    p.add_argument("--descriptor-weights", default="")
    p.add_argument("--eta-s", type=float, default=None,
                   help="prototype-match threshold (default: calibrated for the descriptor; paper 0.5 for DINOv3)")
    p.add_argument("--ema", default="ema", choices=["ema", "average", "none"])
    p.add_argument("--no-augment", action="store_true")


def _make(args: argparse.Namespace) -> DetectionLogic:
    return DetectionLogic(args.segmenter, args.descriptor, args.segmenter_weights, args.descriptor_weights,
                          args.eta_s, EMAConfig(mode=args.ema), not args.no_augment).bind(Keys(args.vehicle))


def main(argv: Optional[list[str]] = None) -> int:
    return worker_main(_make, _args, argv)


if __name__ == "__main__":
    raise SystemExit(main())
