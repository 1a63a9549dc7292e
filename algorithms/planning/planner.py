"""Recovery-path planners: the OA-VAT diffusion planner and a straight-line baseline.

Both return a :class:`Path` of ``T_p`` body-frame waypoints (x forward, y left, metres) relative to
the tracker's pose when the image was taken; the start point (0, 0) is implied, not included.
``plan`` blocks for the duration of inference (diffusion, 5 draws + critic, 8 DDIM steps: ~80 ms on one
core of the 2-core CI machine; ``oavat bench planner-latency``).
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from algorithms.planning.camera import PinholeCamera

if TYPE_CHECKING:  # torch stays unimported for the straight-line baseline
    from algorithms.planning.freespace import FreeSpaceCritic
    from algorithms.planning.model import TrajectoryDiffusion

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Path:
    """A planned path.

    Attributes:
        waypoints: (T, 2) float64 body-frame metres at plan time, equally spaced in arc length,
            the last one is the goal; the start (0, 0) is implied.
        source: name of the planner that produced it.
        latency_ms: wall time ``plan`` took.
    """

    waypoints: np.ndarray
    source: str = ""
    latency_ms: float = 0.0

    def __post_init__(self) -> None:
        w = np.asarray(self.waypoints, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 2 or len(w) == 0 or not np.all(np.isfinite(w)):
            raise ValueError(f"waypoints must be a finite (T, 2) array, got shape {np.shape(self.waypoints)}")
        object.__setattr__(self, "waypoints", w)

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1]

    def with_start(self) -> np.ndarray:
        """(T + 1, 2) waypoints with the implied start (0, 0) prepended."""
        return np.vstack([np.zeros((1, 2)), self.waypoints])


class Planner(Protocol):
    def plan(self, image_rgb: np.ndarray, box_norm: np.ndarray | None, seed: int | None = None) -> Path: ...


def _image_tensor(image_rgb: np.ndarray, width: int, height: int, device: str = "cpu"):
    """(H, W, 3) uint8 RGB -> (1, height, width, 3) uint8 tensor (resized if needed)."""
    import torch

    img = np.asarray(image_rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image_rgb must be (H, W, 3) uint8 RGB, got {img.dtype} {img.shape}")
    if img.shape[:2] != (height, width):
        import cv2  # only when a resize is needed
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    img = np.ascontiguousarray(img) if img.flags.writeable else img.copy()  # wire frames are read-only
    return torch.from_numpy(img)[None].to(device)


def _check_box(box_norm: np.ndarray | None) -> np.ndarray:
    if box_norm is None:
        raise ValueError("box_norm is required by this planner, got None")
    b = np.asarray(box_norm, dtype=np.float64).reshape(-1)
    if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] <= 0 or b[3] <= 0:
        raise ValueError(f"box_norm must be finite [cx, cy, w, h] with w, h > 0, got {box_norm!r}")
    return b


def _is_cpu(device: str) -> bool:
    return str(device).split(":")[0] == "cpu"


@dataclass(frozen=True)
class GuidanceConfig:
    """Critic guidance while sampling (``DiffusionPlanner(guidance=...)``): at every DDIM step
    the predicted clean paths take ``iterations`` steps of ``step_m2`` (m per unit of occupancy
    gradient, 1/m) down the critic's blurred predicted occupancy before the next step denoises
    towards them (``TrajectoryDiffusion.sample(guide=...)``)."""

    step_m2: float = 0.05
    iterations: int = 1

    def __post_init__(self) -> None:
        if not (0 < self.step_m2 < float("inf") and self.iterations >= 1):
            raise ValueError(f"bad GuidanceConfig: {self}")

    @classmethod
    def parse(cls, text: str) -> "GuidanceConfig":
        """'0.15' or '0.15x2' (STEP[xITERATIONS], the CLIs' ``--guidance``) -> GuidanceConfig.

        Raises:
            ValueError: the text is not of that form, or the values are out of range.
        """
        step, _, iters = str(text).partition("x")
        try:
            return cls(step_m2=float(step), iterations=int(iters) if iters else 1)
        except ValueError as e:
            raise ValueError(f"guidance must be STEP or STEPxITERATIONS (e.g. 0.15x2), got {text!r}: {e}") from None


class DiffusionPlanner:
    """OA-VAT occlusion-aware planner: DDIM sampling of a trajectory given image (+ box).

    Not thread-safe: use one instance per thread. Latency follows torch's intra-op thread count
    (set it with ``torch.set_num_threads``; see ``oavat bench planner-latency``).
    """

    def __init__(self, model: TrajectoryDiffusion, num_steps: int | None = None, device: str = "cpu",
                 samples: int = 1, critic: "FreeSpaceCritic | None" = None, sight_select: bool = True,
                 fast_cpu: bool = True, guidance: GuidanceConfig | None = None) -> None:
        """Wrap a model; ``num_steps`` DDIM steps per plan (default: the model config's).

        ``samples`` > 1 draws that many paths per plan (one batch) and returns their medoid, the
        sample closest to all the others: it discards the outlier modes a single draw can land in.
        ``critic`` (with ``samples`` > 1): the medoid is taken among the draws the free-space
        critic predicts clear of obstacles, then refined off predicted obstacles (see
        ``algorithms.planning.freespace``). ``sight_select`` (a box model with a critic): of
        those, the draws whose end point the critic predicts to see where the box puts the
        target, when any does (``FreeSpaceCritic.select(target=...)``); a no-box model has no
        box to aim at and keeps the plain critic selection. ``fast_cpu`` (CPU only): sample
        with a copy of the model whose U-Net runs its 1-D convolutions as GEMMs, as a frozen
        TorchScript graph (``algorithms.planning.cpu_inference``; the same paths to float
        rounding, ~2.5x faster per DDIM step on this CPU); ``self.model`` stays the model given
        (a change to its weights later is not seen by the copy). ``guidance`` (with a critic):
        every draw is pushed off the critic's predicted obstacles while it is denoised
        (``GuidanceConfig``), before the selection; None: no guidance.
        """
        self.model = model.to(device).eval()
        from algorithms.planning.cpu_inference import fast_cpu_copy
        self.fast_cpu = bool(fast_cpu) and _is_cpu(device)
        self._sampler = fast_cpu_copy(self.model) if self.fast_cpu else self.model
        self.device = device
        self.num_steps = int(model.config.num_inference_steps if num_steps is None else num_steps)
        if not 1 <= self.num_steps <= model.config.num_train_timesteps:
            raise ValueError(f"num_steps must be in [1, {model.config.num_train_timesteps}], got {self.num_steps}")
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        self.samples = int(samples)
        self.critic = critic
        self.sight_select = bool(sight_select)
        if guidance is not None and critic is None:
            raise ValueError("guidance needs a critic")
        self.guidance = guidance
        self._rng = np.random.default_rng()

    @classmethod
    def load(cls, path: str | os.PathLike[str], num_steps: int | None = None, device: str = "cpu",
             samples: int = 1, critic: "str | os.PathLike[str] | FreeSpaceCritic | None" = None,
             sight_select: bool = True, fast_cpu: bool = True,
             guidance: GuidanceConfig | None = None) -> "DiffusionPlanner":
        """Load a checkpoint written by ``algorithms.planning.checkpoint.save_checkpoint``;
        ``critic``: a free-space critic or the path of its checkpoint (None: plain medoid).

        Raises:
            CheckpointError: missing or corrupt checkpoint (planner or critic).
        """
        from algorithms.planning.checkpoint import load_checkpoint
        model, _ = load_checkpoint(path, device=device)
        if isinstance(critic, (str, os.PathLike)):
            from algorithms.planning.freespace import FreeSpaceCritic
            critic = FreeSpaceCritic.load(critic, device=device)
        return cls(model, num_steps=num_steps, device=device, samples=samples, critic=critic,
                   sight_select=sight_select, fast_cpu=fast_cpu, guidance=guidance)

    def warm_up(self) -> None:
        """Plan once on a blank image, so that the first real plan does not pay for the fast
        copy's U-Net tracing (~0.3 s) or torch's first-call set-up. Blocking."""
        cfg = self.model.config
        self.plan(np.zeros((cfg.image_height, cfg.image_width, 3), np.uint8), np.array([0.5, 0.5, 0.1, 0.3]), seed=0)

    @property
    def uses_box(self) -> bool:
        return self.model.config.use_box

    @property
    def horizon(self) -> int:
        return self.model.config.horizon

    def plan(self, image_rgb: np.ndarray, box_norm: np.ndarray | None, seed: int | None = None) -> Path:
        """Plan one recovery path.

        Args:
            image_rgb: (H, W, 3) uint8 RGB; resized to the model's size if different.
            box_norm: (4,) [cx, cy, w, h] / (W, H, W, H) of the (predicted) target box; may be None
                only for a no-box model (ignored by it otherwise).
            seed: seeds the initial noise (same seed + same input -> same path); None = fresh noise.
        Returns:
            Path with (T_p, 2) body-frame waypoints in metres.
        """
        import torch

        t0 = time.perf_counter()
        cfg = self.model.config
        img_t = _image_tensor(image_rgb, cfg.image_width, cfg.image_height, self.device)
        box = _check_box(box_norm) if self.uses_box else None
        gen = torch.Generator(device="cpu").manual_seed(int(seed) if seed is not None else int(self._rng.integers(2 ** 62)))
        box_t = None if box is None else torch.from_numpy(box.astype(np.float32))[None].to(self.device)
        wp = self.sample_paths(img_t, box_t, gen)[0]
        return Path(wp, source="diffusion" if self.uses_box else "diffusion-nobox",
                    latency_ms=(time.perf_counter() - t0) * 1e3)

    def line_clear(self, image_rgb: np.ndarray, goal_body: np.ndarray) -> bool | None:
        """Whether the critic predicts the straight segment from the drone to ``goal_body`` (2,)
        m (body frame; clipped to the critic's grid) clear of obstacles; None without a critic.
        Blocking, one CNN forward pass (~5 ms on this CPU)."""
        if self.critic is None:
            return None
        c = self.critic.config
        return self.critic.line_clear(self.critic.occupancy(_image_tensor(image_rgb, c.image_width, c.image_height))[0],
                                      goal_body)

    def sample_paths(self, images, boxes, generator) -> np.ndarray:
        """Batched plans: images (B, H, W, 3) uint8 tensor, boxes (B, 4) tensor or None ->
        (B, T, 2) float64 metres; with `samples` > 1 each is the medoid of that many draws."""
        import torch

        k = self.samples
        occ = None if self.critic is None or (k == 1 and self.guidance is None) else self.critic.occupancy(images)
        guide = None if self.guidance is None else self._guide(occ, k)
        with torch.inference_mode():
            x = self._sampler.sample(images.to(self.device), None if boxes is None else boxes.to(self.device),
                                     self.num_steps, generator=generator, draws=k, guide=guide)
        paths = x.cpu().numpy().astype(np.float64)
        if k == 1:
            return paths
        paths = paths.reshape(-1, k, *paths.shape[1:])
        if occ is None:
            return np.stack([medoid(p) for p in paths])
        targets: list[np.ndarray | None] = [None] * len(paths)
        if self.sight_select and boxes is not None:
            cam = PinholeCamera(self.model.config.image_width, self.model.config.image_height)
            targets = [cam.box_to_ground_point(b) for b in boxes.cpu().numpy().astype(np.float64)]
        return np.stack([self.critic.refine(o, medoid(p[self.critic.select(o, p, t)]))
                         for p, o, t in zip(paths, occ, targets)])

    def _guide(self, occupancy: np.ndarray, draws: int):
        """The ``guide`` of ``TrajectoryDiffusion.sample`` for a batch whose image b has the
        predicted occupancy ``occupancy[b]`` and ``draws`` consecutive paths."""
        import torch

        g, critic = self.guidance, self.critic
        fields = [critic.gradient_field(o) for o in occupancy]

        def guide(x0_m: "torch.Tensor") -> "torch.Tensor":
            w = x0_m.detach().cpu().numpy().astype(np.float64).reshape(len(fields), draws, *x0_m.shape[1:])
            for b, f in enumerate(fields):
                for _ in range(g.iterations):
                    w[b] -= g.step_m2 * critic.path_gradient(f, w[b])
            return torch.from_numpy(w.reshape(x0_m.shape)).to(x0_m.device, x0_m.dtype)

        return guide


def medoid(paths: np.ndarray) -> np.ndarray:
    """(K, T, 2) -> (T, 2): the path with the smallest summed mean-waypoint distance to the others."""
    d = np.linalg.norm(paths[:, None] - paths[None, :], axis=-1).mean(axis=-1)  # (K, K)
    return paths[int(np.argmin(d.sum(axis=1)))]


@dataclass(frozen=True)
class StraightLineConfig:
    """Straight-line baseline settings.

    Attributes:
        horizon: number of waypoints T_p.
        standoff_m: the path stops this far short of the predicted target (the expert's viewing distance).
        person_height_m: nominal person height used to get distance from the box height.
        max_range_m: predicted target distance is clipped to this.
        camera: camera model (image size and FOV) used for back-projection.
    """

    horizon: int = 8
    standoff_m: float = 2.5
    person_height_m: float = 1.7
    max_range_m: float = 10.0
    camera: PinholeCamera = field(default_factory=PinholeCamera)

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.standoff_m < 0:
            raise ValueError(f"standoff_m must be >= 0, got {self.standoff_m}")
        if not self.person_height_m > 0:
            raise ValueError(f"person_height_m must be > 0, got {self.person_height_m}")
        if not self.max_range_m > 0:
            raise ValueError(f"max_range_m must be > 0, got {self.max_range_m}")


class StraightLinePlanner:
    """Baseline: fly straight towards where the box says the target is, stopping ``standoff_m`` short.

    The target's ground position comes from back-projecting the box (distance from its height with
    a nominal person height, bearing from its centre column via the camera's FOV). Ignores the image.
    """

    def __init__(self, config: StraightLineConfig | None = None) -> None:
        self.config = config or StraightLineConfig()

    @property
    def horizon(self) -> int:
        return self.config.horizon

    def predicted_target(self, box_norm: np.ndarray) -> np.ndarray:
        """(2,) body-frame metres of the target implied by the box (range-clipped)."""
        p = self.config.camera.box_to_ground_point(_check_box(box_norm), self.config.person_height_m)
        r = float(np.linalg.norm(p))
        return p * (self.config.max_range_m / r) if r > self.config.max_range_m else p

    def plan(self, image_rgb: np.ndarray | None, box_norm: np.ndarray | None, seed: int | None = None) -> Path:
        """Plan a straight path; ``image_rgb`` and ``seed`` are accepted for API parity and ignored."""
        from algorithms.planning.geometry import resample_polyline

        t0 = time.perf_counter()
        target = self.predicted_target(box_norm)
        r = float(np.linalg.norm(target))
        end = target * max(0.0, r - self.config.standoff_m) / r if r > 1e-9 else np.zeros(2)
        wp = resample_polyline(np.stack([np.zeros(2), end]), self.config.horizon)
        return Path(wp, source="straight", latency_ms=(time.perf_counter() - t0) * 1e3)
