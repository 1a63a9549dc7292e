"""Prototype matching (paper Eq. 4 and Algorithm 1 lines 3-11)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["cosine_similarity", "MatchResult", "match_prototype"]


def cosine_similarity(prototype: np.ndarray, features: np.ndarray) -> np.ndarray:
    """Eq. 4: ``S_i = (f . f_i) / (|f| |f_i|)`` for each row of ``features`` (N, D); returns (N,) float64.

    ValueError on a dimension mismatch or a zero vector.
    """
    p = np.asarray(prototype, dtype=np.float64).reshape(-1)
    f = np.atleast_2d(np.asarray(features, dtype=np.float64))
    if f.size == 0:
        return np.zeros(0)
    if f.shape[1] != p.shape[0]:
        raise ValueError(f"feature dim {f.shape[1]} != prototype dim {p.shape[0]}")
    pn = np.linalg.norm(p)
    fn = np.linalg.norm(f, axis=1)
    if pn == 0 or np.any(fn == 0):
        raise ValueError("cosine similarity of a zero vector is undefined")
    return (f @ p) / (fn * pn)


@dataclass(frozen=True)
class MatchResult:
    """``index`` of the matched candidate or None; ``scores`` (N,) similarities; ``margin``
    = best minus second best (inf with one candidate, nan with none)."""

    index: int | None
    scores: np.ndarray
    margin: float

    @property
    def best_score(self) -> float:
        return float(self.scores.max()) if self.scores.size else float("nan")


def match_prototype(prototype: np.ndarray, features: np.ndarray, eta_s: float = 0.5) -> MatchResult:
    """Best candidate whose similarity exceeds ``eta_s`` (strict, as Algorithm 1 line 10)."""
    if not -1.0 <= eta_s <= 1.0:
        raise ValueError(f"eta_s must be in [-1, 1], got {eta_s}")
    s = cosine_similarity(prototype, features)
    if s.size == 0:
        return MatchResult(None, s, float("nan"))
    order = np.argsort(-s)
    best = int(order[0])
    margin = float(s[best] - s[order[1]]) if s.size > 1 else float("inf")
    return MatchResult(best if s[best] > eta_s else None, s, margin)
