"""Critic frames from the tracking world in random arenas: the arenas, the collector, the trainer."""
import json

import numpy as np
import pytest

from algorithms.planning.freespace import FreeSpaceConfig, load_freespace
from bench.planner import freespace_train, world_frames
from sim import TrackingWorld, WorldConfig
from sim.layouts import EDGE_M, GAP_M, random_map
from sim.maps import MAP_NAMES


def test_random_arenas_are_seeded_and_keep_corridors_between_obstacles():
    a, b = random_map(np.random.default_rng(3)), random_map(np.random.default_rng(3))
    assert a == b and a != random_map(np.random.default_rng(4))
    for seed in range(20):
        spec = random_map(np.random.default_rng(seed))
        assert spec.name not in MAP_NAMES and 0 <= spec.n_distractors <= 4
        obs = spec.obstacles
        for o in obs:
            assert spec.x_min + EDGE_M <= o.cx - o.hx and o.cx + o.hx <= spec.x_max - EDGE_M
            assert spec.y_min + EDGE_M <= o.cy - o.hy and o.cy + o.hy <= spec.y_max - EDGE_M
        for i, o in enumerate(obs):
            for p in obs[i + 1:]:
                assert abs(o.cx - p.cx) > o.hx + p.hx + GAP_M or abs(o.cy - p.cy) > o.hy + p.hy + GAP_M


def test_the_world_runs_in_a_random_arena():
    spec = random_map(np.random.default_rng(1), name="random-1")
    with TrackingWorld(WorldConfig(seed=1, max_steps=5), spec=spec) as world:
        obs, info = world.reset(1)
        assert world.spec is spec and obs.rgb.shape == (120, 160, 3)
        world.step(np.zeros(4))


def test_collected_frames_split_by_arena_and_label_the_body_frame(tmp_path):
    cfg = world_frames.FramesConfig(arenas=2, seed=0, steps=20, stride=5)
    world_frames.collect(str(tmp_path), cfg, jobs=1, progress=lambda s: None)
    val_img, val_lab = world_frames.load_frames(str(tmp_path), "val")     # arena 0
    tr_img, tr_lab = world_frames.load_frames(str(tmp_path), "train")     # arena 1
    grid = FreeSpaceConfig()
    assert val_img.dtype == np.uint8 and val_img.shape[1:] == (120, 160, 3)
    assert val_lab.dtype == bool and val_lab.shape[1:] == grid.shape
    assert len(val_img) == len(val_lab) == 4 and len(tr_img) == 4
    centres = grid.cell_centres()
    at_drone = (np.abs(centres[..., 0]) < 0.1) & (np.abs(centres[..., 1]) < 0.1)
    assert not np.concatenate([val_lab, tr_lab])[:, at_drone].any()   # the drone flies in free space
    # the arena's own occupancy, re-read through the same pose, gives the stored labels
    with np.load(tmp_path / "arena_00001.npz") as z:
        pose = z["pose"][0]
    rng = np.random.default_rng([0, 1])
    spec = random_map(rng, name="random-1")
    with TrackingWorld(WorldConfig(seed=1, max_steps=5), spec=spec) as world:
        g = world.occupancy_grid().inflate(cfg.drone_radius_m)
    from algorithms.planning.freespace import body_frame_labels
    assert np.array_equal(body_frame_labels(g.occupied, g.origin, g.resolution, pose, grid), tr_lab[0])
    # resumable: a second call renders nothing new
    assert world_frames.collect(str(tmp_path), cfg, progress=lambda s: None)["new_frames"] == 0


def test_bad_frame_folders_get_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        world_frames.load_frames(str(tmp_path))
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other", "version": 1}))
    with pytest.raises(ValueError, match="format"):
        world_frames.load_frames(str(tmp_path))
    (tmp_path / "manifest.json").write_text(json.dumps({"format": world_frames.FORMAT, "version": world_frames.VERSION}))
    with pytest.raises(ValueError, match="no arena"):
        world_frames.load_frames(str(tmp_path), "val")


def test_occupancy_scores():
    lab = np.zeros((2, *FreeSpaceConfig().shape), dtype=bool)
    lab[:, 10:14, 13:17] = True          # 2.0-2.8 m ahead, straight on
    perfect = world_frames.occupancy_scores(lab.astype(float), lab)
    assert perfect["all_iou"] == perfect["fov_iou"] == perfect["fov_recall"] == 1.0
    blind = world_frames.occupancy_scores(np.zeros(lab.shape), lab)
    assert blind["fov_recall"] == blind["fov_iou"] == 0.0
    half = lab.copy()
    half[:, 10:12] = False
    s = world_frames.occupancy_scores(half.astype(float), lab)
    assert s["fov_recall"] == pytest.approx(0.5) and s["fov_precision"] == 1.0


def test_the_critic_trains_on_world_frames_too(small_dataset, tmp_path):
    root, _ = small_dataset
    frames = tmp_path / "frames"
    world_frames.collect(str(frames), world_frames.FramesConfig(arenas=2, steps=20, stride=5), progress=lambda s: None)
    hist = freespace_train.train(str(root), str(tmp_path / "fs"), epochs=2, batch_size=8, lr=3e-3,
                                 progress=lambda s: None, frames=str(frames))
    assert len(hist["frames_val_bce"]) == 2 and all(np.isfinite(hist["frames_val_bce"]))
    _, meta = load_freespace(tmp_path / "fs" / "best.pt")
    assert meta["frames"] == str(frames)
    best = min(range(2), key=lambda e: hist["val_bce"][e] + hist["frames_val_bce"][e])
    assert meta["epoch"] == best + 1


def test_a_folder_collected_with_another_config_is_refused(tmp_path):
    world_frames.collect(str(tmp_path), world_frames.FramesConfig(arenas=1, steps=5), progress=lambda s: None)
    with pytest.raises(ValueError, match="another config"):
        world_frames.collect(str(tmp_path), world_frames.FramesConfig(arenas=1, steps=6), progress=lambda s: None)


def test_the_example_plot_is_written(tmp_path):
    lab = np.zeros(FreeSpaceConfig().shape, dtype=bool)
    lab[5:9, 10:20] = True
    img = np.zeros((120, 160, 3), np.uint8)
    out = world_frames.plot_examples(tmp_path / "p" / "critic-maps.png", [("a", img, lab * 0.8, lab), ("b", img, lab * 0.1, lab)])
    assert out.is_file() and out.stat().st_size > 1000
