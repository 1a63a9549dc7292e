"""Re-planning a collected data set's expert paths (bench.planner.relabel) on real collected samples."""
import json

import numpy as np
import pytest

from algorithms.planning.geometry import body_to_world
from bench.planner.dataset import DatasetError, load_arrays, read_manifest
from bench.planner.expert import ExpertConfig
from bench.planner.relabel import main as relabel_main, relabel
from sim.occupancy import OccupancyGrid

FIELDS = ("traj", "image", "grid", "grid_origin", "tracker_pose", "expert_length", "index")


def test_relabelling_with_the_collectors_expert_reproduces_its_paths(small_dataset, tmp_path):
    root, manifest = small_dataset
    new = relabel(root, tmp_path / "same", ExpertConfig(**manifest["config"]["expert"]), workers=1,
                  progress=lambda s: None)
    a, b = load_arrays(root, None, FIELDS), load_arrays(tmp_path / "same", None, FIELDS)
    assert new["samples"] == manifest["samples"] and new["stats_this_run"]["dropped_expert"] == 0
    for name in FIELDS:  # the stored pose is float32, the collector planned from float64: ~1e-7 m apart
        np.testing.assert_allclose(a[name], b[name], rtol=0, atol=1e-5)


def test_relabelling_with_the_comfort_term_keeps_the_scenes_and_moves_paths_off_obstacles(small_dataset, tmp_path):
    root, manifest = small_dataset
    assert relabel_main(["--data", str(root), "--out", str(tmp_path / "comfy"), "--comfort-weight", "4",
                         "--comfort-m", "1.0", "--workers", "1"]) == 0
    man = read_manifest(tmp_path / "comfy")
    assert man["config"]["expert"]["comfort_weight"] == 4.0 and man["config"]["expert"]["comfort_m"] == 1.0
    assert json.loads((tmp_path / "comfy" / "manifest.json").read_text())["stats_this_run"]["relabelled_from"] == str(root)
    a, b = load_arrays(root, None, FIELDS), load_arrays(tmp_path / "comfy", None, FIELDS)
    keep = np.isin(a["index"], b["index"])
    np.testing.assert_array_equal(a["image"][keep], b["image"])  # same scenes
    assert not np.allclose(a["traj"][keep], b["traj"])  # other paths
    res = float(man["grid"]["resolution"])
    old, new = [], []
    for k in range(len(b["index"])):
        raw = OccupancyGrid(b["grid"][k], res, tuple(float(v) for v in b["grid_origin"][k]))
        old.append(_least_clearance(raw, b["tracker_pose"][k], a["traj"][keep][k]))
        new.append(_least_clearance(raw, b["tracker_pose"][k], b["traj"][k]))
    assert np.mean(new) > np.mean(old) + 0.05  # metres, on average over the samples


def _least_clearance(raw: OccupancyGrid, pose: np.ndarray, traj: np.ndarray) -> float:
    """Least distance (m) to an obstacle along a body-frame path (start at the origin)."""
    world = body_to_world(np.vstack([np.zeros((1, 2)), traj.astype(float)]), pose.astype(float))
    ts = np.linspace(0.0, 1.0, 20)[:, None]
    pts = np.concatenate([p + ts * (q - p) for p, q in zip(world[:-1], world[1:])])
    dist = raw.distance_m()
    cells = [raw.world_to_cell(x, y) for x, y in pts]
    return float(min(dist[r, c] if raw.in_bounds(r, c) else 0.0 for r, c in cells))


def test_relabel_refuses_to_overwrite_its_source_and_names_a_missing_shard(small_dataset, tmp_path):
    root, manifest = small_dataset
    with pytest.raises(ValueError, match="must differ"):
        relabel(root, root, ExpertConfig(), workers=1, progress=lambda s: None)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "manifest.json").write_text((root / "manifest.json").read_text())
    with pytest.raises(DatasetError, match="shard_00000.npz missing"):
        relabel(broken, tmp_path / "out", ExpertConfig(), workers=1, progress=lambda s: None)
    assert relabel_main(["--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")]) == 2
