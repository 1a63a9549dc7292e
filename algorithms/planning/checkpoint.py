"""Planner checkpoints: ``torch.save`` of plain state dicts plus a JSON config.

On-disk layout (one file, loadable with ``torch.load(..., weights_only=True)``)::

    {"format": "oavat-planner", "version": 1,
     "config_json": str,              # PlannerModelConfig.to_dict() as JSON
     "model": state_dict,             # weights used for inference (EMA weights when trained with EMA)
     "train_state": dict | None,      # optional: {"raw_model", "optimizer", "lr_scheduler", "ema", "step", "epoch", ...}
     "meta_json": str}                # free-form JSON (data set, metrics, ...)

Blocking file I/O.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from algorithms.planning.model import PlannerModelConfig, TrajectoryDiffusion

FORMAT = "oavat-planner"
VERSION = 1


class CheckpointError(ValueError):
    """A planner checkpoint is missing, unreadable or malformed. ``path`` and ``reason`` say which and why."""

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"planner checkpoint {self.path!r}: {reason}")


def save_checkpoint(path: str | os.PathLike[str], model: TrajectoryDiffusion, *,
                    train_state: dict[str, Any] | None = None, meta: dict[str, Any] | None = None,
                    weights: dict[str, torch.Tensor] | None = None) -> None:
    """Write a checkpoint atomically (temp file + rename).

    Args:
        path: target file.
        model: the model (its config is stored).
        train_state: optional resumable state (state dicts, ints, floats only).
        meta: optional JSON-able metadata.
        weights: inference weights to store instead of ``model.state_dict()`` (e.g. EMA weights).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": FORMAT,
        "version": VERSION,
        "config_json": json.dumps(model.config.to_dict()),
        "model": {k: v.detach().cpu() for k, v in (weights if weights is not None else model.state_dict()).items()},
        "train_state": train_state,
        "meta_json": json.dumps(meta or {}),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def load_blob(path: str | os.PathLike[str], fmt: str, version: int) -> dict[str, Any]:
    """``torch.load(weights_only=True)`` of a ``{"format": fmt, "version": version, ...}`` file;
    CheckpointError when it is missing, unreadable, of another format or version."""
    p = Path(path)
    if not p.exists():
        raise CheckpointError(p, "file does not exist")
    if not p.is_file():
        raise CheckpointError(p, "not a regular file")
    try:
        blob = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for truncated/garbage files
        raise CheckpointError(p, f"cannot be read by torch.load(weights_only=True): {type(exc).__name__}: {exc}") from exc
    if not isinstance(blob, dict) or blob.get("format") != fmt:
        raise CheckpointError(p, f"not an {fmt} checkpoint (format={blob.get('format') if isinstance(blob, dict) else type(blob).__name__!r})")
    if blob.get("version") != version:
        raise CheckpointError(p, f"unsupported version {blob.get('version')!r} (expected {version})")
    return blob


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load and validate the raw checkpoint dict (``weights_only=True``); raises CheckpointError."""
    p = Path(path)
    blob = load_blob(p, FORMAT, VERSION)
    for key in ("config_json", "model"):
        if key not in blob:
            raise CheckpointError(p, f"missing key {key!r}")
    try:
        blob["config"] = PlannerModelConfig.from_dict(json.loads(blob["config_json"]))
        blob["meta"] = json.loads(blob.get("meta_json", "{}"))
    except (ValueError, TypeError) as exc:
        raise CheckpointError(p, f"bad config: {exc}") from exc
    return blob


def load_checkpoint(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> tuple[TrajectoryDiffusion, dict[str, Any]]:
    """Build the model from a checkpoint and load its inference weights.

    Returns:
        (model in eval mode on ``device``, the raw checkpoint dict with parsed ``config`` and ``meta``).
    Raises:
        CheckpointError: missing/corrupt file, wrong format, or weights that do not fit the config.
    """
    blob = read_checkpoint(path)
    model = TrajectoryDiffusion(blob["config"])
    try:
        model.load_state_dict(blob["model"], strict=True)
    except RuntimeError as exc:
        raise CheckpointError(path, f"weights do not match the stored config: {exc}") from exc
    return model.to(device).eval(), blob
