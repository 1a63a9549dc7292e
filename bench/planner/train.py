"""Train the diffusion planner on a collected data set.

AdamW, linear warm-up then cosine decay (per optimizer step), EMA of the weights (used for
validation and stored as the inference weights), fixed index-based validation split, checkpoints
at every validation (every ``val_every`` epochs: ``last.pt``, resumable, with the optimizer, schedule,
EMA and torch's random state, so a resumed run draws the noise an uninterrupted one would;
``best.pt`` by validation loss), ``history.json`` and ``loss.png``.
Random horizontal flips (image, box cx -> 1 - cx, trajectory y -> -y) double the data: the task is
mirror-symmetric. With ``clearance_weight`` > 0 the loss adds that weight times the mean, over
the batch, of alpha-bar_k times the clean trajectory's clearance penalty (``bench.planner.clearance``:
metres by which the path, read from the predicted noise, comes nearer an obstacle than
``clearance_margin_m``); the signal level alpha-bar_k keeps it off the steps where the network can
only guess. ``extra`` appends other samples (``oavat planner replay label`` files: the closed
loop's plan states with expert paths) to the training split, each ``extra_repeat`` times; ``init``
starts from a checkpoint's inference weights (fine-tuning; its architecture is kept). Blocking and
CPU bound; ``threads`` caps torch's intra-op threads.

CLI: ``python -m bench.planner.train --data DIR --out DIR [--nobox] [--epochs N] [--resume]``.
"""
from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path as FsPath
from typing import Any, Callable, Sequence

import numpy as np
import torch

from algorithms.planning.checkpoint import read_checkpoint, save_checkpoint
from algorithms.planning.model import PlannerModelConfig, TrajectoryDiffusion, count_parameters
from bench.planner.clearance import ClearanceField, clearance_penalty, distance_fields
from bench.planner.dataset import load_arrays, read_manifest

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    """Training settings.

    Attributes:
        data: data set folder; out: run folder (checkpoints, history, plot).
        model: architecture (``use_box=False`` trains the no-box ablation).
        epochs, batch_size, lr, weight_decay, warmup_steps: optimisation (AdamW, cosine after warm-up).
        max_steps: train for exactly this many optimizer steps, however many epochs that takes
            (None = ``epochs`` decide).
        val_every: validate / checkpoint every this many epochs (and after the last one).
        ema_decay: EMA momentum cap (warm-up ``(1 + s) / (10 + s)`` below it).
        flip: random horizontal flip augmentation.
        train_limit / val_limit: use at most this many samples (None = all); for smoke runs.
        threads: torch intra-op threads. seed: shuffling, noise. log_every: steps between progress lines.
        resume: continue from ``out/last.pt`` when present.
        clearance_weight: weight of the clearance penalty (0 = the plain epsilon-MSE).
        clearance_margin_m: the penalty's margin (None = the data set expert's drone radius plus
            clearance, 0.3 m for the shipped data).
        extra: .npz files of extra training samples (image, box, traj; ``replay label``), appended
            to the training split only. extra_repeat: how many times each is appended.
        init: checkpoint whose inference weights start the training (None = random init); its
            architecture replaces ``model``, and it must agree on ``use_box``.
        box_noise: (sigma_cx, sigma_cy, sigma_log_size): every training box condition is moved by
            N(0, sigma_cx) of the image width, N(0, sigma_cy) of its height, and both sides scaled
            by exp(N(0, sigma_log_size)), drawn per sample and step (validation keeps the data's
            boxes), so that the model learns to plan on a box as wrong as the closed loop's
            predicted one; (0, 0, 0): the data's exact amodal boxes.
    """

    data: str
    out: str
    model: PlannerModelConfig = field(default_factory=PlannerModelConfig)
    epochs: int = 20
    batch_size: int = 64
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 300
    max_steps: int | None = None
    ema_decay: float = 0.999
    flip: bool = True
    train_limit: int | None = None
    val_limit: int | None = 1000
    threads: int = 2
    seed: int = 0
    log_every: int = 50
    val_every: int = 1
    resume: bool = False
    clearance_weight: float = 0.0
    clearance_margin_m: float | None = None
    extra: tuple[str, ...] = ()
    extra_repeat: int = 1
    init: str | None = None
    box_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "threads", "log_every", "val_every", "extra_repeat"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TrainConfig.{name} must be a positive integer, got {v!r}")
        if not self.lr > 0:
            raise ValueError(f"TrainConfig.lr must be > 0, got {self.lr}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"TrainConfig.ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.max_steps is not None and (isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int)
                                           or self.max_steps < 1):
            raise ValueError(f"TrainConfig.max_steps must be None or a positive integer, got {self.max_steps!r}")
        if len(self.box_noise) != 3 or not all(math.isfinite(v) and v >= 0 for v in self.box_noise):
            raise ValueError(f"TrainConfig.box_noise must be three finite sigmas >= 0, got {self.box_noise}")
        if self.warmup_steps < 0:
            raise ValueError(f"TrainConfig.warmup_steps must be >= 0, got {self.warmup_steps}")
        if not self.clearance_weight >= 0:
            raise ValueError(f"TrainConfig.clearance_weight must be >= 0, got {self.clearance_weight}")
        if self.clearance_margin_m is not None and not self.clearance_margin_m > 0:
            raise ValueError(f"TrainConfig.clearance_margin_m must be > 0, got {self.clearance_margin_m}")
        if self.extra and self.clearance_weight > 0:
            raise ValueError("TrainConfig.extra samples carry no occupancy grid: they cannot train with clearance_weight > 0")


# what a resumed run must share with the run it continues: the data, the model, the step
# schedule (the restored LR scheduler counts steps of the old total) and the noise
SAME_RUN_KEYS = ("data", "model", "epochs", "batch_size", "lr", "weight_decay", "warmup_steps", "max_steps",
                 "ema_decay", "flip", "train_limit", "seed", "clearance_weight", "clearance_margin_m", "extra",
                 "extra_repeat", "init", "box_noise")


def _check_same_run(theirs: dict[str, Any], mine: dict[str, Any], last: FsPath) -> None:
    """ValueError naming the options in which a ``--resume`` run differs from the run in ``last``."""
    norm = lambda v: json.loads(json.dumps(v))   # tuples -> lists, as history.json holds them
    changed = [k for k in SAME_RUN_KEYS if k in theirs and norm(theirs[k]) != norm(mine.get(k))]
    if changed:
        raise ValueError(f"--resume: {last} was written by a run with other {', '.join(changed)} "
                         f"({', '.join(f'{k}={theirs[k]!r}' for k in changed)}); resume with the same options "
                         "or use another --out")


class EMA:
    """Exponential moving average of a model's floating-point state (parameters and buffers)."""

    def __init__(self, model: torch.nn.Module, max_decay: float) -> None:
        self.max_decay = max_decay
        self.steps = 0
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    def decay(self) -> float:
        return min(self.max_decay, (1.0 + self.steps) / (10.0 + self.steps))

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        d = self.decay()
        for k, v in model.state_dict().items():
            if v.dtype.is_floating_point:
                self.shadow[k].mul_(d).add_(v.detach(), alpha=1.0 - d)
            else:
                self.shadow[k].copy_(v)
        self.steps += 1

    def state_dict(self) -> dict[str, Any]:
        return {"shadow": self.shadow, "steps": self.steps, "max_decay": self.max_decay}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.shadow = {k: v.clone() for k, v in d["shadow"].items()}
        self.steps = int(d["steps"])


def lr_lambda(warmup: int, total: int) -> Callable[[int], float]:
    """Multiplier: linear warm-up over ``warmup`` steps, then cosine to 0 at ``total``."""
    def f(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, total - warmup))))
    return f


def _batch(arrays: dict[str, np.ndarray], idx: np.ndarray, flip: np.ndarray | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    img = arrays["image"][idx]
    box = arrays["box"][idx].astype(np.float32).copy()
    traj = arrays["traj"][idx].astype(np.float32).copy()
    if flip is not None and flip.any():
        img = img.copy()
        img[flip] = img[flip][:, :, ::-1]
        box[flip, 0] = 1.0 - box[flip, 0]
        traj[flip, :, 1] = -traj[flip, :, 1]
    return torch.from_numpy(np.ascontiguousarray(img)), torch.from_numpy(box), torch.from_numpy(traj)


def _jitter_boxes(box: torch.Tensor, sigma: tuple[float, float, float], rng: np.random.Generator) -> torch.Tensor:
    """(B, 4) normalised [cx, cy, w, h] -> the same moved and scaled (``TrainConfig.box_noise``)."""
    n = box.shape[0]
    shift = rng.normal(0.0, 1.0, (n, 2)) * np.asarray(sigma[:2])
    scale = np.exp(rng.normal(0.0, sigma[2], (n, 1)))
    out = box.numpy().astype(np.float64).copy()
    out[:, :2] += shift
    out[:, 2:] *= scale
    return torch.from_numpy(out.astype(np.float32))


def _fields(arrays: dict[str, np.ndarray], idx: np.ndarray, flip: np.ndarray | None) -> torch.Tensor:
    """(B, rows, cols) float32 distance fields of a batch, mirrored (columns reversed) where flipped."""
    f = arrays["clearance"][idx].astype(np.float32)
    if flip is not None and flip.any():
        f[flip] = f[flip][:, :, ::-1]
    return torch.from_numpy(np.ascontiguousarray(f))


def _add_fields(arrays: dict[str, np.ndarray], resolution: float, field: ClearanceField) -> dict[str, np.ndarray]:
    """Replace the world grids of a loaded split by their body-frame distance fields (``clearance``)."""
    out = {k: v for k, v in arrays.items() if k not in ("grid", "grid_origin", "tracker_pose")}
    out["clearance"] = distance_fields(arrays, resolution, field)
    return out


def _append_extra(tr: dict[str, np.ndarray], files: Sequence[str], repeat: int, image_shape: tuple[int, ...],
                  horizon: int) -> tuple[dict[str, np.ndarray], int]:
    """Training arrays with the extra files' samples appended ``repeat`` times (index -1) -> (arrays, count
    of distinct extra samples). Raises ValueError naming a file that is missing or does not fit."""
    parts: dict[str, list[np.ndarray]] = {k: [tr[k]] for k in ("image", "box", "traj", "index")}
    count = 0
    for f in files:
        try:
            with np.load(f, allow_pickle=False) as z:
                img, box, traj = z["image"], z["box"].astype(np.float32), z["traj"].astype(np.float32)
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"extra samples {f!r}: not a replay label file ({exc})") from None
        if img.shape[1:] != image_shape or traj.shape[1:] != (horizon, 2) or not len(img) == len(box) == len(traj):
            raise ValueError(f"extra samples {f!r}: images {img.shape[1:]} / paths {traj.shape[1:]} do not fit "
                             f"the model ({image_shape}, ({horizon}, 2))")
        count += len(img)
        for _ in range(repeat):
            parts["image"].append(img)
            parts["box"].append(box)
            parts["traj"].append(traj)
            parts["index"].append(np.full(len(img), -1, dtype=np.int64))
    return {k: np.concatenate(v) for k, v in parts.items()}, count


@torch.no_grad()
def validation_loss(model: TrajectoryDiffusion, arrays: dict[str, np.ndarray], batch_size: int = 128, seed: int = 1234) -> float:
    """Mean epsilon-MSE over ``arrays`` with fixed noise (comparable across calls)."""
    model.eval()
    gen = torch.Generator().manual_seed(seed)
    n = len(arrays["index"])
    total = 0.0
    for s in range(0, n, batch_size):
        idx = np.arange(s, min(n, s + batch_size))
        img, box, traj = _batch(arrays, idx, None)
        total += float(model.loss(img, box if model.config.use_box else None, traj, generator=gen)) * len(idx)
    model.train()
    return total / max(n, 1)


@torch.no_grad()
def _validation_samples(model: TrajectoryDiffusion, arrays: dict[str, np.ndarray], limit: int,
                        seed: int) -> tuple[np.ndarray, torch.Tensor, torch.Tensor]:
    """(indices, DDIM samples (B, T, 2) m, expert trajectories (B, T, 2) m) of the first ``limit`` samples."""
    model.eval()
    idx = np.arange(min(limit, len(arrays["index"])))
    img, box, traj = _batch(arrays, idx, None)
    pred = model.sample(img, box if model.config.use_box else None, generator=torch.Generator().manual_seed(seed))
    model.train()
    return idx, pred, traj


def validation_ade(model: TrajectoryDiffusion, arrays: dict[str, np.ndarray], limit: int = 256, seed: int = 0) -> float:
    """Mean waypoint L2 error (m) of DDIM samples vs the expert on the first ``limit`` samples."""
    if min(limit, len(arrays["index"])) == 0:
        return float("nan")
    _, pred, traj = _validation_samples(model, arrays, limit, seed)
    return float(torch.linalg.norm(pred - traj, dim=-1).mean())


def validation_clearance(model: TrajectoryDiffusion, arrays: dict[str, np.ndarray], field: ClearanceField,
                         margin_m: float, limit: int = 256, seed: int = 0) -> float:
    """Mean clearance penalty (m) of DDIM samples on the first ``limit`` samples (needs ``clearance``)."""
    if min(limit, len(arrays["index"])) == 0:
        return float("nan")
    idx, pred, _ = _validation_samples(model, arrays, limit, seed)
    return float(clearance_penalty(pred, _fields(arrays, idx, None), field, margin_m).mean())


def train(cfg: TrainConfig, progress: Callable[[str], None] = print) -> dict[str, Any]:
    """Run training; returns the history dict (also in ``out/history.json``)."""
    torch.set_num_threads(cfg.threads)
    out = FsPath(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    clear = cfg.clearance_weight > 0
    fields = ("image", "box", "traj", "index") + (("grid", "grid_origin", "tracker_pose") if clear else ())
    tr = load_arrays(cfg.data, "train", fields)
    va = load_arrays(cfg.data, "val", fields)
    if cfg.train_limit is not None:
        tr = {k: v[: cfg.train_limit] for k, v in tr.items()}
    if cfg.val_limit is not None:
        va = {k: v[: cfg.val_limit] for k, v in va.items()}
    field, margin = ClearanceField(), cfg.clearance_margin_m
    if clear:
        man = read_manifest(cfg.data)
        expert = man["config"]["expert"]
        margin = margin if margin is not None else float(expert["drone_radius_m"]) + float(expert["clearance_m"])
        t0 = time.monotonic()
        tr = _add_fields(tr, float(man["grid"]["resolution"]), field)
        va = _add_fields(va, float(man["grid"]["resolution"]), field)
        progress(f"train: clearance fields {field.shape} in {time.monotonic() - t0:.0f} s, margin {margin:.2f} m, "
                 f"weight {cfg.clearance_weight:g}")
    n = len(tr["index"])
    if n == 0:
        raise ValueError(f"no training samples in {cfg.data!r}")
    if tr["traj"].shape[1] != cfg.model.horizon:
        raise ValueError(f"data horizon {tr['traj'].shape[1]} != model horizon {cfg.model.horizon}")
    torch.manual_seed(cfg.seed)
    if cfg.init is not None:
        init = read_checkpoint(cfg.init)
        if init["config"].use_box != cfg.model.use_box:
            raise ValueError(f"init checkpoint {cfg.init!r} has use_box={init['config'].use_box}, "
                             f"the run asks for use_box={cfg.model.use_box}")
        cfg = replace(cfg, model=init["config"])
        model = TrajectoryDiffusion(cfg.model)
        model.load_state_dict(init["model"])   # float16 inference weights, cast on copy
        progress(f"train: initialised from {cfg.init}")
    else:
        model = TrajectoryDiffusion(cfg.model)
    if cfg.extra:
        tr, n_extra = _append_extra(tr, cfg.extra, cfg.extra_repeat,
                                    (cfg.model.image_height, cfg.model.image_width, 3), cfg.model.horizon)
        progress(f"train: {n_extra} extra samples x {cfg.extra_repeat} from {len(cfg.extra)} file(s)")
        n = len(tr["index"])
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, n // cfg.batch_size) if n >= cfg.batch_size else 1
    total = cfg.max_steps or cfg.epochs * steps_per_epoch
    n_epochs = math.ceil(total / steps_per_epoch)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(min(cfg.warmup_steps, total // 10 + 1), total))
    ema = EMA(model, cfg.ema_decay)
    history: dict[str, Any] = {"config": {**asdict(cfg), "model": cfg.model.to_dict()}, "step": [], "loss": [],
                               "clearance": [], "val_step": [], "val_loss": [], "val_ade": [], "val_clearance": [],
                               "epoch_seconds": []}
    step, start_epoch, best = 0, 0, math.inf
    last = out / "last.pt"
    if cfg.resume and last.exists():
        blob = read_checkpoint(last)
        ts = blob.get("train_state")
        if not isinstance(ts, dict):
            raise ValueError(f"--resume: {last} holds no training state (an exported or best.pt checkpoint?); "
                             "resume only from the last.pt a run wrote, or start afresh with --init")
        _check_same_run(json.loads(ts["history_json"]).get("config", {}), history["config"], last)
        try:
            model.load_state_dict(ts["raw_model"])
        except RuntimeError as exc:  # another architecture (e.g. --nobox against a box model's run)
            raise ValueError(f"--resume: {last} holds a model of another shape than this run's "
                             f"({blob.get('config_json', '')[:200]}...): {str(exc).splitlines()[0]}; "
                             "resume with the same options or use another --out") from exc
        opt.load_state_dict(ts["optimizer"])
        sched.load_state_dict(ts["lr_scheduler"])
        ema.load_state_dict(ts["ema"])
        if "torch_rng" in ts:   # runs saved before session 41 lack it: their noise restarts from the seed's
            torch.set_rng_state(ts["torch_rng"])
        step, start_epoch, best = int(ts["step"]), int(ts["epoch"]) + 1, float(ts["best"])
        history = json.loads(ts["history_json"])
        for key in ("clearance", "val_clearance"):
            history.setdefault(key, [])
        progress(f"train: resumed from {last} at epoch {start_epoch}, step {step}")
    progress(f"train: {n} train / {len(va['index'])} val samples, {count_parameters(model) / 1e6:.2f} M params, "
             f"use_box={cfg.model.use_box}, {total} steps planned")
    t_start = time.monotonic()
    run_loss, run_clear = None, 0.0
    for epoch in range(start_epoch, n_epochs):
        if step >= total:
            break
        t_ep = time.monotonic()
        rng = np.random.default_rng([cfg.seed, epoch])
        order = rng.permutation(n)
        nb = steps_per_epoch
        for b in range(nb):
            if step >= total:
                break
            idx = order[b * cfg.batch_size:(b + 1) * cfg.batch_size] if n >= cfg.batch_size else order
            flip = rng.random(len(idx)) < 0.5 if cfg.flip else None
            idx = np.sort(idx)
            img, box, traj = _batch(tr, idx, flip)
            if any(cfg.box_noise):   # drawn only then: a run without it draws what it always did
                box = _jitter_boxes(box, cfg.box_noise, rng)
            mse, x0_hat, abar = model.loss_terms(img, box if cfg.model.use_box else None, traj)
            loss = mse
            if clear:
                pen = (abar * clearance_penalty(x0_hat, _fields(tr, idx, flip), field, margin)).mean()
                loss = mse + cfg.clearance_weight * pen
                run_clear = 0.95 * run_clear + 0.05 * pen.item() if step else pen.item()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            ema.update(model)
            step += 1
            lv = mse.item()
            run_loss = lv if run_loss is None else 0.95 * run_loss + 0.05 * lv
            if step % cfg.log_every == 0 or step == total:
                history["step"].append(step)
                history["loss"].append(run_loss)
                history["clearance"].append(run_clear)
                el = time.monotonic() - t_start
                extra = f" clearance {run_clear:.4f} m" if clear else ""
                progress(f"epoch {epoch + 1}/{n_epochs} step {step}/{total} loss {run_loss:.4f}{extra} "
                         f"lr {sched.get_last_lr()[0]:.2e} {step * cfg.batch_size / max(el, 1e-9):.0f} samples/s")
        history["epoch_seconds"].append(time.monotonic() - t_ep)
        if (epoch + 1) % cfg.val_every and step < total:
            continue
        # validate with the EMA weights
        ema_model = copy.deepcopy(model)
        ema_model.load_state_dict(ema.shadow)
        vl = validation_loss(ema_model, va) if len(va["index"]) else float("nan")
        vade = validation_ade(ema_model, va) if len(va["index"]) else float("nan")
        vclear = (validation_clearance(ema_model, va, field, margin) if clear and len(va["index"]) else float("nan"))
        history["val_step"].append(step)
        history["val_loss"].append(vl)
        history["val_ade"].append(vade)
        history["val_clearance"].append(vclear)
        extra = f"  val clearance {vclear:.4f} m" if clear else ""
        progress(f"epoch {epoch + 1}: val loss {vl:.4f}  val ADE {vade:.3f} m{extra}  "
                 f"({history['epoch_seconds'][-1]:.0f} s)")
        meta = {"data": str(cfg.data), "epoch": epoch + 1, "step": step, "val_loss": vl, "val_ade_m": vade}
        if vl < best or not math.isfinite(best):
            best = vl if math.isfinite(vl) else best
            save_checkpoint(out / "best.pt", model, weights=ema.shadow, meta=meta)
        ts = {"raw_model": model.state_dict(), "optimizer": opt.state_dict(), "lr_scheduler": sched.state_dict(),
              "ema": ema.state_dict(), "step": step, "epoch": epoch, "best": best, "history_json": json.dumps(history),
              "torch_rng": torch.get_rng_state()}
        save_checkpoint(last, model, weights=ema.shadow, train_state=ts, meta=meta)
        (out / "history.json").write_text(json.dumps(history, indent=1))
        try:
            from bench.planner.plots import save_loss_figure
            save_loss_figure(out / "loss.png", history["step"], history["loss"], history["val_step"], history["val_loss"])
        except Exception as exc:  # a plot must never kill a long run
            log.warning("loss plot failed: %s", exc)
    progress(f"train: done, {step} steps in {time.monotonic() - t_start:.0f} s; best val loss {best:.4f} -> {out / 'best.pt'}")
    return history


def _floats3(s: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in s.split(","))
    except ValueError:
        v = ()
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"expected three numbers CX,CY,LOGSIZE, got {s!r}")
    return v   # type: ignore[return-value]


def _ints(s: str) -> tuple[int, ...]:
    return tuple(int(x) for x in s.split(",") if x)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="oavat planner train", description="Train the OA-VAT diffusion planner.")
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--nobox", action="store_true", help="train the no-box ablation")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-limit", type=int, default=None)
    ap.add_argument("--val-limit", type=int, default=1000)
    ap.add_argument("--log-every", type=int, default=50)
    ap.add_argument("--no-flip", action="store_true")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--down-dims", type=_ints, default=None, help="e.g. 64,128,256")
    ap.add_argument("--image-channels", type=_ints, default=None, help="e.g. 32,64,96,128")
    ap.add_argument("--ddim-steps", type=int, default=None, help="default DDIM steps stored in the checkpoint")
    ap.add_argument("--clearance-weight", type=float, default=0.0,
                    help="weight of the obstacle-clearance penalty on the predicted clean path (0 = off)")
    ap.add_argument("--extra", action="append", default=[], metavar="NPZ",
                    help="extra training samples (oavat planner replay label output); repeatable")
    ap.add_argument("--extra-repeat", type=int, default=1, help="times each extra sample is appended")
    ap.add_argument("--init", default=None, metavar="CKPT", help="start from this checkpoint's weights (fine-tune)")
    ap.add_argument("--box-noise", type=_floats3, default=(0.0, 0.0, 0.0), metavar="CX,CY,LOGSIZE",
                    help="train on box conditions moved by N(0, CX) x width, N(0, CY) x height and scaled by "
                         "exp(N(0, LOGSIZE)) (default 0,0,0: the exact boxes)")
    ap.add_argument("--clearance-margin", type=float, default=None,
                    help="the penalty's margin in metres (default: the expert's drone radius + clearance)")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        mc = PlannerModelConfig(use_box=not args.nobox)
        over = {k: v for k, v in (("down_dims", args.down_dims), ("image_channels", args.image_channels),
                                  ("num_inference_steps", args.ddim_steps)) if v is not None}
        mc = replace(mc, **over) if over else mc
        cfg = TrainConfig(data=args.data, out=args.out, model=mc, epochs=args.epochs, batch_size=args.batch_size,
                          lr=args.lr, max_steps=args.max_steps, threads=args.threads, seed=args.seed,
                          train_limit=args.train_limit, val_limit=args.val_limit, log_every=args.log_every,
                          flip=not args.no_flip, resume=args.resume, clearance_weight=args.clearance_weight,
                          clearance_margin_m=args.clearance_margin, extra=tuple(args.extra),
                          extra_repeat=args.extra_repeat, init=args.init, box_noise=args.box_noise)
    except ValueError as exc:
        print(f"oavat planner train: {exc}", file=sys.stderr)
        return 2
    try:
        train(cfg)
    except ValueError as exc:   # a bad --extra file or --init checkpoint (CheckpointError is one)
        print(f"oavat planner train: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
