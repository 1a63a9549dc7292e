"""Train the planner's free-space critic (``algorithms.planning.freespace``) on a planning data set.

Targets: each sample's occupancy grid inflated by the drone radius, resampled into the tracker's
body frame (``body_frame_labels``). Binary cross-entropy, AdamW with cosine decay, random
horizontal flips (image mirrored, grid columns reversed: y -> -y), the fixed index-based split of
``bench.planner.dataset``. Reports per epoch the validation BCE and IoU of occupied cells at 0.5;
writes ``best.pt`` (float32), ``history.json`` to ``--out`` and, with ``--export``, a float16 copy
with the command and log tail in its metadata (the shipped file). ``--frames DIR`` adds the train
split of a world frames folder (``bench.planner.world_frames``: the tracking world's own look, in
random arenas) to the training samples, reports its val split too and keeps the epoch of the
lowest mean of the two validation BCEs. Blocking, CPU bound.

CLI: ``python -m bench.planner.freespace_train --data DIR --out DIR [--epochs N] [--export FILE]``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from torch.nn import functional as F

from algorithms.planning.freespace import FreeSpaceConfig, FreeSpaceNet, body_frame_labels, save_freespace
from bench.planner.dataset import load_arrays, read_manifest
from sim.occupancy import OccupancyGrid

FIELDS = ("image", "grid", "grid_origin", "tracker_pose", "index")


def make_labels(arrays: dict[str, np.ndarray], resolution: float, drone_radius_m: float,
                config: FreeSpaceConfig) -> np.ndarray:
    """(N, rows, cols) bool body-frame targets of every sample (inflated by the drone radius)."""
    out = np.zeros((len(arrays["index"]), *config.shape), dtype=bool)
    for k in range(len(out)):
        origin = tuple(float(v) for v in arrays["grid_origin"][k])
        inflated = OccupancyGrid(np.asarray(arrays["grid"][k], bool), resolution, origin).inflate(drone_radius_m)
        out[k] = body_frame_labels(inflated.occupied, origin, resolution, arrays["tracker_pose"][k].astype(np.float64),
                                   config)
    return out


def _batch(images: np.ndarray, labels: np.ndarray, idx: np.ndarray, flip: np.ndarray | None):
    img, lab = images[idx], labels[idx]
    if flip is not None and flip.any():
        img, lab = img.copy(), lab.copy()
        img[flip] = img[flip][:, :, ::-1]
        lab[flip] = lab[flip][:, :, ::-1]   # columns run along y, symmetric about 0
    return torch.from_numpy(np.ascontiguousarray(img)), torch.from_numpy(np.ascontiguousarray(lab)).float()


@torch.no_grad()
def evaluate(net: FreeSpaceNet, images: np.ndarray, labels: np.ndarray, batch: int = 256) -> dict[str, float]:
    net.eval()
    bce, inter, union = 0.0, 0, 0
    for s in range(0, len(images), batch):
        idx = np.arange(s, min(len(images), s + batch))
        img, lab = _batch(images, labels, idx, None)
        logit = net(img)
        bce += float(F.binary_cross_entropy_with_logits(logit, lab, reduction="sum"))
        pred, true = logit > 0, lab > 0.5
        inter += int((pred & true).sum())
        union += int((pred | true).sum())
    net.train()
    return {"bce": bce / max(labels.size, 1), "iou": inter / max(union, 1)}


def train(data: str, out: str, epochs: int = 8, batch_size: int = 64, lr: float = 1e-3, seed: int = 0,
          threads: int = 1, train_limit: int | None = None, progress: Callable[[str], None] = print,
          frames: str | None = None) -> dict:
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    man = read_manifest(data)
    resolution = float(man["grid"]["resolution"])
    radius = float(man["config"]["expert"]["drone_radius_m"])
    cfg = FreeSpaceConfig()
    t0 = time.monotonic()
    tr, va = load_arrays(data, "train", FIELDS), load_arrays(data, "val", FIELDS)
    if train_limit is not None:
        tr = {k: v[:train_limit] for k, v in tr.items()}
    ytr, yva = make_labels(tr, resolution, radius, cfg), make_labels(va, resolution, radius, cfg)
    fva = None
    if frames:
        from bench.planner.world_frames import load_frames
        ftr, fva = load_frames(frames, "train"), load_frames(frames, "val")
        if train_limit is not None:
            ftr = (ftr[0][:train_limit], ftr[1][:train_limit])
        if ftr[1].shape[1:] != ytr.shape[1:]:
            raise ValueError(f"world frames {frames!r}: labels {ftr[1].shape[1:]}, the critic's grid is {ytr.shape[1:]}")
        tr = {"image": np.concatenate([tr["image"], ftr[0]])}
        ytr = np.concatenate([ytr, ftr[1]])
    progress(f"freespace: {len(ytr)} train / {len(yva)} val samples"
             + (f" (+ {len(fva[0])} world frames val)" if fva is not None else "")
             + f", labels in {time.monotonic() - t0:.0f} s, occupied fraction {ytr.mean():.3f}")
    net = FreeSpaceNet(cfg)
    net.train()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(1, len(ytr) // batch_size)
    total = epochs * steps_per_epoch
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, total) / total)))
    history: dict = {"epoch": [], "train_bce": [], "val_bce": [], "val_iou": [], "seconds": []}
    if fva is not None:
        history.update(frames_val_bce=[], frames_val_iou=[])
    best = math.inf
    for epoch in range(epochs):
        rng = np.random.default_rng([seed, epoch])
        order = rng.permutation(len(ytr))
        t_ep, run = time.monotonic(), 0.0
        for b in range(steps_per_epoch):
            idx = np.sort(order[b * batch_size:(b + 1) * batch_size])
            img, lab = _batch(tr["image"], ytr, idx, rng.random(len(idx)) < 0.5)
            loss = F.binary_cross_entropy_with_logits(net(img), lab)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            lv = loss.item()
            run = 0.98 * run + 0.02 * lv if b else lv
            if (b + 1) % 50 == 0:
                progress(f"epoch {epoch + 1}/{epochs} step {b + 1}/{steps_per_epoch} bce {run:.4f}")
        m = evaluate(net, va["image"], yva)
        for key, val in (("epoch", epoch + 1), ("train_bce", run), ("val_bce", m["bce"]), ("val_iou", m["iou"]),
                         ("seconds", time.monotonic() - t_ep)):
            history[key].append(val)
        msg, score, meta = "", m["bce"], {"val_bce": m["bce"], "val_iou": m["iou"]}
        if fva is not None:
            fm = evaluate(net, fva[0], fva[1])
            history["frames_val_bce"].append(fm["bce"])
            history["frames_val_iou"].append(fm["iou"])
            msg, score = f", world frames val bce {fm['bce']:.4f} iou {fm['iou']:.3f}", 0.5 * (m["bce"] + fm["bce"])
            meta.update(frames=frames, frames_val_bce=fm["bce"], frames_val_iou=fm["iou"])
        progress(f"epoch {epoch + 1}: val bce {m['bce']:.4f} iou {m['iou']:.3f}{msg} ({history['seconds'][-1]:.0f} s)")
        if score < best:
            best = score
            save_freespace(outp / "best.pt", net, meta={"data": data, "epoch": epoch + 1, "seed": seed, **meta})
        (outp / "history.json").write_text(json.dumps(history, indent=1))
    return history


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="oavat planner train-freespace", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--train-limit", type=int, default=None, help="use at most N training samples (smoke runs)")
    ap.add_argument("--export", default=None, help="also write a float16 copy of best.pt here (the shipped file)")
    ap.add_argument("--frames", default=None,
                    help="a world frames folder (python -m bench.planner.world_frames collect) to train on as well")
    args = ap.parse_args(argv)
    lines: list[str] = []

    def progress(msg: str) -> None:
        lines.append(msg)
        print(msg, flush=True)

    train(args.data, args.out, args.epochs, args.batch_size, args.lr, args.seed, args.threads, args.train_limit,
          progress, frames=args.frames)
    if args.export:
        from algorithms.planning.freespace import load_freespace
        net, meta = load_freespace(Path(args.out) / "best.pt")
        meta.update(train_command="python -m bench.planner.freespace_train " + " ".join(sys.argv[1:] if argv is None
                                                                                          else list(argv)),
                    train_log_tail=lines[-12:])
        save_freespace(args.export, net, meta=meta, half=True)
        print(f"exported {args.export}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
