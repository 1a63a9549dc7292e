"""Free-space critic: body-frame labels, path costs, draw selection, checkpoint errors."""
import numpy as np
import pytest
import torch

from algorithms.planning.checkpoint import CheckpointError
from algorithms.planning.freespace import (FreeSpaceConfig, FreeSpaceCritic, FreeSpaceNet, body_frame_labels,
                                           load_freespace, path_costs, path_points, save_freespace, sight_costs)

CFG = FreeSpaceConfig()


def _world_wall():
    """20 x 20 m grid at 0.1 m, origin (-10, -10); a wall occupying world x in [2, 2.5], y in [-1, 1]."""
    g = np.zeros((200, 200), dtype=bool)
    xs = -10 + np.arange(200) * 0.1
    cols = (xs >= 2.0) & (xs <= 2.5)
    rows = (xs >= -1.0) & (xs <= 1.0)
    g[np.ix_(rows, cols)] = True
    return g, (-10.0, -10.0)


def test_labels_in_body_frame_follow_the_pose():
    g, origin = _world_wall()
    centres = CFG.cell_centres()
    # facing +x from the origin: the wall is 2-2.5 m ahead, |y| <= 1
    lab = body_frame_labels(g, origin, 0.1, np.array([0.0, 0.0, 0.0]), CFG)
    assert lab.shape == CFG.shape
    ahead = (np.abs(centres[..., 0] - 2.25) < 0.15) & (np.abs(centres[..., 1]) < 0.8)
    assert lab[ahead].all()
    assert not lab[(centres[..., 0] < 1.5) & (centres[..., 0] > 0.0)].any()
    # turned left by 90 degrees the wall is on the right (y < 0), 2-2.5 m away
    lab = body_frame_labels(g, origin, 0.1, np.array([0.0, 0.0, np.pi / 2]), CFG)
    right = (np.abs(centres[..., 1] + 2.25) < 0.15) & (np.abs(centres[..., 0]) < 0.8)
    assert lab[right].all()
    assert not lab[(np.abs(centres[..., 1]) < 1.5) & (centres[..., 0] > 0.0)].any()


def test_outside_the_world_grid_is_occupied():
    g = np.zeros((10, 10), dtype=bool)  # 1 m x 1 m world
    lab = body_frame_labels(g, (0.0, 0.0), 0.1, np.array([0.5, 0.5, 0.0]), CFG)
    centres = CFG.cell_centres()
    assert lab[centres[..., 0] > 1.0].all()


def test_path_points_are_dense_and_keep_the_ends():
    pts = path_points(np.array([[[1.0, 0.0], [1.0, 1.0]]]), spacing_m=0.1)[0]
    assert np.allclose(pts[0], [0, 0]) and np.allclose(pts[-1], [1, 1])
    assert np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1)) <= 0.1 + 1e-9


def test_path_cost_is_the_highest_occupancy_on_the_path_and_critic_keeps_clear_draws():
    occ = np.zeros(CFG.shape, dtype=np.float32)
    centres = CFG.cell_centres()
    occ[(np.abs(centres[..., 0] - 2.0) < 0.3) & (np.abs(centres[..., 1]) < 0.5)] = 0.9  # block straight ahead
    through = np.stack([np.linspace(0.5, 4.0, 8), np.zeros(8)], axis=1)
    around = np.stack([np.linspace(0.5, 4.0, 8), np.concatenate([np.linspace(0.4, 1.5, 4), np.full(4, 1.5)])], axis=1)
    draws = np.stack([through, around, around + [0, 0.1]])
    cost = path_costs(occ, draws, CFG)
    assert cost[0] == pytest.approx(0.9) and cost[1] < 0.5 and cost[2] < 0.5
    critic = FreeSpaceCritic(FreeSpaceNet(CFG))
    assert critic.select(occ, draws).tolist() == [1, 2]
    occ[:] = 0.95  # nothing clear: fall back to the least bad draws, never to none
    assert len(critic.select(occ, draws)) >= 1


def test_net_shapes_and_checkpoint_round_trip(tmp_path):
    net = FreeSpaceNet(CFG).eval()
    img = torch.zeros((2, CFG.image_height, CFG.image_width, 3), dtype=torch.uint8)
    prob = net.predict(img)
    assert prob.shape == (2, *CFG.shape) and np.all((prob >= 0) & (prob <= 1))
    with pytest.raises(ValueError, match="images must be"):
        net(torch.zeros((1, 10, 10, 3), dtype=torch.uint8))
    save_freespace(tmp_path / "fs.pt", net, meta={"note": "test"}, half=True)
    back, meta = load_freespace(tmp_path / "fs.pt")
    assert meta["note"] == "test"
    assert np.allclose(back.predict(img), prob, atol=2e-2)


def test_missing_and_corrupt_checkpoints_get_clear_errors(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_freespace(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_freespace(bad)
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not an oavat-freespace"):
        load_freespace(tmp_path / "other.pt")


def test_refine_moves_a_path_off_a_predicted_obstacle_and_leaves_a_clear_one():
    from algorithms.planning.freespace import RefineConfig
    occ = np.zeros(CFG.shape, dtype=np.float32)
    centres = CFG.cell_centres()
    occ[(np.abs(centres[..., 0] - 2.0) < 0.5) & (centres[..., 1] > -0.1) & (centres[..., 1] < 1.0)] = 1.0
    grazing = np.stack([np.linspace(0.5, 4.0, 8), np.full(8, -0.15)], axis=1)   # clips the block's edge
    critic = FreeSpaceCritic(FreeSpaceNet(CFG))
    out = critic.refine(occ, grazing)
    assert out.shape == grazing.shape
    assert path_costs(occ, out[None], CFG)[0] < path_costs(occ, grazing[None], CFG)[0]
    assert np.abs(out - grazing).max() < 0.6                                  # nudged, not replanned
    clear = np.stack([np.linspace(0.5, 4.0, 8), np.full(8, -2.0)], axis=1)
    assert np.allclose(critic.refine(occ, clear), clear, atol=1e-3)
    off = FreeSpaceCritic(FreeSpaceNet(CFG), refine=RefineConfig(iterations=0))
    assert np.array_equal(off.refine(occ, grazing), grazing)
    with pytest.raises(ValueError):
        RefineConfig(iterations=-1)


def test_line_clear_sees_a_block_between_the_drone_and_the_goal():
    occ = np.zeros(CFG.shape, dtype=np.float32)
    centres = CFG.cell_centres()
    occ[(np.abs(centres[..., 0] - 2.0) < 0.3) & (np.abs(centres[..., 1]) < 0.5)] = 0.9  # block straight ahead
    critic = FreeSpaceCritic(FreeSpaceNet(CFG))
    assert not critic.line_clear(occ, np.array([3.0, 0.0]))        # through the block
    assert critic.line_clear(occ, np.array([1.5, 0.0]))            # stops short of it
    assert critic.line_clear(occ, np.array([3.0, 2.5]))            # beside it
    assert critic.line_clear(occ, np.array([30.0, 20.0]))          # far goal: shrunk into the grid
    with pytest.raises(ValueError, match="finite"):
        critic.line_clear(occ, np.array([np.nan, 0.0]))


def test_sight_selection_keeps_the_clear_draws_whose_end_sees_the_target():
    """A wall 2 m ahead (y in [-1, 1]) hides a target at (3, 0): of three clear draws, the one
    ending at (1.5, 0) looks at the wall, the ones ending beside it (y = +-1.8) see past its ends."""
    occ = np.zeros(CFG.shape, dtype=np.float32)
    centres = CFG.cell_centres()
    occ[(np.abs(centres[..., 0] - 2.0) < 0.2) & (np.abs(centres[..., 1]) < 1.0)] = 0.9
    target = np.array([3.0, 0.0])
    short = np.stack([np.linspace(0.2, 1.5, 8), np.zeros(8)], axis=1)
    left = np.stack([np.linspace(0.2, 1.5, 8), np.linspace(0.2, 1.8, 8)], axis=1)
    right = left * [1.0, -1.0]
    draws = np.stack([short, left, right])
    cost = sight_costs(occ, draws[:, -1], target, CFG)
    assert cost[0] == pytest.approx(0.9) and cost[1] < 0.5 and cost[2] < 0.5
    # the target's own footprint does not block its sight line
    occ_on_target = occ.copy()
    occ_on_target[np.linalg.norm(centres - target, axis=-1) < 0.3] = 1.0
    assert sight_costs(occ_on_target, draws[1:2, -1], target, CFG)[0] < 0.5
    critic = FreeSpaceCritic(FreeSpaceNet(CFG))
    assert critic.select(occ, draws).tolist() == [0, 1, 2]            # no target: every clear draw
    assert critic.select(occ, draws, target).tolist() == [1, 2]       # the two that see it
    # none sees it (a wall across the whole grid): the clear draws, never none
    occ[np.abs(centres[..., 0] - 2.0) < 0.2] = 0.9
    assert critic.select(occ, draws, target).tolist() == [0, 1, 2]
    # an end point on the target needs no sight line
    assert sight_costs(occ, target[None], target, CFG)[0] == 0.0
