"""A small ORTrack-shaped checkout written by the tests themselves (no ORTrack code is shipped).

It has the layout and the interfaces the adapter (`algorithms.tracking.ortrack`) relies on, as
upstream ORTrack and the OA-VAT authors' copy have them: ``lib/test/tracker/ortrack.py`` with
``ORTrack(params, dataset_name)``, ``initialize(image, {"init_bbox": [x, y, w, h]})``,
``track(image) -> {"target_bbox": [x, y, w, h]}`` (plus ``"confidence"`` in the authors' style),
a ``network`` whose forward returns a dict with ``score_map``, an ``output_window``, a ``state``,
weights read with ``torch.load(params.checkpoint)["net"]``, unconditional ``.cuda()`` calls, and
``lib/config/ortrack/config.py`` with a global ``cfg`` and ``update_config_from_file``.

The network is a real (if small) Siamese matcher: normalised cross-correlation of the template
with the search region, then ``sigmoid(gain * (ncc - bias))``; ``gain`` and ``bias`` are its
weights, so the checkpoint matters. The experiment file is JSON (a subset of YAML), read with the
standard library.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Iterator

TRACKER = '''
import cv2
import numpy as np
import torch
import torch.nn.functional as F

from lib.config.ortrack.config import cfg as _global_cfg


class SiameseNCC(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.gain = torch.nn.Parameter(torch.tensor(1.0))
        self.bias = torch.nn.Parameter(torch.tensor(0.0))

    def forward(self, template, search):
        t = template - template.mean(dim=(2, 3), keepdim=True)
        t = t / (t.norm() + 1e-6)
        ones = torch.ones_like(t[:, :1])
        s_sum = F.conv2d(search.sum(1, keepdim=True), ones)
        s_sq = F.conv2d((search ** 2).sum(1, keepdim=True), ones)
        n = float(t[0].numel())
        s_norm = torch.sqrt(torch.clamp(s_sq - s_sum ** 2 / n, min=1e-6))
        ncc = F.conv2d(search, t) / s_norm
        return {"score_map": torch.sigmoid(self.gain * (ncc - self.bias))}


class ORTrack:
    def __init__(self, params, dataset_name):
        self.params = params
        self.cfg = params.cfg
        net = SiameseNCC()
        net.load_state_dict(torch.load(params.checkpoint, map_location="cpu")["net"], strict=True)
        self.network = net.cuda()
        self.network.eval()
        self.state = None
        self.return_confidence = bool(self.cfg.TEST.RETURN_CONFIDENCE)
        self.lost_threshold = params.lost_threshold

    def _crop(self, image, box, factor, size):
        x, y, w, h = box
        side = factor * float(np.sqrt(w * h))
        cx, cy = x + w / 2, y + h / 2
        s = size / side
        m = np.array([[s, 0, size / 2 - s * cx], [0, s, size / 2 - s * cy]], dtype=np.float64)
        patch = cv2.warpAffine(image, m, (size, size), borderMode=cv2.BORDER_REPLICATE)
        return torch.tensor(patch).cuda().float().permute(2, 0, 1)[None] / 255.0, s

    def initialize(self, image, info):
        self.template, _ = self._crop(image, info["init_bbox"], self.params.template_factor,
                                      self.params.template_size)
        self.state = list(info["init_bbox"])

    def track(self, image, info=None):
        search, s = self._crop(image, self.state, self.params.search_factor, self.params.search_size)
        with torch.no_grad():
            out = self.network.forward(template=self.template, search=search)
        score = out["score_map"]
        n = score.shape[-1]
        hann = torch.hann_window(n + 2, periodic=False)[1:-1]
        self.output_window = (hann[:, None] * hann[None, :]).cuda()
        response = self.output_window * score
        k = int(torch.argmax(response))
        py, px = divmod(k, n)
        dx = (px - (n - 1) / 2) / s
        dy = (py - (n - 1) / 2) / s
        x, y, w, h = self.state
        self.state = [x + dx, y + dy, w, h]
        result = {"target_bbox": self.state}
        if self.return_confidence:
            result["confidence"] = float(response.max())
        return result


def get_tracker_class():
    return ORTrack
'''

CONFIG = '''
import json


class _Node(dict):
    __getattr__ = dict.__getitem__


def _nodes(d):
    return _Node({k: _nodes(v) if isinstance(v, dict) else v for k, v in d.items()})


cfg = _nodes({"TEST": {"EPOCH": 300, "TEMPLATE_FACTOR": 1.2, "TEMPLATE_SIZE": 32,
                       "SEARCH_FACTOR": 2.4, "SEARCH_SIZE": 64, "RETURN_CONFIDENCE": False}})


def update_config_from_file(filename):
    with open(filename) as f:
        new = json.load(f)
    for section, values in new.items():
        cfg[section].update(values)
'''


def write_checkout(root: Path, model: str = "tiny", return_confidence: bool = False, gain: float = 6.0,
                   bias: float = 0.5, write_weights: bool = True) -> Path:
    """Write the checkout under ``root`` and, unless told not to, its weights in the checkout's
    default place (``output/checkpoints/train/ortrack/<model>/ORTrack_ep0300.pth.tar``)."""
    import torch

    for pkg in ("lib", "lib/test", "lib/test/tracker", "lib/config", "lib/config/ortrack"):
        (root / pkg).mkdir(parents=True, exist_ok=True)
        (root / pkg / "__init__.py").write_text("")
    (root / "lib/test/tracker/ortrack.py").write_text(TRACKER)
    (root / "lib/config/ortrack/config.py").write_text(CONFIG)
    exp = root / "experiments" / "ortrack"
    exp.mkdir(parents=True, exist_ok=True)
    (exp / f"{model}.yaml").write_text(json.dumps({"TEST": {"RETURN_CONFIDENCE": return_confidence}}))
    if write_weights:
        ckpt = root / "output" / "checkpoints" / "train" / "ortrack" / model / "ORTrack_ep0300.pth.tar"
        ckpt.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"net": {"gain": torch.tensor(gain), "bias": torch.tensor(bias)}}, ckpt)
    return root


def forgetting_checkouts() -> Iterator[None]:
    """Fixture body: every checkout is a top-level package called ``lib``, so drop the previous
    one's modules and ``sys.path`` entry before and after a test."""
    def purge() -> None:
        for name in [n for n in sys.modules if n == "lib" or n.startswith("lib.")]:
            del sys.modules[name]
    purge()
    before = list(sys.path)
    yield
    purge()
    sys.path[:] = before
