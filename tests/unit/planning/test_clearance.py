"""The training-time clearance penalty: distance fields, points along a path, the hinge and its gradient."""
import math

import numpy as np
import pytest
import torch

from bench.planner.clearance import ClearanceField, clearance_penalty, distance_field, path_points, sample_distance
from sim.occupancy import obstacle_distance

RES = 0.1


def _room_with_post(post_xy: tuple[float, float], cells: int = 100) -> tuple[np.ndarray, tuple[float, float]]:
    """A 10 m x 10 m empty room (origin = centre of cell (0, 0) at (0, 0)) with one occupied cell."""
    grid = np.zeros((cells, cells), dtype=bool)
    grid[int(round(post_xy[1] / RES)), int(round(post_xy[0] / RES))] = True
    return grid, (0.0, 0.0)


def test_obstacle_distance_is_euclidean_to_the_nearest_obstacle_cell_and_the_border_is_an_obstacle():
    grid, _ = _room_with_post((5.0, 5.0))
    d = obstacle_distance(grid, RES)
    assert d[50, 50] == 0.0
    assert d[50, 53] == pytest.approx(0.3, abs=1e-6)
    assert d[54, 53] == pytest.approx(0.5, abs=1e-6)       # 3-4-5 triangle
    assert d[50, 0] == pytest.approx(0.1, abs=1e-6)        # next to the outside
    with pytest.raises(ValueError, match="2-D"):
        obstacle_distance(np.zeros(5, dtype=bool), RES)


def test_distance_field_is_in_the_body_frame_of_the_tracker():
    grid, origin = _room_with_post((5.0, 7.0))
    field = ClearanceField()
    # the tracker at (5, 5) facing +y (north): the post is 2 m straight ahead
    f = distance_field(grid, origin, RES, np.array([5.0, 5.0, math.pi / 2]), field)
    assert f.shape == field.shape and f.dtype == np.float32
    d = sample_distance(torch.from_numpy(f)[None], torch.tensor([[[2.0, 0.0], [2.0, 0.5], [0.0, 0.0]]]), field)[0]
    # two bilinear reads (world grid -> field cells -> point) blur by up to about a cell
    assert d[0].item() == pytest.approx(0.0, abs=0.1)
    assert d[1].item() == pytest.approx(0.5, abs=0.1)
    assert d[2].item() == pytest.approx(2.0, abs=0.1)


def test_path_points_run_from_the_origin_through_every_waypoint():
    paths = torch.tensor([[[1.0, 0.0], [1.0, 2.0]]])
    pts = path_points(paths, per_segment=2)
    assert torch.allclose(pts[0], torch.tensor([[0.5, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 2.0]]))
    with pytest.raises(ValueError):
        path_points(torch.zeros(2, 3), per_segment=2)
    with pytest.raises(ValueError):
        path_points(paths, per_segment=0)


def test_the_penalty_is_zero_with_room_to_spare_and_its_gradient_pushes_the_path_off_the_obstacle():
    grid, origin = _room_with_post((5.0, 7.0))
    field = ClearanceField()
    f = torch.from_numpy(distance_field(grid, origin, RES, np.array([5.0, 5.0, math.pi / 2]), field))[None]
    # body frame: the post is at (2, 0); a path passing 1 m to its left is clear
    clear = torch.tensor([[[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]]])
    assert clearance_penalty(clear, f, field, margin_m=0.3).item() == 0.0
    # a path grazing it 0.1 m to the left: penalised, and the gradient on the grazing waypoint points left (+y)
    graze = torch.tensor([[[1.0, 0.1], [2.0, 0.1], [3.0, 0.1]]], requires_grad=True)
    pen = clearance_penalty(graze, f, field, margin_m=0.3)
    assert pen.item() > 0.01
    pen.sum().backward()
    assert graze.grad[0, 1, 1].item() < 0.0   # descending the penalty increases y: away from the post
    with pytest.raises(ValueError, match="fields must be"):
        sample_distance(torch.zeros(1, 3, 3), torch.zeros(1, 1, 2), field)


def test_mirroring_a_scene_mirrors_its_field_columns():
    field = ClearanceField()
    grid, origin = _room_with_post((6.0, 5.5))
    mirrored, _ = _room_with_post((6.0, 4.5))     # reflected about y = 5
    pose = np.array([4.0, 5.0, 0.0])
    a = distance_field(grid, origin, RES, pose, field)
    b = distance_field(mirrored, origin, RES, pose, field)
    inner = (slice(5, -5), slice(5, -5))           # away from the room's walls (not symmetric at the cell level)
    assert np.allclose(a[:, ::-1][inner], b[inner], atol=0.11)


def test_field_extent_must_be_symmetric_and_valid():
    with pytest.raises(ValueError, match="symmetric"):
        ClearanceField(y_min=-3.0, y_max=4.0)
    with pytest.raises(ValueError, match="bad"):
        ClearanceField(cell_m=0.0)


def test_training_config_rejects_a_negative_weight_or_margin():
    from bench.planner.train import TrainConfig
    with pytest.raises(ValueError, match="clearance_weight"):
        TrainConfig(data="d", out="o", clearance_weight=-1.0)
    with pytest.raises(ValueError, match="clearance_margin_m"):
        TrainConfig(data="d", out="o", clearance_weight=1.0, clearance_margin_m=0.0)
