"""Reading a collected planning data set (see ``bench.planner.collect`` for the format).

Splits are fixed by sample index so every tool agrees, by the rule the data set's manifest
records (``config.split_rule``, see `split_of`): "rotating20" (the collector's default since
session 41) puts one sample of every 20 consecutive indices in "val", one in "test" and the rest in
"train", the chosen places rotating from one block of 20 to the next; "mod20" (every data set
collected before, the shipped checkpoints' Planning-20k included, whose manifests name no rule)
uses ``index % 20``: 0 -> "val", 1 -> "test". Loading is blocking file
I/O; arrays stay in RAM (20k samples: ~1.2 GB of images).
"""
from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path as FsPath
from typing import Any, Iterable

import numpy as np

from bench.planner.collect import FIELDS, FORMAT, LEGACY_SPLIT_RULE, SPLIT_RULES, VERSION

SPLITS = ("train", "val", "test")


class DatasetError(ValueError):
    """The data set folder is missing, malformed or incomplete (names the path and the reason)."""

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path, self.reason = str(path), reason
        super().__init__(f"planning data set {self.path!r}: {reason}")


def split_of(index: np.ndarray, rule: str = "rotating20") -> np.ndarray:
    """(N,) int indices -> (N,) str split names (1 in 20 "val", 1 in 20 "test", the rest "train").

    "rotating20": ``(index + index // 20) % 20`` 0 -> "val", 1 -> "test": each block of 20
    consecutive indices gives one sample to each, at a place that moves back by one per block, so
    every 100 consecutive indices (from a multiple of 20) give val and test each collector look
    (``index % 5``: randomized when >= 2) once, every 1,200 each structure (``index % 3``)
    equally often, and small data sets still get both splits. "mod20": ``index % 20``, the rule before session 41: since 5
    divides 20, its val and test samples (``index % 5`` 0 or 1) all have the default look.
    """
    if rule not in SPLIT_RULES:
        raise ValueError(f"split rule must be one of {SPLIT_RULES}, got {rule!r}")
    index = np.asarray(index)
    m = index % 20 if rule == "mod20" else (index + index // 20) % 20
    return np.where(m == 0, "val", np.where(m == 1, "test", "train"))


def split_rule_of(manifest: dict[str, Any]) -> str:
    """The split rule a manifest records (``LEGACY_SPLIT_RULE`` when it names none)."""
    return str(manifest.get("config", {}).get("split_rule", LEGACY_SPLIT_RULE))


def read_manifest(root: str | os.PathLike[str]) -> dict[str, Any]:
    p = FsPath(root) / "manifest.json"
    if not p.is_file():
        raise DatasetError(root, "manifest.json not found")
    try:
        man = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(root, f"manifest.json is not JSON: {exc}") from exc
    if man.get("format") != FORMAT or man.get("version") != VERSION:
        raise DatasetError(root, f"unsupported format {man.get('format')!r} v{man.get('version')!r}")
    return man


def load_arrays(root: str | os.PathLike[str], split: str | None = None,
                fields: Iterable[str] = ("image", "box", "traj", "index")) -> dict[str, np.ndarray]:
    """Concatenate ``fields`` of every shard (optionally only one split). No pickle."""
    fields = list(fields)
    unknown = [f for f in fields if f not in FIELDS]
    if unknown:
        raise ValueError(f"fields {unknown} unknown; known: {list(FIELDS)}")
    if split is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS} or None, got {split!r}")
    man = read_manifest(root)
    rule = split_rule_of(man)
    if rule not in SPLIT_RULES:
        raise DatasetError(root, f"manifest names the unknown split rule {rule!r} (known: {SPLIT_RULES})")
    need = list(dict.fromkeys(fields + ["index"]))
    parts: dict[str, list[np.ndarray]] = {f: [] for f in need}
    for shard in man["shards"]:
        path = FsPath(root) / shard["file"]
        if not path.is_file():
            raise DatasetError(root, f"shard {shard['file']} missing (collection incomplete?)")
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [f for f in need if f not in z.files]
                if missing:
                    raise DatasetError(root, f"shard {shard['file']} lacks the fields {missing}")
                keep = slice(None) if split is None else split_of(z["index"], rule) == split
                for f in need:
                    parts[f].append(z[f][keep])
        except DatasetError:
            raise
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:   # truncated or not an .npz
            raise DatasetError(root, f"shard {shard['file']} is unreadable ({type(exc).__name__}: {exc})") from exc
    out = {f: np.concatenate(v) if v else np.zeros(0) for f, v in parts.items()}
    return {f: out[f] for f in need}
