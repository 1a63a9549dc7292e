"""Planner API: straight-line baseline geometry and the diffusion planner's contract."""
import numpy as np
import pytest

from algorithms.planning.camera import PinholeCamera
from algorithms.planning.checkpoint import save_checkpoint
from algorithms.planning.model import PlannerModelConfig, TrajectoryDiffusion
from algorithms.planning.planner import DiffusionPlanner, Path, StraightLineConfig, StraightLinePlanner

TINY = dict(down_dims=(16, 32), image_channels=(8, 8, 16, 16), step_embed_dim=16, image_embed_dim=32,
            box_embed_dim=16, num_inference_steps=4)


def _box_for(cam: PinholeCamera, x: float, y: float, h_m: float = 1.7) -> np.ndarray:
    f = cam.focal_px
    cx = cam.width / 2 - f * y / x
    h_px = f * h_m / x
    return np.array([cx / cam.width, 0.5, 0.4 * h_px / cam.width, h_px / cam.height])


def test_straight_line_goes_towards_the_box_and_stops_short():
    cam = PinholeCamera()
    pl = StraightLinePlanner(StraightLineConfig(camera=cam, standoff_m=1.0))
    path = pl.plan(None, _box_for(cam, 5.0, 2.0))
    target = np.array([5.0, 2.0])
    np.testing.assert_allclose(pl.predicted_target(_box_for(cam, 5.0, 2.0)), target, atol=1e-9)
    assert path.waypoints.shape == (8, 2)
    np.testing.assert_allclose(np.linalg.norm(target - path.goal), 1.0, atol=1e-9)
    cross = path.waypoints[:, 0] * target[1] - path.waypoints[:, 1] * target[0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)  # on the line to the target
    close = pl.plan(None, _box_for(cam, 0.8, 0.0))  # closer than the standoff: stay
    np.testing.assert_allclose(close.waypoints, 0.0, atol=1e-9)
    with pytest.raises(ValueError, match="box_norm"):
        pl.plan(None, None)


def test_diffusion_planner_contract(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    box = np.array([0.5, 0.5, 0.1, 0.3])
    p = tmp_path / "full.pt"
    save_checkpoint(p, TrajectoryDiffusion(PlannerModelConfig(**TINY)))
    pl = DiffusionPlanner.load(p)
    a, b = pl.plan(img, box, seed=3), pl.plan(img, box, seed=3)
    assert isinstance(a, Path) and a.waypoints.shape == (8, 2) and a.latency_ms > 0
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    big = pl.plan(np.kron(img, np.ones((2, 2, 1), np.uint8)), box, seed=3)  # 320x240 is resized
    assert big.waypoints.shape == (8, 2)
    with pytest.raises(ValueError, match="box_norm"):
        pl.plan(img, None)
    with pytest.raises(ValueError, match="image_rgb"):
        pl.plan(img.astype(np.float32), box)
    q = tmp_path / "nobox.pt"
    save_checkpoint(q, TrajectoryDiffusion(PlannerModelConfig(use_box=False, **TINY)))
    nb = DiffusionPlanner.load(q, num_steps=2)
    assert nb.plan(img, None, seed=1).source == "diffusion-nobox"
