"""Conditional denoising diffusion over body-frame trajectories (Diffusion-Policy style).

``TrajectoryDiffusion`` predicts the noise added to a normalized trajectory A (B, T_p, 2),
conditioned on a 160x120 RGB image (small CNN encoder) and, unless ``use_box`` is False
(the no-box ablation), on the target box [cx, cy, w, h] normalized by (W, H, W, H) (MLP).
Conditioning enters a 1-D temporal U-Net through FiLM in every residual block.
Training uses diffusers' ``DDPMScheduler`` (epsilon prediction, MSE); inference uses
``DDIMScheduler`` with few steps (eta = 0). CPU-bound, blocking; no I/O.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class PlannerModelConfig:
    """Architecture and diffusion settings (JSON-able; stored in checkpoints).

    Attributes:
        horizon: T_p, number of waypoints.
        traj_scale_m: fixed scale (m); the network sees waypoints / traj_scale_m.
        use_box: False builds the no-box ablation (box condition removed).
        image_width, image_height: input image size (pixels).
        down_dims: channel widths of the U-Net levels (len - 1 downsamplings; horizon must divide).
        kernel_size, n_groups: temporal conv kernel and GroupNorm groups.
        step_embed_dim, image_embed_dim, box_embed_dim: conditioning embedding sizes.
        image_channels: CNN encoder widths (each stage halves the resolution).
        num_train_timesteps, beta_schedule: DDPM noise schedule.
        clip_sample_range: DDIM/DDPM clip the predicted clean (normalized) trajectory to +-this.
        num_inference_steps: default DDIM steps at inference.
    """

    horizon: int = 8
    traj_scale_m: float = 2.0
    use_box: bool = True
    image_width: int = 160
    image_height: int = 120
    down_dims: tuple[int, ...] = (64, 128, 256)
    kernel_size: int = 3
    n_groups: int = 8
    step_embed_dim: int = 64
    image_embed_dim: int = 128
    box_embed_dim: int = 64
    image_channels: tuple[int, ...] = (32, 64, 96, 128)
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    num_inference_steps: int = 8
    clip_sample_range: float = 5.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "down_dims", tuple(int(d) for d in self.down_dims))
        object.__setattr__(self, "image_channels", tuple(int(d) for d in self.image_channels))
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.horizon % (2 ** (len(self.down_dims) - 1)) != 0:
            raise ValueError(f"horizon {self.horizon} must be divisible by 2**(len(down_dims)-1) for down_dims={self.down_dims}")
        if not self.traj_scale_m > 0:
            raise ValueError(f"traj_scale_m must be > 0, got {self.traj_scale_m}")
        for d in self.down_dims:
            if d % self.n_groups:
                raise ValueError(f"down_dims entry {d} not divisible by n_groups={self.n_groups}")
        for d in self.image_channels:
            if d % self.n_groups:
                raise ValueError(f"image_channels entry {d} not divisible by n_groups={self.n_groups}")
        if self.num_inference_steps < 1 or self.num_inference_steps > self.num_train_timesteps:
            raise ValueError(f"num_inference_steps must be in [1, {self.num_train_timesteps}], got {self.num_inference_steps}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["down_dims"] = list(self.down_dims)
        d["image_channels"] = list(self.image_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PlannerModelConfig":
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown PlannerModelConfig fields: {sorted(unknown)}")
        return cls(**d)


# ----------------------------------------------------------------------------- building blocks
class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=t.device, dtype=torch.float32) * (-math.log(10000.0) / (half - 1)))
        arg = t.float()[:, None] * freq[None]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, k: int, groups: int) -> None:
        super().__init__(nn.Conv1d(c_in, c_out, k, padding=k // 2), nn.GroupNorm(groups, c_out), nn.Mish())


class FiLMResBlock1d(nn.Module):
    """Two conv blocks; the condition sets a per-channel scale and bias between them (FiLM)."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, k: int, groups: int) -> None:
        super().__init__()
        self.block1 = Conv1dBlock(c_in, c_out, k, groups)
        self.block2 = Conv1dBlock(c_out, c_out, k, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.c_out = c_out

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.block1(x)
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.block2(scale * h + bias)
        return h + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """1-D temporal U-Net: input (B, C, T), global condition (B, cond_dim) -> (B, C, T)."""

    def __init__(self, in_dim: int, cond_dim: int, down_dims: tuple[int, ...], k: int, groups: int,
                 step_embed_dim: int) -> None:
        super().__init__()
        self.step_encoder = nn.Sequential(SinusoidalPosEmb(step_embed_dim), nn.Linear(step_embed_dim, 4 * step_embed_dim),
                                          nn.Mish(), nn.Linear(4 * step_embed_dim, step_embed_dim))
        cdim = cond_dim + step_embed_dim
        dims = [in_dim, *down_dims]
        pairs = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(nn.ModuleList([FiLMResBlock1d(a, b, cdim, k, groups), FiLMResBlock1d(b, b, cdim, k, groups),
                                            nn.Conv1d(b, b, 3, 2, 1) if not last else nn.Identity()]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([FiLMResBlock1d(mid, mid, cdim, k, groups), FiLMResBlock1d(mid, mid, cdim, k, groups)])
        self.up = nn.ModuleList()
        for a, b in reversed(pairs[1:]):  # as in Diffusion Policy, the finest skip is not used
            self.up.append(nn.ModuleList([FiLMResBlock1d(2 * b, a, cdim, k, groups), FiLMResBlock1d(a, a, cdim, k, groups),
                                          nn.ConvTranspose1d(a, a, 4, 2, 1)]))
        self.final = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], k, groups), nn.Conv1d(down_dims[0], in_dim, 1))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        c = torch.cat([self.step_encoder(t), cond], dim=-1)
        skips = []
        for r1, r2, down in self.down:
            x = r2(r1(x, c), c)
            skips.append(x)
            x = down(x)
        for m in self.mid:
            x = m(x, c)
        for r1, r2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(r2(r1(x, c), c))
        return self.final(x)


class ImageEncoder(nn.Module):
    """Small CNN: (B, H, W, 3) uint8 RGB -> (B, embed_dim). Keeps a coarse 3x4 spatial layout."""

    def __init__(self, channels: tuple[int, ...], embed_dim: int, groups: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for i, c in enumerate(channels):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(c_in, c, k, stride=2, padding=k // 2), nn.GroupNorm(groups, c), nn.ReLU(inplace=True)]
            c_in = c
        self.features = nn.Sequential(*layers, nn.AdaptiveAvgPool2d((3, 4)))
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(c_in * 12, embed_dim), nn.ReLU(inplace=True),
                                  nn.Linear(embed_dim, embed_dim))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images.permute(0, 3, 1, 2).float().div(255.0).sub(0.5).div(0.25)
        return self.head(self.features(x))


# ----------------------------------------------------------------------------- the model
class TrajectoryDiffusion(nn.Module):
    """Noise-prediction network eps_theta(image, box, A^k, k) plus DDPM/DDIM helpers."""

    def __init__(self, config: PlannerModelConfig) -> None:
        super().__init__()
        from diffusers import DDIMScheduler, DDPMScheduler  # heavy import kept local

        self.config = config
        self.image_encoder = ImageEncoder(config.image_channels, config.image_embed_dim, config.n_groups)
        cond_dim = config.image_embed_dim
        if config.use_box:
            self.box_encoder: nn.Module | None = nn.Sequential(
                nn.Linear(4, config.box_embed_dim), nn.Mish(), nn.Linear(config.box_embed_dim, config.box_embed_dim))
            cond_dim += config.box_embed_dim
        else:
            self.box_encoder = None
        self.unet = ConditionalUnet1D(2, cond_dim, config.down_dims, config.kernel_size, config.n_groups,
                                      config.step_embed_dim)
        sched = dict(num_train_timesteps=config.num_train_timesteps, beta_schedule=config.beta_schedule,
                     clip_sample=True, clip_sample_range=config.clip_sample_range, prediction_type="epsilon")
        self.train_scheduler = DDPMScheduler(**sched)
        self.infer_scheduler = DDIMScheduler(**sched, set_alpha_to_one=True, steps_offset=0)

    # -- conditioning
    def encode(self, images: torch.Tensor, boxes: torch.Tensor | None) -> torch.Tensor:
        """images (B, H, W, 3) uint8, boxes (B, 4) normalized or None (ignored by no-box) -> (B, cond_dim)."""
        if images.ndim != 4 or images.shape[1:] != (self.config.image_height, self.config.image_width, 3):
            raise ValueError(f"images must be (B, {self.config.image_height}, {self.config.image_width}, 3), got {tuple(images.shape)}")
        emb = [self.image_encoder(images)]
        if self.box_encoder is not None:
            if boxes is None:
                raise ValueError("boxes is None but the model was built with use_box=True")
            if boxes.shape != (images.shape[0], 4):
                raise ValueError(f"boxes must be (B, 4), got {tuple(boxes.shape)}")
            emb.append(self.box_encoder(boxes.float()))
        return torch.cat(emb, dim=-1)

    def forward(self, noisy: torch.Tensor, timesteps: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """noisy (B, T, 2) normalized trajectory, timesteps (B,) int, cond (B, D) -> predicted noise (B, T, 2)."""
        return self.unet(noisy.transpose(1, 2), timesteps, cond).transpose(1, 2)

    # -- training
    def loss(self, images: torch.Tensor, boxes: torch.Tensor | None, traj_m: torch.Tensor,
             generator: torch.Generator | None = None) -> torch.Tensor:
        """Epsilon-prediction MSE (paper Eq. 11). traj_m (B, T, 2) body-frame metres."""
        return self.loss_terms(images, boxes, traj_m, generator)[0]

    def loss_terms(self, images: torch.Tensor, boxes: torch.Tensor | None, traj_m: torch.Tensor,
                   generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(epsilon MSE, predicted clean trajectory (B, T, 2) metres, signal level alpha-bar_k (B,)).

        The clean trajectory is the one the predicted noise implies,
        (A^k - sqrt(1 - abar_k) eps) / sqrt(abar_k), differentiable in the network's output, for
        training-time penalties on the path itself (``bench.planner.clearance``).
        """
        if traj_m.ndim != 3 or traj_m.shape[1:] != (self.config.horizon, 2):
            raise ValueError(f"traj_m must be (B, {self.config.horizon}, 2), got {tuple(traj_m.shape)}")
        x0 = traj_m.float() / self.config.traj_scale_m
        noise = torch.randn(x0.shape, generator=generator, device=x0.device)
        t = torch.randint(0, self.config.num_train_timesteps, (x0.shape[0],), generator=generator, device=x0.device)
        noisy = self.train_scheduler.add_noise(x0, noise, t)
        eps = self(noisy, t, self.encode(images, boxes))
        abar = self.train_scheduler.alphas_cumprod.to(x0.device)[t].float()
        a = abar.view(-1, 1, 1)
        x0_hat = (noisy - (1.0 - a).sqrt() * eps) / a.sqrt()
        return F.mse_loss(eps, noise), x0_hat * self.config.traj_scale_m, abar

    # -- inference
    @torch.no_grad()
    def sample(self, images: torch.Tensor, boxes: torch.Tensor | None, num_steps: int | None = None,
               generator: torch.Generator | None = None, draws: int = 1,
               guide: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
        """DDIM sampling (eta = 0): -> (B * draws, T, 2) body-frame metres, each input's ``draws``
        paths consecutive. Blocking, CPU/GPU bound.

        Each input is encoded once and its condition repeated for its draws (the same result as
        repeating the input, without encoding one image ``draws`` times). The initial noise is
        drawn on the CPU from ``generator`` (a CPU generator), so a seed gives the same path on
        every device. Not thread-safe (the scheduler holds the timesteps).

        ``guide`` (reconstruction guidance): called at every step with the predicted clean paths
        (B * draws, T, 2) in metres, returns them moved (e.g. off predicted obstacles); the step
        then denoises towards the moved paths with the model's noise direction unchanged, so the
        later steps re-fit the whole path around the move. The last step's output is the moved
        prediction itself.
        """
        if draws < 1:
            raise ValueError(f"draws must be >= 1, got {draws}")
        steps = self.config.num_inference_steps if num_steps is None else int(num_steps)
        if steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {steps}")
        cond = self.encode(images, boxes)
        if draws > 1:
            cond = cond.repeat_interleave(draws, dim=0)
        x = torch.randn((cond.shape[0], self.config.horizon, 2), generator=generator).to(cond.device)
        sched = self.infer_scheduler
        sched.set_timesteps(steps, device=cond.device)
        stride = self.config.num_train_timesteps // sched.num_inference_steps
        bind = getattr(self.unet, "bind", None)  # a U-Net that prepares once for a fixed condition
        denoise = bind(cond) if bind is not None else (lambda x_bct, t: self.unet(x_bct, t, cond))
        for t in sched.timesteps:
            eps = denoise(x.transpose(1, 2), t.expand(x.shape[0])).transpose(1, 2)
            out = sched.step(eps, t, x, eta=0.0)
            x = out.prev_sample
            if guide is not None:
                prev = int(t) - stride
                abar_prev = sched.alphas_cumprod[prev] if prev >= 0 else sched.final_alpha_cumprod
                x0 = out.pred_original_sample
                moved = guide(x0 * self.config.traj_scale_m) / self.config.traj_scale_m
                x = x + float(abar_prev) ** 0.5 * (moved.to(x.dtype) - x0)
        return x * self.config.traj_scale_m


def count_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))


def to_tensors(images: np.ndarray, boxes: np.ndarray | None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """numpy (B, H, W, 3) uint8 and (B, 4) -> torch tensors (no copy of the image where possible)."""
    img = torch.from_numpy(np.ascontiguousarray(images, dtype=np.uint8))
    box = None if boxes is None else torch.from_numpy(np.asarray(boxes, dtype=np.float32))
    return img, box
