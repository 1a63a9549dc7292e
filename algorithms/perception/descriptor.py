"""Instance descriptors ``Desc(.)`` (paper Eq. 2): image + candidates -> (N, D) features.

Every backend returns float32 rows of unit L2 norm, so cosine similarity
(Eq. 4) is a dot product. Where a candidate carries a mask, only the masked
pixels contribute (masked global average pooling / masked histograms).

Backends
- :class:`HSVStripeDescriptor` (CPU default): per horizontal body stripe
  (default head-torso / upper body / lower body), a joint hue-saturation
  histogram of chromatic pixels plus a value histogram of achromatic ones
  (black/white/grey clothes carry no reliable hue). Each pixel is split linearly
  between its two nearest bins on every axis (hue circular), so a lighting change
  that moves a colour across a bin edge changes the descriptor a little, not all
  at once (simulator, reference view vs drone views: rank-1 identification 0.947
  with hard bins, 0.985 soft). Its cosine scale differs from DINOv3's: see
  ``algorithms.pipeline_config.calibrated_config`` for the thresholds. Each stripe histogram is normalised to sum 1 and square-rooted, so the
  cosine of two descriptors is the mean Bhattacharyya coefficient of the stripes,
  in [0, 1]. ~0.15 ms/candidate. The stripes are fractions of the candidate's box even where
  the box runs past the image's top or bottom (a person extended amodally below the image's
  edge): the rows outside the image are empty, so the visible stripes stay where they belong.
  It distinguishes instances by clothing colour layout; it does *not* model
  texture or shape, so two people dressed alike are not separable. Optional
  brightness-ratio blocks (``HSVStripeConfig.ratio_bins``, "hsv_stripes_v3") tell a
  light from a dark version of one hue; off by default (measured, see the config).
- :class:`Dinov3Descriptor`: official DINOv3 ViT (see ``dinov3.py``) on the
  crop resized to ``input_size``, masked average of the patch tokens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, Sequence, runtime_checkable

import cv2
import numpy as np

from algorithms.types import Candidate, validate_image, xywh_to_xyxy

__all__ = ["Descriptor", "HSVStripeDescriptor", "HSVStripeConfig", "Dinov3Descriptor", "crop_candidate", "l2_normalize"]


@runtime_checkable
class Descriptor(Protocol):
    """``describe(image_rgb (H,W,3) uint8, candidates) -> (N, dim) float32``, rows L2-normalised.

    Blocking, CPU or GPU depending on the backend. Raises ValueError on an empty
    crop (box outside the image) or a zero-area mask inside the box.
    """

    name: str
    dim: int

    def describe(self, image_rgb: np.ndarray, candidates: Sequence[Candidate]) -> np.ndarray: ...


def l2_normalize(x: np.ndarray, axis: int = -1, eps: float = 1e-12) -> np.ndarray:
    """Divide by the L2 norm along ``axis``; ValueError if a norm is ~0 (nothing to normalise)."""
    x = np.asarray(x, dtype=np.float64)
    n = np.linalg.norm(x, axis=axis, keepdims=True)
    if np.any(n < eps):
        raise ValueError("cannot L2-normalise a zero vector")
    return x / n


def crop_candidate(image_rgb: np.ndarray, cand: Candidate) -> tuple[np.ndarray, np.ndarray]:
    """Integer crop of ``cand.box`` and the matching bool mask (all True without a mask).

    Returns (crop (h, w, 3) uint8, mask (h, w) bool). ValueError if the crop is
    empty or the mask has no pixel inside the box.
    """
    h_img, w_img = image_rgb.shape[:2]
    x1, y1, x2, y2 = xywh_to_xyxy(cand.box)
    ix1, iy1 = max(int(np.floor(x1)), 0), max(int(np.floor(y1)), 0)
    ix2, iy2 = min(int(np.ceil(x2)), w_img), min(int(np.ceil(y2)), h_img)
    if ix2 <= ix1 or iy2 <= iy1:
        raise ValueError(f"empty crop: box {cand.box.tolist()} lies outside the {w_img}x{h_img} image")
    crop = image_rgb[iy1:iy2, ix1:ix2]
    if cand.mask is None:
        mask = np.ones(crop.shape[:2], dtype=bool)
    else:
        if cand.mask.shape != (h_img, w_img):
            raise ValueError(f"Candidate.mask shape {cand.mask.shape} != image shape {(h_img, w_img)}")
        mask = cand.mask[iy1:iy2, ix1:ix2]
        if not mask.any():
            raise ValueError(f"zero-area mask inside box {cand.box.tolist()}")
    return crop, mask


@dataclass(frozen=True)
class HSVStripeConfig:
    """Stripe edges are fractions of the box height from the top; bins per channel."""

    stripes: tuple[float, ...] = (0.0, 0.2, 0.55, 1.0)
    h_bins: int = 12
    s_bins: int = 3
    cv_bins: int = 1   # value bins of chromatic pixels (beige vs khaki share hue and saturation)
    v_bins: int = 6    # value bins of achromatic pixels
    sat_min: int = 50  # OpenCV S in [0, 255]; below this a pixel counts as achromatic
    val_min: int = 40  # very dark pixels are achromatic whatever their hue
    soft: bool = True  # linear two-bin assignment ("hsv_stripes_v2"; False: hard bins, "hsv_stripes_v1")
    # brightness of each stripe relative to the one above it: log(mean V below / mean V above),
    # soft-binned over +-ratio_range; 0 bins = off (the default). A global light change scales
    # every stripe's V alike, so the ratio survives it where absolute value bins do not (beige vs
    # khaki trousers under the same shirt). Each ratio is one more block, weighted ratio_weight
    # ("hsv_stripes_v3"). Oracle-flown views: rank-1 0.946 -> 0.972; closed loop 141 of 180
    # against 151: a partly hidden target's stripes lose their ratios (algorithms/README.md, s37).
    ratio_bins: int = 0
    ratio_range: float = 1.2
    ratio_weight: float = 0.7

    def __post_init__(self) -> None:
        s = self.stripes
        if len(s) < 2 or s[0] != 0.0 or s[-1] != 1.0 or any(b <= a for a, b in zip(s, s[1:])):
            raise ValueError(f"HSVStripeConfig.stripes must rise strictly from 0.0 to 1.0, got {s}")
        for name in ("h_bins", "s_bins", "cv_bins", "v_bins"):
            if getattr(self, name) < 1:
                raise ValueError(f"HSVStripeConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.ratio_bins < 0 or (self.ratio_bins and (self.ratio_range <= 0 or self.ratio_weight <= 0)):
            raise ValueError("HSVStripeConfig: ratio_bins must be >= 0, and with ratio bins ratio_range and "
                             f"ratio_weight > 0 (got {self.ratio_bins}, {self.ratio_range}, {self.ratio_weight})")


class HSVStripeDescriptor:
    """Masked per-stripe colour histograms (see module docstring). CPU, ~0.1 ms per candidate."""

    def __init__(self, config: HSVStripeConfig | None = None) -> None:
        self.config = config or HSVStripeConfig()
        c = self.config
        self.name = ("hsv_stripes_v2" if c.soft else "hsv_stripes_v1") if not c.ratio_bins else "hsv_stripes_v3"
        self._n_chrom = c.h_bins * c.s_bins * c.cv_bins
        self._per_stripe = self._n_chrom + c.v_bins
        n_stripes = len(c.stripes) - 1
        self.dim = self._per_stripe * n_stripes + c.ratio_bins * (n_stripes - 1)

    def _hist(self, hsv: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Histogram of the masked pixels of an (h, w, 3) OpenCV HSV stripe (sqrt of the mass)."""
        h, s, v = (hsv[..., k][mask].astype(np.int32) for k in range(3))
        chrom = (s >= self.config.sat_min) & (v >= self.config.val_min)
        return self._soft_hist(h, s, v, chrom) if self.config.soft else self._hard_hist(h, s, v, chrom)

    def _soft_hist(self, h: np.ndarray, s: np.ndarray, v: np.ndarray, chrom: np.ndarray) -> np.ndarray:
        c = self.config
        h, s, v = h.astype(np.float64), s.astype(np.float64), v.astype(np.float64)
        n_sv = c.s_bins * c.cv_bins
        # bin coordinates with bin centres at integers: hue wraps, the other axes clamp
        hc, sc = h[chrom] * c.h_bins / 180.0 - 0.5, (s[chrom] - c.sat_min) * c.s_bins / (256 - c.sat_min) - 0.5
        cvc = (v[chrom] - c.val_min) * c.cv_bins / (256 - c.val_min) - 0.5
        h0, hw = _split(hc, c.h_bins, wrap=True)
        s0, sw = _split(sc, c.s_bins)
        v0, vw = _split(cvc, c.cv_bins)
        hist = np.zeros(self._per_stripe)
        for hb, wh in zip(h0, hw):
            for sb, ws in zip(s0, sw):
                for vb, wv in zip(v0, vw):
                    hist[:self._n_chrom] += np.bincount(hb * n_sv + sb * c.cv_bins + vb, weights=wh * ws * wv,
                                                        minlength=self._n_chrom)
        a0, aw = _split(v[~chrom] * c.v_bins / 256.0 - 0.5, c.v_bins)
        for vb, wv in zip(a0, aw):
            hist[self._n_chrom:] += np.bincount(vb, weights=wv, minlength=c.v_bins)
        total = hist.sum()
        if total <= 0:
            return np.zeros(self._per_stripe)
        return np.sqrt(hist / total)

    def _hard_hist(self, h: np.ndarray, s: np.ndarray, v: np.ndarray, chrom: np.ndarray) -> np.ndarray:
        c = self.config
        hb = np.minimum(h * c.h_bins // 180, c.h_bins - 1)
        sb = np.minimum((s - c.sat_min) * c.s_bins // max(256 - c.sat_min, 1), c.s_bins - 1)
        vb = np.minimum(v * c.v_bins // 256, c.v_bins - 1)
        cvb = np.minimum((v - c.val_min) * c.cv_bins // max(256 - c.val_min, 1), c.cv_bins - 1)
        chrom_idx = (hb * c.s_bins + np.clip(sb, 0, None)) * c.cv_bins + np.clip(cvb, 0, None)
        idx = np.where(chrom, chrom_idx, self._n_chrom + vb)
        hist = np.bincount(idx, minlength=self._per_stripe).astype(np.float64)
        total = hist.sum()
        if total == 0:
            return np.zeros(self._per_stripe)
        return np.sqrt(hist / total)

    def describe(self, image_rgb: np.ndarray, candidates: Sequence[Candidate]) -> np.ndarray:
        validate_image(image_rgb)
        out = np.zeros((len(candidates), self.dim), dtype=np.float32)
        for i, cand in enumerate(candidates):
            crop, mask = crop_candidate(image_rgb, cand)
            hsv = cv2.cvtColor(np.ascontiguousarray(crop), cv2.COLOR_RGB2HSV)
            # stripes are fractions of the whole box, also where it runs past the image's top or
            # bottom (an amodally extended person seen from close by): rows outside are empty
            _, y1, _, y2 = xywh_to_xyxy(cand.box)
            top = int(np.floor(y1))
            hh = int(np.ceil(y2)) - top
            shift = max(top, 0) - top    # rows of the box above the image
            parts, means = [], []
            for a, b in zip(self.config.stripes, self.config.stripes[1:]):
                r0, r1 = int(round(a * hh)), max(int(round(b * hh)), int(round(a * hh)) + 1)
                r0, r1 = max(r0 - shift, 0), min(r1 - shift, crop.shape[0])
                m = mask[r0:r1] if r0 < r1 else None
                if m is None or not m.any():
                    parts.append(np.zeros(self._per_stripe))
                    means.append(None)
                    continue
                parts.append(self._hist(hsv[r0:r1], m))
                means.append(float(hsv[r0:r1][..., 2][m].mean()) if self.config.ratio_bins else None)
            if self.config.ratio_bins:
                parts += self._ratio_blocks(means)
            vec = np.concatenate(parts)
            out[i] = l2_normalize(vec).astype(np.float32)  # mask non-empty => some stripe non-zero
        return out

    def _ratio_blocks(self, means: list[float | None]) -> list[np.ndarray]:
        """One soft one-hot block per pair of neighbouring stripes: log(mean V below / above)
        over +-ratio_range, scaled by ratio_weight; zeros where either stripe is empty or black."""
        c = self.config
        blocks = []
        for up, down in zip(means, means[1:]):
            block = np.zeros(c.ratio_bins)
            if up is not None and down is not None and up > 0 and down > 0:
                r = math.log(down / up)
                coord = (np.clip(r, -c.ratio_range, c.ratio_range) + c.ratio_range) / (2 * c.ratio_range) \
                    * (c.ratio_bins - 1)
                (lo, hi), (wl, wh) = _split(np.array([coord]), c.ratio_bins)
                block[lo[0]] += wl[0]
                block[hi[0]] += wh[0]
                block = c.ratio_weight * np.sqrt(block)
            blocks.append(block)
        return blocks


def _split(coord: np.ndarray, bins: int, wrap: bool = False) -> tuple[tuple[np.ndarray, np.ndarray],
                                                                     tuple[np.ndarray, np.ndarray]]:
    """Linear two-bin assignment of fractional bin coordinates (bin centres at 0..bins-1).

    Returns ((lower bin, upper bin) int arrays, (their weights)); weights sum to 1 per value.
    ``wrap``: circular axis (hue); otherwise values beyond the end centres go wholly to them."""
    if not wrap:
        coord = np.clip(coord, 0.0, bins - 1)
    lo = np.floor(coord)
    w_hi = coord - lo
    lo_i = lo.astype(np.int64)
    if wrap:
        lo_i %= bins
        hi_i = (lo_i + 1) % bins
    else:
        hi_i = np.minimum(lo_i + 1, bins - 1)
    return (lo_i, hi_i), (1.0 - w_hi, w_hi)


_IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
_IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


class Dinov3Descriptor:
    """DINOv3 patch tokens, masked-average-pooled per candidate.

    ``weights``: local path of an official checkpoint (FileNotFoundError if absent)
    or an already built :class:`~algorithms.perception.dinov3.DinoV3ViT`.
    Each crop is resized to ``input_size`` x ``input_size`` (multiple of the
    patch size; paper: 384), ImageNet-normalised; the mask is area-resized to the
    patch grid and used as pooling weights. Blocking; batched over candidates.
    """

    def __init__(self, weights: str | Path | object, input_size: int = 224, device: str = "cpu",
                 pooling: str = "masked_mean") -> None:
        import torch  # local: keeps the CPU-default path free of torch start-up cost

        from algorithms.perception.dinov3 import DinoV3ViT, load_dinov3

        if pooling not in ("masked_mean", "cls"):
            raise ValueError(f"pooling must be 'masked_mean' or 'cls', got {pooling!r}")
        self._torch = torch
        # a given model is moved too: the crops go to ``device``
        self.model = weights.to(device) if isinstance(weights, DinoV3ViT) else load_dinov3(weights, device=device)
        self.model.eval()
        p = self.model.spec.patch_size
        if input_size % p or input_size <= 0:
            raise ValueError(f"input_size must be a positive multiple of {p}, got {input_size}")
        self.input_size = input_size
        self.device = device
        self.pooling = pooling
        self.dim = self.model.spec.embed_dim
        self.name = f"dinov3_d{self.dim}_l{self.model.spec.depth}_{input_size}_{pooling}"

    def describe(self, image_rgb: np.ndarray, candidates: Sequence[Candidate]) -> np.ndarray:
        validate_image(image_rgb)
        if not candidates:
            return np.zeros((0, self.dim), dtype=np.float32)
        torch = self._torch
        s, p = self.input_size, self.model.spec.patch_size
        g = s // p
        imgs, weights = [], []
        for cand in candidates:
            crop, mask = crop_candidate(image_rgb, cand)
            x = cv2.resize(crop, (s, s), interpolation=cv2.INTER_LINEAR).astype(np.float32) / 255.0
            imgs.append(((x - _IMAGENET_MEAN) / _IMAGENET_STD).transpose(2, 0, 1))
            wgt = cv2.resize(mask.astype(np.float32), (g, g), interpolation=cv2.INTER_AREA).reshape(-1)
            if wgt.sum() <= 0:  # mask thinner than a patch: fall back to its nearest patches
                wgt = cv2.resize(mask.astype(np.float32), (g, g), interpolation=cv2.INTER_NEAREST).reshape(-1)
                if wgt.sum() <= 0:
                    wgt = np.ones(g * g, dtype=np.float32)
            weights.append(wgt)
        with torch.inference_mode():
            batch = torch.from_numpy(np.stack(imgs)).to(self.device)
            cls, patches = self.model.forward_features(batch)
            if self.pooling == "cls":
                feats = cls
            else:
                w = torch.from_numpy(np.stack(weights)).to(self.device)
                feats = (patches * w[:, :, None]).sum(1) / w.sum(1, keepdim=True)
            feats = torch.nn.functional.normalize(feats.float(), dim=-1)
        return feats.cpu().numpy().astype(np.float32)
