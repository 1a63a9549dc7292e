"""ORTrack (the paper's tracker T) as a drop-in for `DCFTracker`, loaded from a user's own checkout.

Nothing of ORTrack ships with oavat: no package on PyPI, no weights. A user who has the code
(github.com/wuyou3474/ORTrack, or the copy inside the OA-VAT authors' repository) and a trained
checkpoint points :class:`ORTrackConfig` at both. This module then

- imports ``lib.test.tracker.ortrack.ORTrack`` from that checkout (its modules form a top-level
  package called ``lib``) and builds the tracker's parameters as the checkout's own
  ``lib/test/parameter/ortrack.py`` does: the experiment file
  ``experiments/ortrack/<model>.yaml`` read through ``lib.config.ortrack.config``, template and
  search factors and sizes from its ``TEST`` section;
- converts boxes: ours are [cx, cy, w, h] px, ORTrack's [x, y, w, h] px; frames are RGB uint8
  (H, W, 3) in both (ORTrack's own test loop feeds it RGB);
- reports a confidence in [0, 1]: the checkout's own (the authors' copy returns ``confidence``,
  the maximum of the Hann-windowed score map) or, for upstream ORTrack, which returns none, the
  same quantity read from the ``score_map`` its network's forward returns. With an
  ``appearance`` callback it is combined with the prototype similarity exactly as in
  `DCFTracker` (``c = sqrt(c_score * c_app)``);
- ``relocate(box)`` moves ORTrack's ``state`` (the centre and size its next search region is
  cut around) without a new template.

ORTrack moves its network and every input tensor with unconditional ``.cuda()`` calls. Where
CUDA is not available (or ``device="cpu"``), those calls are made no-ops while ORTrack's own
code runs, so an unmodified checkout runs on the CPU (a ViT-tiny at 256 px search size: tens of
ms per update, blocking). The patch is process-wide for the duration of each call: do not run
other CUDA-bound torch code in other threads of the same process meanwhile.
"""
from __future__ import annotations

import contextlib
import importlib
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from algorithms.tracking.sot import AppearanceFn, TrackedBox, with_appearance
from algorithms.types import clip_box, validate_box, validate_image

__all__ = ["ORTrackConfig", "ORTrackTracker", "ORTrackUnavailable"]


class ORTrackUnavailable(RuntimeError):
    """The checkout, its experiment file, its checkpoint or its dependencies are missing or broken."""


@dataclass(frozen=True)
class ORTrackConfig:
    """Where the user's ORTrack lives and how to run it.

    project_dir: the checkout's root (it holds ``lib/`` and ``experiments/``).
    model: experiment name, ``experiments/ortrack/<model>.yaml`` (e.g. ``deit_tiny_patch16_224``).
    checkpoint: the trained weights; "" = the checkout's own default place,
        ``output/checkpoints/train/ortrack/<model>/ORTrack_ep<TEST.EPOCH>.pth.tar``.
    device: "auto" (CUDA when available), "cpu" or "cuda".
    sim_low / sim_high: the appearance term's range, as `DCFConfig` (the pipeline calibrates them
        per descriptor).
    min_size_px: smallest box side accepted from or handed to ORTrack.
    """

    project_dir: str = ""
    model: str = "deit_tiny_patch16_224"
    checkpoint: str = ""
    device: str = "auto"
    sim_low: float = 0.5
    sim_high: float = 0.85
    min_size_px: float = 4.0

    def __post_init__(self) -> None:
        if not self.project_dir:
            raise ValueError("ORTrackConfig.project_dir is required: the root of your ORTrack checkout")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"ORTrackConfig.device must be 'auto', 'cpu' or 'cuda', got {self.device!r}")
        if not self.sim_low < self.sim_high:
            raise ValueError(f"ORTrackConfig needs sim_low < sim_high, got {self.sim_low}, {self.sim_high}")
        if not self.min_size_px > 0:
            raise ValueError(f"ORTrackConfig.min_size_px must be > 0, got {self.min_size_px}")


@contextlib.contextmanager
def _cuda_calls_stay_on_cpu(active: bool) -> Iterator[None]:
    """While active, ``Tensor.cuda()`` and ``Module.cuda()`` return their object unchanged."""
    if not active:
        yield
        return
    import torch

    tensor_cuda, module_cuda = torch.Tensor.cuda, torch.nn.Module.cuda
    torch.Tensor.cuda = lambda self, *a, **k: self  # type: ignore[method-assign]
    torch.nn.Module.cuda = lambda self, *a, **k: self  # type: ignore[method-assign]
    try:
        yield
    finally:
        torch.Tensor.cuda, torch.nn.Module.cuda = tensor_cuda, module_cuda  # type: ignore[method-assign]


def _import_checkout(project: Path) -> tuple[Any, Any]:
    """(the checkout's tracker module, its config module). Raises ORTrackUnavailable."""
    if not (project / "lib" / "test" / "tracker" / "ortrack.py").is_file():
        raise ORTrackUnavailable(f"{project} is not an ORTrack checkout: lib/test/tracker/ortrack.py is missing "
                                 "(clone github.com/wuyou3474/ORTrack and pass its root)")
    loaded = sys.modules.get("lib")
    if loaded is not None:
        where = [Path(p).resolve() for p in getattr(loaded, "__path__", [])]
        if project.resolve() / "lib" not in where:
            raise ORTrackUnavailable(f"a different package named 'lib' is already imported ({where}); ORTrack's "
                                     "modules live in a top-level 'lib' package, so load it in a fresh process")
    if str(project) not in sys.path:
        sys.path.insert(0, str(project))
    try:
        modules = (importlib.import_module("lib.test.tracker.ortrack"),
                   importlib.import_module("lib.config.ortrack.config"))
    except Exception as exc:  # ImportError of one of ORTrack's own dependencies, or its code failing
        raise ORTrackUnavailable(f"importing ORTrack from {project} failed: {type(exc).__name__}: {exc} "
                                 "(install the checkout's requirements.txt into this environment)") from exc
    for mod in modules:
        if project.resolve() not in Path(mod.__file__).resolve().parents:
            raise ORTrackUnavailable(f"{mod.__name__} was imported from {mod.__file__}, not from {project}")
    return modules


class _Params:
    """The attributes ORTrack's tracker reads from its ``params`` (upstream and the authors' copy)."""

    def __init__(self, cfg: Any, checkpoint: str) -> None:
        test = cfg.TEST
        self.cfg = cfg
        self.checkpoint = checkpoint
        self.debug = False
        self.save_all_boxes = False
        self.template_factor = float(test.TEMPLATE_FACTOR)
        self.template_size = int(test.TEMPLATE_SIZE)
        self.search_factor = float(test.SEARCH_FACTOR)
        self.search_size = int(test.SEARCH_SIZE)
        # the authors' copy declares a target lost by itself below a threshold; the pipeline's
        # state machine decides that here, so its own rule never fires
        self.lost_threshold = 0.0
        self.max_lost_frames = 1 << 30
        self.keep_last_position = True


class ORTrackTracker(TrackedBox):
    """``init(frame, box)``, ``update(frame) -> (box, confidence)``, ``relocate(box)``: the
    `DCFTracker` contract, computed by a user's ORTrack. Blocking; loading happens in the
    constructor (raises ORTrackUnavailable with what is missing)."""

    def __init__(self, config: ORTrackConfig, appearance: AppearanceFn | None = None) -> None:
        self.config = config
        self.appearance = appearance
        project = Path(config.project_dir).expanduser()
        tracker_mod, config_mod = _import_checkout(project)
        experiment = project / "experiments" / "ortrack" / f"{config.model}.yaml"
        if not experiment.is_file():
            raise ORTrackUnavailable(f"ORTrack experiment file {experiment} not found (ORTrackConfig.model "
                                     f"{config.model!r}; the checkout's experiments/ortrack/ lists the models)")
        try:
            config_mod.update_config_from_file(str(experiment))
            cfg = config_mod.cfg
            epoch = int(cfg.TEST.EPOCH)
        except Exception as exc:
            raise ORTrackUnavailable(f"ORTrack could not read {experiment}: {type(exc).__name__}: {exc}") from exc
        ckpt = Path(config.checkpoint).expanduser() if config.checkpoint else (
            project / "output" / "checkpoints" / "train" / "ortrack" / config.model / f"ORTrack_ep{epoch:04d}.pth.tar")
        if not ckpt.is_file():
            raise ORTrackUnavailable(f"ORTrack checkpoint {ckpt} not found (train one with the checkout's "
                                     "tracking/train.py or download its released weights, then pass the file)")
        import torch

        if config.device == "cuda" and not torch.cuda.is_available():
            raise ORTrackUnavailable("ORTrackConfig.device is 'cuda' but torch sees no CUDA device")
        self._on_cpu = config.device == "cpu" or not torch.cuda.is_available()
        with _cuda_calls_stay_on_cpu(self._on_cpu):
            try:
                self._ortrack = tracker_mod.ORTrack(_Params(cfg, str(ckpt)), "oavat")
            except Exception as exc:
                raise ORTrackUnavailable(f"ORTrack could not load {ckpt}: {type(exc).__name__}: {exc}") from exc
        self._score_map: Any = None
        network = getattr(self._ortrack, "network", None)
        if network is not None and callable(getattr(network, "forward", None)):
            # ORTrack calls ``network.forward(...)`` itself, which module hooks do not see: wrap it
            network.forward = self._keeping_score_map(network.forward)
        self._box: np.ndarray | None = None
        self.last_score = float("nan")
        self.last_similarity: float | None = None
        self.last_confidence = 0.0

    def _keeping_score_map(self, forward: Callable[..., Any]) -> Callable[..., Any]:
        def forward_keeping_score_map(*args: Any, **kwargs: Any) -> Any:
            out = forward(*args, **kwargs)
            if isinstance(out, dict) and "score_map" in out:
                self._score_map = out["score_map"]
            return out
        return forward_keeping_score_map

    @staticmethod
    def _to_xywh(box: np.ndarray) -> list[float]:
        return [float(box[0] - box[2] / 2), float(box[1] - box[3] / 2), float(box[2]), float(box[3])]

    def init(self, frame: np.ndarray, box: np.ndarray) -> None:
        """Start tracking ``box`` [cx, cy, w, h] px in ``frame`` (H, W, 3) uint8 RGB (a new template)."""
        validate_image(frame, "frame")
        h_img, w_img = frame.shape[:2]
        b = clip_box(validate_box(box), w_img, h_img, self.config.min_size_px)
        with _cuda_calls_stay_on_cpu(self._on_cpu):
            self._ortrack.initialize(frame, {"init_bbox": self._to_xywh(b)})
        self._box = b
        self.last_score, self.last_similarity, self.last_confidence = 1.0, None, 1.0

    def relocate(self, box: np.ndarray) -> None:
        """Centre (and size) the next search region on ``box`` [cx, cy, w, h] px, keeping the
        template. RuntimeError before :meth:`init`."""
        if self._box is None:
            raise RuntimeError("ORTrackTracker.relocate before init(frame, box)")
        b = validate_box(box)
        b = np.concatenate([b[:2], np.maximum(b[2:], self.config.min_size_px)])
        self._ortrack.state = self._to_xywh(b)
        self._box = b

    def _score(self, result: dict) -> float:
        for key in ("confidence", "conf_score"):
            if key in result:
                return float(result[key])
        sm = self._score_map
        if sm is None:
            raise ORTrackUnavailable("this ORTrack returns no confidence and its network no 'score_map'")
        window = getattr(self._ortrack, "output_window", None)
        return float((sm * window).max() if window is not None else sm.max())

    def update(self, frame: np.ndarray) -> tuple[np.ndarray, float]:
        """Track one frame; returns (box (4,) px, confidence in [0, 1]). A box ORTrack gives up on
        (zero size, NaN) keeps the last one at confidence 0. RuntimeError before init."""
        if self._box is None:
            raise RuntimeError("ORTrackTracker.update before init(frame, box)")
        validate_image(frame, "frame")
        self._score_map = None
        with _cuda_calls_stay_on_cpu(self._on_cpu):
            result = self._ortrack.track(frame)
        x, y, w, h = (float(v) for v in result["target_bbox"])
        score = float(np.clip(self._score(result), 0.0, 1.0))
        if not (math.isfinite(x + y + w + h) and w > 0 and h > 0 and math.isfinite(score)):
            self.last_score, self.last_similarity, self.last_confidence = 0.0, None, 0.0
            return self._box.copy(), 0.0
        h_img, w_img = frame.shape[:2]
        new = np.array([x + w / 2, y + h / 2, max(w, self.config.min_size_px), max(h, self.config.min_size_px)])
        new[0] = float(np.clip(new[0], 0.0, w_img - 1.0))
        new[1] = float(np.clip(new[1], 0.0, h_img - 1.0))
        self._box = new
        sim = self.appearance(frame, new.copy()) if self.appearance is not None else None
        conf = with_appearance(score, sim, self.config.sim_low, self.config.sim_high)
        self.last_score, self.last_similarity, self.last_confidence = score, sim, conf
        return new.copy(), conf
