"""Minimal DINOv3 ViT (plain torch) that loads Meta's official checkpoints.

timm's ``vit_*_patch16_dinov3`` needs torchvision, which is unusable here, so
this module re-implements the inference forward of
``dinov3.models.vision_transformer.DinoVisionTransformer`` with the *same
state-dict key names*::

    cls_token (1,1,D)  storage_tokens (1,R,D)  mask_token (1,D)
    patch_embed.proj.{weight,bias}            rope_embed.periods (D_head/4,)
    blocks.N.norm1.{weight,bias}  blocks.N.attn.qkv.{weight,bias[,bias_mask]}
    blocks.N.attn.proj.{weight,bias}  blocks.N.ls1.gamma  blocks.N.norm2.*
    blocks.N.mlp.fc1.* / fc2.*  (or mlp.w1/w2/w3 for SwiGLU)  blocks.N.ls2.gamma
    norm.{weight,bias}  [cls_norm.*, local_cls_norm.* accepted]

Architecture hyper-parameters (width, depth, heads, registers, FFN type and
width, layer-scale, masked K bias) are inferred from the state dict, so the
same loader serves ViT-S/16 ... ViT-H+/16 (``dinov3_vitl16`` in the paper).
RoPE: axial, coordinates in [-1, 1] per axis ('separate'), periods read from the
checkpoint buffer. Only inference (no drop-path, no coordinate jitter).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["DinoV3Spec", "DinoV3ViT", "load_dinov3", "spec_from_state_dict"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DinoV3Spec:
    """Shape of a DINOv3 ViT; ``spec_from_state_dict`` derives it from a checkpoint."""

    embed_dim: int = 384
    depth: int = 12
    num_heads: int = 6
    patch_size: int = 16
    n_storage_tokens: int = 4
    ffn_hidden: int = 1536
    ffn: str = "mlp"  # "mlp" or "swiglu"
    layerscale: bool = True
    mask_k_bias: bool = True
    qkv_bias: bool = True
    norm_eps: float = 1e-5
    rope_base: float = 100.0
    untie_cls_norm: bool = False

    def __post_init__(self) -> None:
        if self.embed_dim % (4 * self.num_heads) != 0:
            raise ValueError(f"DinoV3Spec.embed_dim={self.embed_dim} must be divisible by 4*num_heads={4 * self.num_heads}")
        if self.ffn not in ("mlp", "swiglu"):
            raise ValueError(f"DinoV3Spec.ffn must be 'mlp' or 'swiglu', got {self.ffn!r}")
        for name in ("embed_dim", "depth", "num_heads", "patch_size", "ffn_hidden"):
            if getattr(self, name) <= 0:
                raise ValueError(f"DinoV3Spec.{name} must be > 0, got {getattr(self, name)}")


def _rotate_half(x: Tensor) -> Tensor:
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat([-x2, x1], dim=-1)


class _Rope(nn.Module):
    def __init__(self, spec: DinoV3Spec) -> None:
        super().__init__()
        d_head = spec.embed_dim // spec.num_heads
        periods = spec.rope_base ** (2 * torch.arange(d_head // 4, dtype=torch.float32) / (d_head // 2))
        self.register_buffer("periods", periods, persistent=True)

    def forward(self, h: int, w: int) -> tuple[Tensor, Tensor]:
        dd = {"device": self.periods.device, "dtype": torch.float32}
        ch = torch.arange(0.5, h, **dd) / h
        cw = torch.arange(0.5, w, **dd) / w
        coords = torch.stack(torch.meshgrid(ch, cw, indexing="ij"), dim=-1).flatten(0, 1)
        coords = 2.0 * coords - 1.0
        angles = 2 * math.pi * coords[:, :, None] / self.periods.float()[None, None, :]
        angles = angles.flatten(1, 2).tile(2)
        return torch.sin(angles), torch.cos(angles)


class _PatchEmbed(nn.Module):
    def __init__(self, spec: DinoV3Spec) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, spec.embed_dim, kernel_size=spec.patch_size, stride=spec.patch_size)


class _Attention(nn.Module):
    def __init__(self, spec: DinoV3Spec) -> None:
        super().__init__()
        d = spec.embed_dim
        self.num_heads = spec.num_heads
        self.qkv = nn.Linear(d, 3 * d, bias=spec.qkv_bias)
        if spec.mask_k_bias and spec.qkv_bias:
            mask = torch.ones(3 * d)
            mask[d:2 * d] = 0.0
            self.qkv.register_buffer("bias_mask", mask, persistent=True)
        self.proj = nn.Linear(d, d, bias=True)

    def forward(self, x: Tensor, rope: tuple[Tensor, Tensor]) -> Tensor:
        b, n, c = x.shape
        bias = self.qkv.bias
        if bias is not None and hasattr(self.qkv, "bias_mask"):
            bias = bias * self.qkv.bias_mask.to(bias.dtype)
        qkv = F.linear(x, self.qkv.weight, bias).reshape(b, n, 3, self.num_heads, c // self.num_heads)
        q, k, v = (t.transpose(1, 2) for t in torch.unbind(qkv, 2))
        sin, cos = rope
        prefix = n - sin.shape[-2]
        q = torch.cat([q[:, :, :prefix], q[:, :, prefix:] * cos + _rotate_half(q[:, :, prefix:]) * sin], dim=2)
        k = torch.cat([k[:, :, :prefix], k[:, :, prefix:] * cos + _rotate_half(k[:, :, prefix:]) * sin], dim=2)
        out = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, c)
        return self.proj(out)


class _Mlp(nn.Module):
    def __init__(self, spec: DinoV3Spec) -> None:
        super().__init__()
        self.fc1 = nn.Linear(spec.embed_dim, spec.ffn_hidden)
        self.fc2 = nn.Linear(spec.ffn_hidden, spec.embed_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class _SwiGLU(nn.Module):
    def __init__(self, spec: DinoV3Spec) -> None:
        super().__init__()
        self.w1 = nn.Linear(spec.embed_dim, spec.ffn_hidden)
        self.w2 = nn.Linear(spec.embed_dim, spec.ffn_hidden)
        self.w3 = nn.Linear(spec.ffn_hidden, spec.embed_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.w3(F.silu(self.w1(x)) * self.w2(x))


class _LayerScale(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), 1e-5))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class _Block(nn.Module):
    def __init__(self, spec: DinoV3Spec) -> None:
        super().__init__()
        d = spec.embed_dim
        self.norm1 = nn.LayerNorm(d, eps=spec.norm_eps)
        self.attn = _Attention(spec)
        self.ls1 = _LayerScale(d) if spec.layerscale else nn.Identity()
        self.norm2 = nn.LayerNorm(d, eps=spec.norm_eps)
        self.mlp = _SwiGLU(spec) if spec.ffn == "swiglu" else _Mlp(spec)
        self.ls2 = _LayerScale(d) if spec.layerscale else nn.Identity()

    def forward(self, x: Tensor, rope: tuple[Tensor, Tensor]) -> Tensor:
        x = x + self.ls1(self.attn(self.norm1(x), rope))
        return x + self.ls2(self.mlp(self.norm2(x)))


class DinoV3ViT(nn.Module):
    """DINOv3 ViT backbone, inference only.

    ``forward_features(x)`` takes (B, 3, H, W) float (ImageNet-normalised RGB,
    H and W multiples of the patch size) and returns ``(cls (B, D),
    patch_tokens (B, H/p * W/p, D))``, both after the final norm.
    """

    def __init__(self, spec: DinoV3Spec) -> None:
        super().__init__()
        self.spec = spec
        d = spec.embed_dim
        self.patch_embed = _PatchEmbed(spec)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        if spec.n_storage_tokens > 0:
            self.storage_tokens = nn.Parameter(torch.zeros(1, spec.n_storage_tokens, d))
        self.mask_token = nn.Parameter(torch.zeros(1, d))
        self.rope_embed = _Rope(spec)
        self.blocks = nn.ModuleList([_Block(spec) for _ in range(spec.depth)])
        self.norm = nn.LayerNorm(d, eps=spec.norm_eps)
        if spec.untie_cls_norm:
            self.cls_norm = nn.LayerNorm(d, eps=spec.norm_eps)

    def forward_features(self, x: Tensor) -> tuple[Tensor, Tensor]:
        p = self.spec.patch_size
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] % p or x.shape[3] % p:
            raise ValueError(f"input must be (B, 3, H, W) with H, W multiples of {p}, got {tuple(x.shape)}")
        t = self.patch_embed.proj(x)
        b, d, h, w = t.shape
        t = t.flatten(2).transpose(1, 2)
        parts = [self.cls_token.expand(b, -1, -1)]
        if self.spec.n_storage_tokens > 0:
            parts.append(self.storage_tokens.expand(b, -1, -1))
        t = torch.cat(parts + [t], dim=1)
        rope = self.rope_embed(h, w)
        for blk in self.blocks:
            t = blk(t, rope)
        r = self.spec.n_storage_tokens + 1
        patches = self.norm(t[:, r:])
        cls = (self.cls_norm if self.spec.untie_cls_norm else self.norm)(t[:, :r])[:, 0]
        return cls, patches


_IGNORED = re.compile(r"^(local_cls_norm\.|head\.|dino_head\.|ibot_head\.)")


def spec_from_state_dict(sd: dict[str, Tensor], norm_eps: float = 1e-5) -> DinoV3Spec:
    """Infer :class:`DinoV3Spec` from official key names/shapes; ValueError if not a DINOv3 ViT."""
    for key in ("cls_token", "patch_embed.proj.weight", "norm.weight", "rope_embed.periods"):
        if key not in sd:
            raise ValueError(f"not a DINOv3 ViT state dict: missing key {key!r}")
    d = int(sd["cls_token"].shape[-1])
    depth = 1 + max(int(m.group(1)) for k in sd if (m := re.match(r"blocks\.(\d+)\.", k)))
    d_head = 4 * int(sd["rope_embed.periods"].shape[0])
    swiglu = "blocks.0.mlp.w1.weight" in sd
    hidden = int(sd["blocks.0.mlp.w1.weight" if swiglu else "blocks.0.mlp.fc1.weight"].shape[0])
    return DinoV3Spec(
        embed_dim=d,
        depth=depth,
        num_heads=d // d_head,
        patch_size=int(sd["patch_embed.proj.weight"].shape[-1]),
        n_storage_tokens=int(sd["storage_tokens"].shape[1]) if "storage_tokens" in sd else 0,
        ffn_hidden=hidden,
        ffn="swiglu" if swiglu else "mlp",
        layerscale="blocks.0.ls1.gamma" in sd,
        mask_k_bias="blocks.0.attn.qkv.bias_mask" in sd,
        qkv_bias="blocks.0.attn.qkv.bias" in sd,
        norm_eps=norm_eps,
        untie_cls_norm="cls_norm.weight" in sd,
    )


def load_dinov3(path: str | Path, device: str = "cpu", norm_eps: float = 1e-5) -> DinoV3ViT:
    """Load an official DINOv3 ``.pth`` (plain state dict, or {'model'|'teacher'|'state_dict': ...}).

    Blocking (reads the file, seconds for ViT-L). FileNotFoundError if ``path`` is
    missing; ValueError if the keys do not match (lists the first unexpected/missing).
    Uses ``torch.load(weights_only=True)``: no pickle code execution.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"DINOv3 checkpoint not found: {p} (download e.g. dinov3_vits16_pretrain_lvd1689m-*.pth from Meta)")
    try:
        sd = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # not a torch file, truncated, or pickled code we refuse to run
        raise ValueError(f"DINOv3 checkpoint {p} cannot be read as a torch state dict: "
                         f"{type(exc).__name__}: {str(exc).splitlines()[0]}") from exc
    for wrapper in ("teacher", "model", "state_dict"):
        if isinstance(sd, dict) and wrapper in sd and isinstance(sd[wrapper], dict):
            sd = sd[wrapper]
    sd = {k.removeprefix("backbone.").removeprefix("module."): v for k, v in sd.items()}
    sd = {k: v for k, v in sd.items() if not _IGNORED.match(k)}
    spec = spec_from_state_dict(sd, norm_eps=norm_eps)
    model = DinoV3ViT(spec)
    missing, unexpected = model.load_state_dict(sd, strict=False)
    # bias_mask is a fixed buffer (ones with zeroed K part): recreate it when absent.
    missing = [k for k in missing if not k.endswith("qkv.bias_mask") and k != "mask_token"]
    if missing or unexpected:
        raise ValueError(f"DINOv3 checkpoint {p} does not match: missing={missing[:5]} unexpected={unexpected[:5]}")
    log.info("loaded DINOv3 %s: D=%d depth=%d heads=%d regs=%d", p.name, spec.embed_dim, spec.depth,
             spec.num_heads, spec.n_storage_tokens)
    return model.to(device).eval()
