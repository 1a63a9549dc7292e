"""Memory of the look-alikes seen *beside* the target: who is known not to be it.

The prototype alone cannot tell the target from a look-alike that matches it nearly as well
(HSV stripes: khaki vs beige trousers share hue and saturation; under the simulator's light
their cosine to the prototype is 0.82 vs 0.99 for the target). Once the target goes behind
someone, that look-alike is the best match left, the tracker snaps to it and the prototype
enhancement learns it (closed-loop trace, complex_room seed 4004: the prototype's cosine to its
offline anchor fell 0.96 -> 0.86 in 10 frames). But for seconds before, the pipeline saw both at
once, the target clearly the better match: it *knew* that person was someone else.

:class:`DistractorMemory` keeps the descriptors of such people (taught only from frames where
the tracked instance is confidently the target and clearly ahead of them, see
:meth:`DistractorMemory.teach`) and flags a candidate as a known distractor when it is more
similar to one of them than to the prototype (:meth:`DistractorMemory.explains`). The pipeline
then neither re-acquires, nor snaps, nor switches to it, nor enhances the prototype from it.
It is the appearance-level analogue of the distractor-aware trackers (DaSiamRPN's distractor
set, KeepTrack's candidate association); the paper has no such part.

Pure numpy, microseconds per call, not thread-safe (one owner). Features are unit rows (N, D).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from algorithms.perception.descriptor import l2_normalize

__all__ = ["DistractorConfig", "DistractorMemory"]


@dataclass(frozen=True)
class DistractorConfig:
    """``enabled``: off = the memory never learns and explains nothing (the ablation).
    ``capacity``: entries kept (least recently seen evicted). ``min_gap``: a person is taught as a
    distractor only when the tracked target's prototype similarity beats theirs by this much.
    ``floor_below_eta``: ... and only people within this of eta_s (the far-off ones never matter).
    ``merge_similarity``: a taught feature this close to an entry refines it (rate ``rate``)
    instead of adding one. ``max_age_s``: entries not seen for this long are forgotten (people
    leave; light changes). ``margin``: a candidate is a known distractor when its best entry
    similarity exceeds its prototype similarity by more than this (0.1: a partial view of the
    target -- an occluder can hide half of it in a box of plausible aspect -- can come out a
    little nearer a look-alike than the prototype; a clean view of a taught look-alike scores
    ~0.97-1.0 against its entry and <= 0.9 against the prototype; closed-loop trace, complex_room
    seed 2003, margin 0: a 17 %-visible target at 0.74 was vetoed by an entry at 0.80). ``aspect_tolerance``: only
    whole views are taught and vetoed -- not cut by the image border, and with a box aspect
    (w / h) within this factor of the target's learnt one (a walker's stride widens it by up to
    ~1.5x; a person whose legs a car hides is twice as wide; the pipeline also never vetoes a
    candidate it describes on an amodally extended box)."""

    enabled: bool = True
    capacity: int = 8
    min_gap: float = 0.1
    floor_below_eta: float = 0.2
    merge_similarity: float = 0.95
    rate: float = 0.3
    max_age_s: float = 30.0
    margin: float = 0.1
    aspect_tolerance: float = 1.6

    def __post_init__(self) -> None:
        if self.capacity < 1:
            raise ValueError(f"DistractorConfig.capacity must be >= 1, got {self.capacity}")
        for name in ("min_gap", "floor_below_eta", "margin"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"DistractorConfig.{name} must be finite and >= 0, got {v}")
        if not -1.0 <= self.merge_similarity <= 1.0:
            raise ValueError(f"DistractorConfig.merge_similarity must be in [-1, 1], got {self.merge_similarity}")
        if not 0.0 < self.rate <= 1.0:
            raise ValueError(f"DistractorConfig.rate must be in (0, 1], got {self.rate}")
        if not self.aspect_tolerance >= 1.0:
            raise ValueError(f"DistractorConfig.aspect_tolerance must be >= 1, got {self.aspect_tolerance}")
        if not self.max_age_s > 0.0:
            raise ValueError(f"DistractorConfig.max_age_s must be > 0, got {self.max_age_s}")


class DistractorMemory:
    """Up to ``capacity`` unit descriptors of known non-targets, each with its last-seen stamp (s)."""

    def __init__(self, dim: int, config: DistractorConfig | None = None) -> None:
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        self.config = config or DistractorConfig()
        self.dim = dim
        self._feats = np.zeros((0, dim), dtype=np.float64)
        self._seen = np.zeros(0, dtype=np.float64)
        self.n_taught = 0

    def __len__(self) -> int:
        return int(self._feats.shape[0])

    def clear(self) -> None:
        self._feats = np.zeros((0, self.dim), dtype=np.float64)
        self._seen = np.zeros(0, dtype=np.float64)

    def _check(self, features: np.ndarray) -> np.ndarray:
        f = np.asarray(features, dtype=np.float64)
        if f.ndim == 1:
            f = f[None]
        if f.ndim != 2 or f.shape[1] != self.dim:
            raise ValueError(f"features must be (N, {self.dim}), got shape {np.shape(features)}")
        if not np.all(np.isfinite(f)):
            raise ValueError("features must be finite")
        return f

    def expire(self, stamp: float) -> None:
        """Forget entries last seen more than ``max_age_s`` before ``stamp`` (s)."""
        keep = stamp - self._seen <= self.config.max_age_s
        if not keep.all():
            self._feats, self._seen = self._feats[keep], self._seen[keep]

    def teach(self, features: np.ndarray, stamp: float) -> int:
        """Remember each row of ``features`` (M, D) as a person who is not the target, seen at
        ``stamp`` (s, monotonic). The caller decides who qualifies (see the module docstring and
        ``OAVATPipeline``). Returns how many new entries were added (merges refine in place)."""
        cfg = self.config
        f = self._check(features)
        if not cfg.enabled or f.shape[0] == 0:
            return 0
        stamp = float(stamp)
        self.expire(stamp)
        added = 0
        for row in l2_normalize(f, axis=1):
            if len(self):
                s = self._feats @ row
                k = int(np.argmax(s))
                if s[k] >= cfg.merge_similarity:
                    self._feats[k] = l2_normalize((1.0 - cfg.rate) * self._feats[k] + cfg.rate * row)
                    self._seen[k] = stamp
                    continue
            if len(self) >= cfg.capacity:
                k = int(np.argmin(self._seen))          # least recently seen makes room
                self._feats = np.delete(self._feats, k, axis=0)
                self._seen = np.delete(self._seen, k)
            self._feats = np.vstack([self._feats, row[None]])
            self._seen = np.append(self._seen, stamp)
            added += 1
        self.n_taught += added
        return added

    def similarity(self, features: np.ndarray) -> np.ndarray:
        """(N,) best cosine of each row to a remembered distractor; -inf where the memory is empty."""
        f = self._check(features)
        if not len(self):
            return np.full(f.shape[0], -np.inf)
        return (l2_normalize(f, axis=1) @ self._feats.T).max(axis=1)

    def explains(self, features: np.ndarray, prototype_similarity: np.ndarray) -> np.ndarray:
        """(N,) bool: candidate i looks more like a known distractor than like the target, i.e. its
        best entry similarity exceeds ``prototype_similarity[i]`` by more than ``margin``."""
        f = self._check(features)
        p = np.asarray(prototype_similarity, dtype=np.float64).reshape(-1)
        if p.shape[0] != f.shape[0]:
            raise ValueError(f"prototype_similarity has {p.shape[0]} values for {f.shape[0]} features")
        if not self.config.enabled or not len(self):
            return np.zeros(f.shape[0], dtype=bool)
        return self.similarity(f) > p + self.config.margin
