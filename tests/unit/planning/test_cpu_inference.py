"""The planner's CPU inference copy computes what the torch modules compute."""
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from algorithms.planning import cpu_inference
from algorithms.planning.cpu_inference import (FilmHoistedUnet, GemmConv1d, GemmConvTranspose1d, fast_cpu_copy,
                                               with_gemm_convs)
from algorithms.planning.model import PlannerModelConfig, TrajectoryDiffusion
from algorithms.planning.planner import DiffusionPlanner

WEIGHTS = Path(__file__).resolve().parents[3] / "algorithms" / "planning" / "weights"
TINY = PlannerModelConfig(down_dims=(16, 32, 64), image_channels=(8, 8, 16, 16), step_embed_dim=16, image_embed_dim=32,
                          box_embed_dim=16, num_inference_steps=4)


CONV = [(nn.Conv1d, GemmConv1d, *a) for a in [
    (2, 16, 3, 1, 1, True, 8), (16, 16, 3, 2, 1, True, 8), (16, 2, 1, 1, 0, True, 8), (8, 4, 5, 1, 2, False, 7),
    (8, 4, 3, 3, 0, True, 11), (4, 4, 1, 2, 0, True, 6)]]
CONV_TRANSPOSE = [(nn.ConvTranspose1d, GemmConvTranspose1d, *a) for a in [
    (16, 16, 4, 2, 1, True, 2), (16, 8, 4, 2, 1, False, 4), (8, 8, 3, 1, 1, True, 5), (4, 6, 2, 2, 0, True, 3),
    (4, 4, 5, 3, 2, True, 4)]]


@pytest.mark.parametrize("torch_cls, gemm_cls, c_in, c_out, k, stride, pad, bias, length", CONV + CONV_TRANSPOSE)
def test_gemm_convolutions_match_torch(torch_cls, gemm_cls, c_in, c_out, k, stride, pad, bias, length):
    torch.manual_seed(0)
    conv = torch_cls(c_in, c_out, k, stride, pad, bias=bias)
    x = torch.randn(3, c_in, length)
    with torch.inference_mode():
        torch.testing.assert_close(gemm_cls(conv)(x), conv(x), rtol=1e-5, atol=1e-5)


def test_unsupported_convolutions_are_refused_by_name_and_left_alone_by_the_swap():
    grouped = nn.Conv1d(4, 4, 3, padding=1, groups=2)
    with pytest.raises(ValueError, match="groups=1"):
        GemmConv1d(grouped)
    with pytest.raises(ValueError, match="output_padding=0"):
        GemmConvTranspose1d(nn.ConvTranspose1d(4, 4, 3, 2, 1, output_padding=1))
    net = nn.Sequential(grouped, nn.Conv1d(4, 4, 3, padding=1))
    swapped = with_gemm_convs(net)
    assert swapped[0] is not grouped and isinstance(swapped[0], nn.Conv1d)  # a copy, not swapped
    assert isinstance(swapped[1], GemmConv1d)
    assert isinstance(net[1], nn.Conv1d)  # the original is untouched


def test_fast_copy_predicts_the_same_noise_and_traces_once_per_shape():
    torch.manual_seed(2)
    model = TrajectoryDiffusion(TINY).eval()
    fast = fast_cpu_copy(model)
    assert isinstance(fast.unet, FilmHoistedUnet) and not isinstance(model.unet, FilmHoistedUnet)
    with torch.inference_mode():
        for batch in (5, 5, 3):
            x, cond = torch.randn(batch, TINY.horizon, 2), torch.randn(batch, TINY.image_embed_dim + TINY.box_embed_dim)
            t = torch.full((batch,), 7)
            torch.testing.assert_close(fast(x, t, cond), model(x, t, cond), rtol=1e-4, atol=1e-5)
        # timesteps that differ across the batch (training-style input) take the general path
        x, cond, t = torch.randn(4, TINY.horizon, 2), torch.randn(4, 48), torch.tensor([0, 3, 50, 99])
        torch.testing.assert_close(fast(x, t, cond), model(x, t, cond), rtol=1e-4, atol=1e-5)
    assert len(fast.unet.body._frozen) == 3 and not fast.unet.body._failed
    assert sorted(fast.unet._steps) == [7]  # the timestep's FiLM share is kept, the mixed batch's is not


def test_hoisted_film_splits_the_linear_layers_exactly():
    """The condition's and the timestep's shares of every block's FiLM add up to the block's own
    FiLM output, block by block, in the order the forward pass uses them."""
    torch.manual_seed(5)
    model = TrajectoryDiffusion(TINY).eval()
    hoisted = FilmHoistedUnet(model.unet)
    cond, t = torch.randn(3, 48), torch.full((3,), 11)
    with torch.inference_mode():
        film = torch.addmm(hoisted.bias, torch.nn.functional.mish(cond), hoisted.w_cond) + hoisted._step_part(t)
        c = torch.cat([model.unet.step_encoder(t), cond], dim=-1)
        offset = 0
        for block in cpu_inference._film_blocks(model.unet):
            width = 2 * block.c_out
            torch.testing.assert_close(film[:, offset:offset + width], block.film(c), rtol=1e-5, atol=1e-5)
            offset += width
    assert offset == hoisted.body.module.width == hoisted.bias.numel()
    n_film = sum(b.film[1].weight.numel() for b in cpu_inference._film_blocks(model.unet))
    assert n_film == hoisted.w_step.numel() + hoisted.w_cond.numel()


def test_sampling_with_the_fast_copy_matches_the_model():
    torch.manual_seed(6)
    model = TrajectoryDiffusion(TINY).eval()
    fast = fast_cpu_copy(model)
    images = torch.randint(0, 255, (2, TINY.image_height, TINY.image_width, 3), dtype=torch.uint8)
    boxes = torch.tensor([[0.5, 0.5, 0.1, 0.3], [0.3, 0.6, 0.05, 0.2]])
    with torch.inference_mode():
        a = fast.sample(images, boxes, 4, generator=torch.Generator().manual_seed(1), draws=3)
        b = model.sample(images, boxes, 4, generator=torch.Generator().manual_seed(1), draws=3)
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_a_failed_trace_is_logged_once_and_the_eager_unet_runs(monkeypatch, caplog):
    def refuse(*args, **kwargs):
        raise RuntimeError("no TorchScript here")

    monkeypatch.setattr(torch.jit, "trace", refuse)
    torch.manual_seed(3)
    model = TrajectoryDiffusion(TINY).eval()
    fast = fast_cpu_copy(model)
    x, cond, t = torch.randn(2, TINY.horizon, 2), torch.randn(2, 48), torch.full((2,), 3)
    with torch.inference_mode(), caplog.at_level("WARNING", logger=cpu_inference.__name__):
        out = [fast(x, t, cond) for _ in range(3)]
        ref = model(x, t, cond)
    for o in out:
        torch.testing.assert_close(o, ref, rtol=1e-5, atol=1e-6)
    assert fast.unet.body._failed and sum("no TorchScript here" in r.getMessage() for r in caplog.records) == 1


@pytest.mark.parametrize("checkpoint", ["planner.pt", "planner-nobox.pt"])
def test_shipped_planners_plan_the_same_paths_with_the_fast_copy(checkpoint):
    rng = np.random.default_rng(4)
    kwargs = dict(samples=5, critic=WEIGHTS / "freespace.pt")
    fast = DiffusionPlanner.load(WEIGHTS / checkpoint, **kwargs)
    plain = DiffusionPlanner.load(WEIGHTS / checkpoint, fast_cpu=False, **kwargs)
    assert fast.fast_cpu and not plain.fast_cpu
    for seed in range(3):
        img = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
        box = np.array([0.4 + 0.1 * seed, 0.55, 0.08, 0.3])
        np.testing.assert_allclose(fast.plan(img, box, seed=seed).waypoints, plain.plan(img, box, seed=seed).waypoints,
                                   atol=1e-4)


@pytest.mark.gpu
@pytest.mark.parametrize("checkpoint", ["planner.pt", "planner-nobox.pt"])
def test_shipped_planners_plan_the_cpu_s_paths_on_cuda(checkpoint):
    """Where a CUDA device is lent: the planner and its critic on the GPU give the CPU's paths
    (the noise is drawn on the CPU from the seed, so only float rounding differs)."""
    rng = np.random.default_rng(5)
    kwargs = dict(samples=5, critic=WEIGHTS / "freespace.pt", fast_cpu=False)
    cpu = DiffusionPlanner.load(WEIGHTS / checkpoint, **kwargs)
    gpu = DiffusionPlanner.load(WEIGHTS / checkpoint, device="cuda", **kwargs)
    for seed in range(3):
        img = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
        box = np.array([0.45 + 0.1 * seed, 0.55, 0.08, 0.3])
        np.testing.assert_allclose(gpu.plan(img, box, seed=seed).waypoints, cpu.plan(img, box, seed=seed).waypoints,
                                   atol=2e-3)
