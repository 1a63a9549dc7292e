"""A faster CPU copy of the planner's denoising U-Net, for inference only.

The U-Net runs its 1-D convolutions on sequences of 2-8 steps. At that size the CPU time of
``nn.Conv1d`` / ``nn.ConvTranspose1d`` is set-up, not arithmetic: on the 2-core CI machine one
``Conv1d(64, 8, 3)`` over 8 steps takes ~150 us while the same product as an ``addmm`` takes
~10 us. These modules compute the same function (to float rounding, ~1e-6) as im2col followed by
one ``torch.addmm``; ``with_gemm_convs`` swaps them into a copy of a model. They hold no
gradients and are meant for ``torch.inference_mode``; training keeps the torch modules and the
checkpoints keep torch's parameter layout.

Of what is left, about a third of a denoising step was Python (~140 module calls) and the FiLM
layers' weights, a third of the U-Net's, were read from memory at every step although they only
see the plan's condition and the timestep. ``FilmHoistedUnet`` computes the condition's share
of FiLM once per plan and the timestep's once per timestep, and runs the rest as a TorchScript
graph (``FrozenGraph``), traced and frozen once per input shape. TorchScript is deprecated in favour of
``torch.compile``, but the latter needs a C++ tool chain at run time and compiles for tens of
seconds; where tracing fails (a future torch without it), ``FrozenGraph`` logs it once and runs
the eager modules, which compute the same.

Side-by-side timing: ``oavat bench planner-latency`` (``bench/planner/latency.py``).
"""
from __future__ import annotations

import copy
import logging
import warnings

import torch
from torch import nn
from torch.nn import functional as F

log = logging.getLogger(__name__)


def _supported(conv: nn.Module) -> bool:
    if not isinstance(conv, (nn.Conv1d, nn.ConvTranspose1d)):
        return False
    if conv.groups != 1 or conv.dilation != (1,) or conv.padding_mode != "zeros" or isinstance(conv.padding, str):
        return False
    return not isinstance(conv, nn.ConvTranspose1d) or conv.output_padding == (0,)


def _gemm(columns: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """columns (B, L, K) @ weight (K, C) [+ bias (C,)] -> (B, C, L)."""
    b, n, k = columns.shape
    flat = columns.reshape(b * n, k)
    y = flat @ weight if bias is None else torch.addmm(bias, flat, weight)
    return y.reshape(b, n, -1).transpose(1, 2)


def _columns(x: torch.Tensor, kernel: int, stride: int, pad: int) -> torch.Tensor:
    """(B, C, L) -> (B, L_out, C * kernel): the zero-padded windows, channel-major like torch's weights."""
    if pad:
        x = F.pad(x, (pad, pad))
    windows = x.unfold(2, kernel, stride)  # (B, C, L_out, kernel), a view
    return windows.permute(0, 2, 1, 3).reshape(x.shape[0], windows.shape[2], -1)


class GemmConv1d(nn.Module):
    """``nn.Conv1d`` (groups 1, dilation 1, zero padding) as im2col + GEMM: (B, C_in, L) -> (B, C_out, L_out)."""

    def __init__(self, conv: nn.Conv1d) -> None:
        super().__init__()
        if not isinstance(conv, nn.Conv1d) or not _supported(conv):
            raise ValueError(f"GemmConv1d supports Conv1d with groups=1, dilation=1, zero padding; got {conv!r}")
        self.kernel, self.stride, self.pad = conv.kernel_size[0], conv.stride[0], conv.padding[0]
        w = conv.weight.detach()  # (C_out, C_in, k)
        self.register_buffer("weight", w.reshape(w.shape[0], -1).t().contiguous())  # (C_in * k, C_out)
        self.register_buffer("bias", None if conv.bias is None else conv.bias.detach().clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.kernel == 1 and self.stride == 1 and self.pad == 0:
            return _gemm(x.transpose(1, 2), self.weight, self.bias)
        return _gemm(_columns(x, self.kernel, self.stride, self.pad), self.weight, self.bias)


class GemmConvTranspose1d(nn.Module):
    """``nn.ConvTranspose1d`` (groups 1, dilation 1, no output padding) as zero insertion + a
    stride-1 convolution with the flipped kernel, as im2col + GEMM: (B, C_in, L) -> (B, C_out, L_out),
    L_out = (L - 1) * stride - 2 * padding + kernel."""

    def __init__(self, conv: nn.ConvTranspose1d) -> None:
        super().__init__()
        if not isinstance(conv, nn.ConvTranspose1d) or not _supported(conv):
            raise ValueError("GemmConvTranspose1d supports ConvTranspose1d with groups=1, dilation=1, "
                             f"output_padding=0; got {conv!r}")
        self.kernel, self.stride, self.pad = conv.kernel_size[0], conv.stride[0], conv.padding[0]
        if self.pad > self.kernel - 1:
            raise ValueError(f"padding {self.pad} > kernel - 1 is not supported; got {conv!r}")
        w = conv.weight.detach().flip(-1).transpose(0, 1)  # (C_out, C_in, k), flipped in time
        self.register_buffer("weight", w.reshape(w.shape[0], -1).t().contiguous())  # (C_in * k, C_out)
        self.register_buffer("bias", None if conv.bias is None else conv.bias.detach().clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.stride > 1:  # stride - 1 zeros between neighbours: (B, C, L) -> (B, C, (L - 1) * stride + 1)
            x = F.pad(x.unsqueeze(-1), (0, self.stride - 1)).flatten(2)[..., :1 - self.stride]
        return _gemm(_columns(x, self.kernel, 1, self.kernel - 1 - self.pad), self.weight, self.bias)


def with_gemm_convs(model: nn.Module) -> nn.Module:
    """A deep copy of ``model`` in eval mode with every supported ``Conv1d`` / ``ConvTranspose1d``
    replaced by its GEMM form (others left as they are). The original is not modified."""
    out = copy.deepcopy(model).eval()
    _swap(out)
    return out


def _swap(module: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, nn.Conv1d) and _supported(child):
            setattr(module, name, GemmConv1d(child))
        elif isinstance(child, nn.ConvTranspose1d) and _supported(child):
            setattr(module, name, GemmConvTranspose1d(child))
        else:
            _swap(child)


class FrozenGraph(nn.Module):
    """Wraps an eval-mode module whose ``forward`` takes tensors only; runs a TorchScript trace
    of it, frozen for each new set of input shapes (~0.3 s, once per shape; the planner uses one
    or two), or the module itself where tracing fails. Not thread-safe; no gradients."""

    def __init__(self, module: nn.Module, max_shapes: int = 8) -> None:
        super().__init__()
        self.module = module.eval()
        self.max_shapes = max_shapes
        self._frozen: dict[tuple, torch.jit.ScriptModule] = {}
        self._failed = False

    def forward(self, *args: torch.Tensor) -> torch.Tensor:
        if self._failed:
            return self.module(*args)
        key = tuple((tuple(a.shape), a.dtype, a.device) for a in args)
        fn = self._frozen.get(key)
        if fn is None:
            fn = self._trace(args)
            if fn is None:
                return self.module(*args)
            if len(self._frozen) >= self.max_shapes:
                self._frozen.pop(next(iter(self._frozen)))
            self._frozen[key] = fn
        return fn(*args)

    def _trace(self, args: tuple[torch.Tensor, ...]) -> "torch.jit.ScriptModule | None":
        try:
            with warnings.catch_warnings(), torch.no_grad(), torch.inference_mode(False):
                warnings.simplefilter("ignore")  # TorchScript's deprecation and tracer notices
                copies = tuple(a.clone() for a in args)  # inference tensors cannot be traced
                return torch.jit.freeze(torch.jit.trace(self.module, copies, check_trace=False).eval())
        except Exception as exc:  # noqa: BLE001 - any failure means: run the eager module
            log.warning("TorchScript tracing of the planner U-Net failed (%s: %s); running it eagerly",
                        type(exc).__name__, exc)
            self._failed = True
            return None


def _film_blocks(unet: nn.Module) -> list[nn.Module]:
    """The U-Net's FiLM residual blocks in the order its forward pass runs them."""
    blocks = [b for r1, r2, _ in unet.down for b in (r1, r2)] + list(unet.mid)
    return blocks + [b for r1, r2, _ in unet.up for b in (r1, r2)]


class _FilmBody(nn.Module):
    """The U-Net's forward pass with every block's FiLM scale and bias given:
    (x (B, C, T), film (B | 1, F)) -> (B, C, T), F = sum of 2 x c_out over the blocks."""

    def __init__(self, unet: nn.Module) -> None:
        super().__init__()
        self.down, self.mid, self.up, self.final = unet.down, unet.mid, unet.up, unet.final
        self.offsets: dict[int, int] = {}
        offset = 0
        for block in _film_blocks(unet):
            self.offsets[id(block)] = offset
            offset += 2 * block.c_out
        self.width = offset

    def _block(self, block: nn.Module, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        o, c = self.offsets[id(block)], block.c_out  # python ints: constants in the traced graph
        h = block.block1(x)
        h = block.block2(film[:, o:o + c].unsqueeze(-1) * h + film[:, o + c:o + 2 * c].unsqueeze(-1))
        return h + block.skip(x)

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        skips = []
        for r1, r2, down in self.down:
            x = self._block(r2, self._block(r1, x, film), film)
            skips.append(x)
            x = down(x)
        for m in self.mid:
            x = self._block(m, x, film)
        for r1, r2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(self._block(r2, self._block(r1, x, film), film))
        return self.final(x)


class FilmHoistedUnet(nn.Module):
    """A ``ConditionalUnet1D`` whose FiLM linear layers leave the denoising loop.

    Every block's FiLM is ``Linear(mish([step_embedding(t), cond]))``, which splits exactly into
    a part of the condition (fixed for a plan: computed once by ``bind``) and a part of the
    timestep (the same few DDIM timesteps every plan: computed once per timestep and kept). A
    denoising step then reads only the convolutions' weights: the FiLM weights, a third of the
    U-Net's parameters, are no longer streamed from memory at every step. The convolutions run
    as one frozen TorchScript graph (``FrozenGraph``). Same function as the module it was
    built from, to float rounding (~1e-6). Not thread-safe; no gradients.
    """

    def __init__(self, unet: nn.Module, max_timesteps: int = 1024) -> None:
        super().__init__()
        blocks = _film_blocks(unet)
        step_dim = unet.step_encoder[-1].out_features
        weight = torch.cat([b.film[1].weight.detach() for b in blocks])  # (F, step_dim + cond_dim)
        self.register_buffer("w_step", weight[:, :step_dim].t().contiguous())  # (step_dim, F)
        self.register_buffer("w_cond", weight[:, step_dim:].t().contiguous())  # (cond_dim, F)
        self.register_buffer("bias", torch.cat([b.film[1].bias.detach() for b in blocks]))  # (F,)
        self.step_encoder = unet.step_encoder
        self.body = FrozenGraph(_FilmBody(unet))
        self.max_timesteps = max_timesteps
        self._steps: dict[int, torch.Tensor] = {}

    def _step_part(self, t: torch.Tensor) -> torch.Tensor:
        """t (B,) int -> (1, F) when every entry is the same timestep (sampling), else (B, F)."""
        values = t.tolist()
        if any(v != values[0] for v in values):
            return F.mish(self.step_encoder(t)) @ self.w_step
        part = self._steps.get(values[0])
        if part is None:
            if len(self._steps) >= self.max_timesteps:
                self._steps.clear()
            part = self._steps[values[0]] = F.mish(self.step_encoder(t[:1])) @ self.w_step
        return part

    def bind(self, cond: torch.Tensor):
        """cond (B, cond_dim) -> ``denoise(x (B, C, T), t (B,) int) -> (B, C, T)`` for that
        condition: the condition's share of every FiLM is computed here, once."""
        cond_part = torch.addmm(self.bias, F.mish(cond), self.w_cond)

        def denoise(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return self.body(x, cond_part + self._step_part(t))

        return denoise

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.bind(cond)(x, t)


def fast_cpu_copy(model: nn.Module) -> nn.Module:
    """A deep copy of a ``TrajectoryDiffusion`` (anything with a ``ConditionalUnet1D`` as
    ``unet``) for CPU inference: GEMM convolutions, FiLM hoisted out of the denoising loop, and
    the rest of the U-Net run as frozen TorchScript graphs. The original is unchanged."""
    out = with_gemm_convs(model)
    out.unet = FilmHoistedUnet(out.unet)
    return out
