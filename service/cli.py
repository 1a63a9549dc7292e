"""`oavat`: one command, many subcommands. Each lives in its own module with a `main(argv)`;
this file only dispatches (imports are lazy so `oavat operator` does not load torch)."""
from __future__ import annotations

import importlib
import sys
from typing import Optional

# command words -> "module:function"
COMMANDS: dict[tuple[str, ...], tuple[str, str]] = {
    ("demo",): ("service.demo:main", "run the simulator as a virtual drone with the full service"),
    ("serve",): ("service.daemon:main", "the ground-station daemon (same as oavat-serve)"),
    ("operator",): ("service.operator_client:main", "remote operator client (status, set-target, arm, ...)"),
    ("telemetry",): ("service.telemetry_client:main", "subscribe to telemetry; print or record JSON lines"),
    ("sim-tello",): ("sim.tello.emulator:main", "Tello SDK emulator on loopback (UDP), camera = simulator"),
    ("bench", "hotloop"): ("bench.hotloop:main", "hot-loop latency benchmark (H.264 at 35 FPS)"),
    ("bench", "track"): ("bench.track:main", "closed-loop tracking benchmark in the simulator"),
    ("bench", "prototype"): ("bench.prototype_sep:main", "prototype separation: similarity to target vs distractors (Fig. 4c)"),
    ("bench", "perception"): ("bench.perception:main", "CPU speed of tracker, detection and descriptors"),
    ("bench", "confidence"): ("bench.confidence:main", "does the tracker's confidence flag off-target boxes (AUC)"),
    ("bench", "candidates"): ("bench.candidates:main", "what re-detection saw, step by step, in one episode"),
    ("bench", "compare"): ("bench.compare:main", "paired comparison of two trackers' bench track results (SR / AR intervals)"),
    ("bench", "coasting"): ("bench.coasting:main", "world-frame prediction error while the target is unseen, by predictor"),
    ("bench", "decode-latency"): ("bench.decode_latency:main", "H.264 decoder latency by framing (ours vs FFmpeg's parser)"),
    ("bench", "dinov3-latency"): ("bench.dinov3_latency:main", "DINOv3 descriptor latency by architecture, size, device, precision"),
    ("bench", "planner-latency"): ("bench.planner.latency:main", "planner latency per DDIM steps, torch vs fast CPU copy"),
    ("prototype", "build"): ("service.prototype_cli:main", "build a target prototype from reference images"),
    ("eval-video",): ("bench.eval_video:main", "passive evaluation on videos with ground-truth boxes"),
    ("planner", "collect"): ("bench.planner.collect:main", "generate the planning data set"),
    ("planner", "relabel"): ("bench.planner.relabel:main", "re-plan a data set's expert paths with another expert"),
    ("planner", "train"): ("bench.planner.train:main", "train the diffusion planner"),
    ("planner", "train-freespace"): ("bench.planner.freespace_train:main", "train the planner's free-space critic"),
    ("planner", "world-frames"): ("bench.planner.world_frames:main",
                                  "critic frames from the tracking world in random arenas (collect / eval)"),
    ("planner", "world-states"): ("bench.planner.world_states:main",
                                  "hidden-target plan states from the tracking world in random arenas"),
    ("planner", "eval"): ("bench.planner.eval:main", "evaluate planners on held-out samples"),
    ("planner", "export"): ("bench.planner.export:main", "slim a training checkpoint into the shipped one"),
    ("planner", "replay"): ("bench.planner.replay:main", "re-plan closed-loop plan states with each planner variant"),
}


def _usage() -> str:
    lines = ["usage: oavat COMMAND [ARGS...]", "", "commands:"]
    for words, (_, help_text) in COMMANDS.items():
        lines.append(f"  {' '.join(words):<20} {help_text}")
    return "\n".join(lines)


def main(argv: Optional[list[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    for words in sorted(COMMANDS, key=len, reverse=True):
        if tuple(argv[:len(words)]) == words:
            target, _ = COMMANDS[words]
            module_name, func = target.split(":")
            module = importlib.import_module(module_name)
            result = getattr(module, func)(argv[len(words):])
            return int(result or 0)
    print(f"oavat: unknown command {' '.join(argv[:2])!r}\n\n{_usage()}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
