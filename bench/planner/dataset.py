"""Reading a collected planning data set (see ``bench.planner.collect`` for the format).

Splits are fixed by sample index so every tool agrees: ``index % 20 == 0`` -> "val",
``index % 20 == 1`` -> "test", the rest "train". Loading is blocking file I/O; arrays stay in RAM
(20k samples: ~1.2 GB of images).
"""
from __future__ import annotations

import json
import os
from pathlib import Path as FsPath
from typing import Any, Iterable

import numpy as np

from bench.planner.collect import FIELDS, FORMAT, VERSION

SPLITS = ("train", "val", "test")


class DatasetError(ValueError):
    """The data set folder is missing, malformed or incomplete (names the path and the reason)."""

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path, self.reason = str(path), reason
        super().__init__(f"planning data set {self.path!r}: {reason}")


def split_of(index: np.ndarray) -> np.ndarray:
    """(N,) int indices -> (N,) str split names."""
    m = np.asarray(index) % 20
    return np.where(m == 0, "val", np.where(m == 1, "test", "train"))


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
    need = list(dict.fromkeys(fields + ["index"]))
    parts: dict[str, list[np.ndarray]] = {f: [] for f in need}
    for shard in man["shards"]:
        path = FsPath(root) / shard["file"]
        if not path.is_file():
            raise DatasetError(root, f"shard {shard['file']} missing (collection incomplete?)")
        with np.load(path, allow_pickle=False) as z:
            keep = slice(None) if split is None else split_of(z["index"]) == split
            for f in need:
                parts[f].append(z[f][keep])
    out = {f: np.concatenate(v) if v else np.zeros(0) for f, v in parts.items()}
    return {f: out[f] for f in need}
