"""Model shapes, config validation and the no-box ablation."""
import pytest
import torch

from algorithms.planning.model import PlannerModelConfig, TrajectoryDiffusion

TINY = dict(down_dims=(16, 32), image_channels=(8, 8, 16, 16), step_embed_dim=16, image_embed_dim=32, box_embed_dim=16)


def _inputs(b=3):
    g = torch.Generator().manual_seed(0)
    return torch.randint(0, 256, (b, 120, 160, 3), dtype=torch.uint8, generator=g), torch.rand(b, 4, generator=g)


def test_forward_and_sample_shapes():
    m = TrajectoryDiffusion(PlannerModelConfig(**TINY)).eval()
    img, box = _inputs()
    cond = m.encode(img, box)
    assert cond.shape == (3, 32 + 16)
    eps = m(torch.randn(3, 8, 2), torch.tensor([0, 5, 99]), cond)
    assert eps.shape == (3, 8, 2)
    out = m.sample(img, box, num_steps=4, generator=torch.Generator().manual_seed(1))
    assert out.shape == (3, 8, 2) and torch.isfinite(out).all()
    loss = m.loss(img, box, torch.randn(3, 8, 2))
    assert loss.ndim == 0 and loss.item() > 0


def test_loss_terms_give_back_the_clean_trajectory_when_the_noise_is_predicted_exactly(monkeypatch):
    m = TrajectoryDiffusion(PlannerModelConfig(**TINY))
    img, box = _inputs()
    traj = torch.randn(3, 8, 2)
    scale = m.config.traj_scale_m
    # the same draws loss_terms makes: the noise first, then the timesteps
    g = torch.Generator().manual_seed(7)
    noise = torch.randn((3, 8, 2), generator=g)
    t = torch.randint(0, m.config.num_train_timesteps, (3,), generator=g)
    monkeypatch.setattr(m, "forward", lambda noisy, steps, cond: noise)
    mse, x0_hat, abar = m.loss_terms(img, box, traj, generator=torch.Generator().manual_seed(7))
    assert mse.item() == 0.0
    assert torch.allclose(x0_hat, traj, atol=1e-4 * scale / abar.min().sqrt().item())
    assert torch.allclose(abar, m.train_scheduler.alphas_cumprod[t].float())


def test_sampling_is_seeded():
    m = TrajectoryDiffusion(PlannerModelConfig(**TINY)).eval()
    img, box = _inputs(1)
    a = m.sample(img, box, 4, torch.Generator().manual_seed(7))
    b = m.sample(img, box, 4, torch.Generator().manual_seed(7))
    c = m.sample(img, box, 4, torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_nobox_variant_has_no_box_path():
    m = TrajectoryDiffusion(PlannerModelConfig(use_box=False, **TINY)).eval()
    assert m.box_encoder is None
    img, box = _inputs(2)
    assert m.encode(img, None).shape == (2, 32)
    a = m.sample(img, None, 4, torch.Generator().manual_seed(3))
    b = m.sample(img, box, 4, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)  # the box is ignored


def test_full_model_needs_box_and_right_image():
    m = TrajectoryDiffusion(PlannerModelConfig(**TINY))
    img, box = _inputs(1)
    with pytest.raises(ValueError, match="boxes"):
        m.encode(img, None)
    with pytest.raises(ValueError, match="images"):
        m.encode(img[:, :60], box)


@pytest.mark.parametrize("bad", [dict(horizon=6, down_dims=(16, 32, 64)), dict(traj_scale_m=0.0),
                                 dict(num_inference_steps=0), dict(down_dims=(12, 32))])
def test_config_validation(bad):
    with pytest.raises(ValueError):
        PlannerModelConfig(**{**TINY, **bad})


def test_config_dict_round_trip():
    c = PlannerModelConfig(use_box=False, **TINY)
    assert PlannerModelConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown"):
        PlannerModelConfig.from_dict({**c.to_dict(), "bogus": 1})


def test_guided_sampling_denoises_towards_the_moved_prediction():
    m = TrajectoryDiffusion(PlannerModelConfig(**TINY)).eval()
    img, box = _inputs(2)
    plain = m.sample(img, box, 4, torch.Generator().manual_seed(5), draws=2)
    same = m.sample(img, box, 4, torch.Generator().manual_seed(5), draws=2, guide=lambda x0: x0.clone())
    assert torch.equal(plain, same)                      # a guide that moves nothing changes nothing
    seen = []

    def shift_left(x0_m):
        seen.append(x0_m.clone())
        return x0_m + torch.tensor([0.0, 0.3])

    moved = m.sample(img, box, 4, torch.Generator().manual_seed(5), draws=2, guide=shift_left)
    assert len(seen) == 4 and seen[0].shape == (4, 8, 2)  # once per DDIM step, on every draw, in metres
    assert torch.allclose(moved, seen[-1] + torch.tensor([0.0, 0.3]), atol=1e-5)  # the last step returns the move
    assert moved[..., 1].mean() > plain[..., 1].mean() + 0.3
