"""Online prototype enhancement (paper Eq. 5), with a safety gate.

    f~' <- beta f~' + (1 - beta) f^_tar,   beta = 0.8

The paper updates on every confident frame. We refuse an update (the gate)
when the tracked crop's similarity to the current prototype is below
``min_similarity``, when it beats the best *other* candidate in the same frame by
less than ``min_margin`` (a look-alike is as good a match: we might be on it),
when another candidate covers more than ``max_overlap`` of the target box
(an occluder or a passer-by would be blended in), or when it is less similar than
``min_anchor_similarity`` to the *offline* prototype (the anchor): every update that
passes the other tests moves the prototype by (1 - beta), so a few updates on a person
who replaced the target behind an occlusion (nothing else in the frame to compare with)
would otherwise turn the prototype into that person. The anchor bounds the drift, but it is
off by default: with the HSV descriptor the target's similarity to its own offline prototype
falls to 0.55-0.6 under the simulator's randomised light (5th percentile, `oavat bench
prototype`), so an anchor at 0.7 also froze legitimate adaptation (closed loop: SR 8/24 vs 12/24).
Modes: ``none`` (frozen), ``average`` (running mean of all accepted features incl.
the initial prototype), ``ema``. The stored prototype is re-normalised after each update, a
deviation from the literal Eq. 5 (whose blend shrinks in norm when the features disagree, so that
each later feature weighs more than 1 - beta): every accepted feature then moves the prototype
by the same share, and the gates' dot products with it are cosines. Pure, microseconds, not
thread-safe (one owner).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from algorithms.perception.descriptor import l2_normalize

__all__ = ["EMAConfig", "PrototypeUpdater", "UpdateDecision", "EMA_MODES"]

EMA_MODES = ("none", "average", "ema")


@dataclass(frozen=True)
class EMAConfig:
    mode: str = "ema"
    beta: float = 0.8
    gated: bool = True
    min_similarity: float = 0.6
    min_margin: float = 0.05
    max_overlap: float = 0.3
    min_anchor_similarity: float = -1.0  # cosine to the offline prototype (-1 = off, see docstring)

    def __post_init__(self) -> None:
        if self.mode not in EMA_MODES:
            raise ValueError(f"EMAConfig.mode must be one of {EMA_MODES}, got {self.mode!r}")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"EMAConfig.beta must be in [0, 1], got {self.beta}")
        if not -1.0 <= self.min_similarity <= 1.0:
            raise ValueError(f"EMAConfig.min_similarity must be in [-1, 1], got {self.min_similarity}")
        if not (math.isfinite(self.min_margin) and self.min_margin >= 0):
            raise ValueError(f"EMAConfig.min_margin must be >= 0, got {self.min_margin}")
        if not 0.0 <= self.max_overlap <= 1.0:
            raise ValueError(f"EMAConfig.max_overlap must be in [0, 1], got {self.max_overlap}")
        if not -1.0 <= self.min_anchor_similarity <= 1.0:
            raise ValueError(f"EMAConfig.min_anchor_similarity must be in [-1, 1], got {self.min_anchor_similarity}")


@dataclass(frozen=True)
class UpdateDecision:
    applied: bool
    reason: str  # "updated", "mode_none", "low_similarity", "low_margin", "occluded", "off_anchor",
    #              "no_candidate" (pipeline: the tracked box matches no segmented instance)
    similarity: float


class PrototypeUpdater:
    """Holds the online prototype ``vector`` (D,) float32 unit norm."""

    def __init__(self, initial: np.ndarray, config: EMAConfig | None = None) -> None:
        self.config = config or EMAConfig()
        self._vec = l2_normalize(np.asarray(initial, dtype=np.float64).reshape(-1))
        self._anchor = self._vec.copy()
        self._sum = self._vec.copy()
        self._count = 1
        self.n_updates = 0
        self.n_refused = 0

    @property
    def vector(self) -> np.ndarray:
        return self._vec.astype(np.float32)

    def set_vector(self, vector: np.ndarray) -> None:
        """Adopt a prototype updated elsewhere (the detection worker's EMA) or reset to (the
        anchor switch); the anchor stays. The running average starts again from it, as one
        sample, so that the next update of ``mode="average"`` does not bring back the mean it
        replaced."""
        v = np.asarray(vector, dtype=np.float64).reshape(-1)
        if v.shape != self._vec.shape or not np.all(np.isfinite(v)):
            raise ValueError(f"prototype must be a finite ({self._vec.shape[0]},) vector, got shape {v.shape}")
        self._vec = l2_normalize(v)
        self._sum, self._count = self._vec.copy(), 1

    @property
    def anchor(self) -> np.ndarray:
        """The offline prototype (D,) float32, never updated."""
        return self._anchor.astype(np.float32)

    @staticmethod
    def ema_step(proto: np.ndarray, feat: np.ndarray, beta: float) -> np.ndarray:
        """Eq. 5 exactly (no normalisation): ``beta * proto + (1 - beta) * feat``."""
        return beta * np.asarray(proto, dtype=np.float64) + (1.0 - beta) * np.asarray(feat, dtype=np.float64)

    def propose(self, feature: np.ndarray, distractor_similarity: float | None = None,
                overlap: float = 0.0) -> UpdateDecision:
        """Offer the tracked target's feature (D,).

        ``distractor_similarity``: highest similarity to the prototype among the
        other candidates of the frame (None if there are none); ``overlap``: the
        largest fraction of the target box covered by another candidate, [0, 1].
        """
        f = l2_normalize(np.asarray(feature, dtype=np.float64).reshape(-1))
        if f.shape != self._vec.shape:
            raise ValueError(f"feature dim {f.shape[0]} != prototype dim {self._vec.shape[0]}")
        sim = float(f @ self._vec)
        cfg = self.config
        if cfg.mode == "none":
            return UpdateDecision(False, "mode_none", sim)
        if cfg.gated:
            reason = None
            if sim < cfg.min_similarity:
                reason = "low_similarity"
            elif distractor_similarity is not None and sim - distractor_similarity < cfg.min_margin:
                reason = "low_margin"
            elif overlap > cfg.max_overlap:
                reason = "occluded"
            elif float(f @ self._anchor) < cfg.min_anchor_similarity:
                reason = "off_anchor"
            if reason is not None:
                self.n_refused += 1
                return UpdateDecision(False, reason, sim)
        if cfg.mode == "ema":
            self._vec = l2_normalize(self.ema_step(self._vec, f, cfg.beta))
        else:
            self._sum += f
            self._count += 1
            self._vec = l2_normalize(self._sum / self._count)
        self.n_updates += 1
        return UpdateDecision(True, "updated", sim)
