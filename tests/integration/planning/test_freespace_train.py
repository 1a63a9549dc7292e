"""The free-space critic's trainer on a small collected data set, and planning with a critic."""
import numpy as np

from algorithms.planning.freespace import FreeSpaceConfig, load_freespace
from algorithms.planning.planner import DiffusionPlanner
from bench.planner import freespace_train
from bench.planner.dataset import load_arrays
from algorithms.planning.model import PlannerModelConfig
from bench.planner.train import TrainConfig, train

TINY = PlannerModelConfig(down_dims=(32, 64), image_channels=(8, 16, 16, 16), step_embed_dim=32, image_embed_dim=64,
                          box_embed_dim=32, num_inference_steps=4)


def test_labels_mark_the_occluder_and_training_improves(small_dataset, tmp_path):
    root, _ = small_dataset
    arr = load_arrays(root, "train", freespace_train.FIELDS)
    labels = freespace_train.make_labels(arr, 0.1, 0.15, FreeSpaceConfig())
    # every sample has an obstacle hiding the target in front of the tracker, and free space at the drone
    centres = FreeSpaceConfig().cell_centres()
    ahead = (centres[..., 0] > 0.3) & (centres[..., 0] < 5.5) & (np.abs(centres[..., 1]) < 3.0)
    assert all(lab[ahead].any() for lab in labels)
    at_drone = (np.abs(centres[..., 0]) < 0.1) & (np.abs(centres[..., 1]) < 0.1)
    assert not labels[:, at_drone].any()

    hist = freespace_train.train(str(root), str(tmp_path), epochs=4, batch_size=8, lr=3e-3, progress=lambda s: None)
    assert hist["val_bce"][-1] < hist["val_bce"][0]
    net, meta = load_freespace(tmp_path / "best.pt")
    assert meta["val_bce"] == min(hist["val_bce"])

    # a planner with the critic returns valid paths (the medoid of the kept draws)
    tr = train(TrainConfig(data=str(root), out=str(tmp_path / "pl"), model=TINY, epochs=1, batch_size=8,
                           train_limit=8, val_limit=2, threads=1), progress=lambda s: None)
    assert tr["step"]
    planner = DiffusionPlanner.load(tmp_path / "pl" / "best.pt", samples=4, critic=tmp_path / "best.pt")
    box = load_arrays(root, "train", ("box", "index"))["box"][0]
    path = planner.plan(arr["image"][0], box, seed=1)
    assert path.waypoints.shape == (TINY.horizon, 2) and np.all(np.isfinite(path.waypoints))
