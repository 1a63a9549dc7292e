"""Several draws per plan: the medoid is kept, the result is deterministic for a seed."""
import numpy as np
import pytest
import torch

from algorithms.planning.model import PlannerModelConfig, TrajectoryDiffusion
from algorithms.planning.planner import DiffusionPlanner, medoid

TINY = PlannerModelConfig(down_dims=(16, 32), image_channels=(8, 8, 16, 16), step_embed_dim=16, image_embed_dim=32,
                          box_embed_dim=16, num_inference_steps=3)


def test_medoid_picks_the_central_path_not_the_outlier():
    base = np.stack([np.linspace(0, 1, 8), np.zeros(8)], axis=1)
    paths = np.stack([base + [0, 0.1], base - [0, 0.1], base, base + [0, 5.0]])  # one outlier
    m = medoid(paths)
    assert any(np.array_equal(m, p) for p in paths[:3])  # one of the draws, a central one
    assert np.abs(m[:, 1]).max() <= 0.1 + 1e-12


def test_samples_give_a_medoid_of_the_draws_and_stay_seeded():
    torch.manual_seed(0)
    model = TrajectoryDiffusion(TINY).eval()
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    box = np.array([0.6, 0.5, 0.1, 0.3])
    one = DiffusionPlanner(model, samples=1)
    five = DiffusionPlanner(model, samples=5)
    a, b = five.plan(img, box, seed=3), five.plan(img, box, seed=3)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    # the medoid is one of the five draws made from the same noise
    draws = one.model.sample(torch.from_numpy(img)[None].repeat(5, 1, 1, 1), torch.from_numpy(box.astype(np.float32))[None].repeat(5, 1),
                             3, generator=torch.Generator().manual_seed(3)).numpy()
    assert min(np.abs(d - a.waypoints).max() for d in draws) < 1e-5
    with pytest.raises(ValueError, match="samples"):
        DiffusionPlanner(model, samples=0)


class _RecordingCritic:
    """A real (untrained) free-space critic that records the target each selection aims at."""

    def __init__(self):
        from algorithms.planning.freespace import FreeSpaceCritic, FreeSpaceNet
        self.inner = FreeSpaceCritic(FreeSpaceNet())
        self.config, self.targets = self.inner.config, []

    def occupancy(self, images):
        return self.inner.occupancy(images)

    def refine(self, occ, path):
        return self.inner.refine(occ, path)

    def select(self, occ, draws, target=None):
        self.targets.append(None if target is None else np.asarray(target))
        return self.inner.select(occ, draws, target)


@pytest.mark.parametrize("use_box, sight_select, aims", [(True, True, True), (True, False, False), (False, True, False)])
def test_sight_selection_aims_at_the_box_of_a_box_model_only(use_box, sight_select, aims):
    from dataclasses import replace

    from algorithms.planning.camera import PinholeCamera
    torch.manual_seed(0)
    model = TrajectoryDiffusion(replace(TINY, use_box=use_box)).eval()
    critic = _RecordingCritic()
    planner = DiffusionPlanner(model, samples=3, critic=critic, sight_select=sight_select)
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    box = np.array([0.6, 0.5, 0.1, 0.3])
    planner.plan(img, box if use_box else None, seed=1)
    assert len(critic.targets) == 1
    if aims:   # where the box puts the target: the camera's back-projection of the box
        np.testing.assert_allclose(critic.targets[0], PinholeCamera().box_to_ground_point(box), rtol=1e-5)
    else:
        assert critic.targets[0] is None


class _RampCritic:
    """A real critic whose predicted occupancy is a fixed ramp rising to the left (+y)."""

    def __init__(self):
        from algorithms.planning.freespace import FreeSpaceCritic, FreeSpaceNet
        self.inner = FreeSpaceCritic(FreeSpaceNet())
        c = self.inner.config
        self.ramp = np.clip((c.cell_centres()[..., 1] - c.y_min) / (c.y_max - c.y_min), 0, 1).astype(np.float32)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def occupancy(self, images):
        return np.repeat(self.ramp[None], len(images), axis=0)


def test_guidance_pushes_every_draw_down_the_critic_occupancy_before_the_selection():
    from algorithms.planning.planner import GuidanceConfig
    torch.manual_seed(0)
    model = TrajectoryDiffusion(TINY).eval()
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    box = np.array([0.6, 0.5, 0.1, 0.3])
    critic = _RampCritic()
    plain = DiffusionPlanner(model, samples=3, critic=critic).plan(img, box, seed=2).waypoints
    guided = DiffusionPlanner(model, samples=3, critic=critic, guidance=GuidanceConfig(step_m2=0.2, iterations=2))
    a, b = guided.plan(img, box, seed=2).waypoints, guided.plan(img, box, seed=2).waypoints
    np.testing.assert_array_equal(a, b)                                   # still seeded
    assert a[:, 1].mean() < plain[:, 1].mean() - 0.1                      # moved to the free (right) side
    with pytest.raises(ValueError, match="critic"):
        DiffusionPlanner(model, samples=3, guidance=GuidanceConfig())
    with pytest.raises(ValueError):
        GuidanceConfig(step_m2=0.0)
    with pytest.raises(ValueError):
        GuidanceConfig(step_m2=float("inf"))
