"""Collector rules on real renders: occluded targets, A* paths clear of obstacles, format, seeding."""
import io
import math

import numpy as np
import pytest

from algorithms.planning.camera import PinholeCamera
from algorithms.planning.geometry import body_to_world, world_to_body
from bench.planner.collect import (CollectConfig, FIELDS, collect, is_long_wall, is_near, is_textured, make_sample,
                                   structure_of)
from bench.planner.dataset import load_arrays, read_manifest, split_of
from bench.planner.expert import segments_free
from bench.planner.scene import Layout, SceneConfig, layout_from_arrays, render_layout
from sim.maps import MapSpec, Obstacle
from sim.occupancy import OccupancyGrid
from sim.people import Appearance

APP = Appearance((0.8, 0.1, 0.1), (0.1, 0.1, 0.3), (0.9, 0.7, 0.6), (0.1, 0.1, 0.1))


def _layout(obstacles):
    spec = MapSpec("t", "t", -5, 5, -5, 5, tuple(obstacles), 0, wall_height=3.0, resolution=0.1)
    return Layout(spec, "single", (-3.0, 0.0, 0.0), (1.5, 0.0, 0.0), APP, 0.0)


def test_visible_fraction_measures_occlusion():
    rng = np.random.default_rng(0)
    cfg = SceneConfig()
    open_room = render_layout(_layout([]), cfg, False, rng)
    walled = render_layout(_layout([Obstacle(0.0, 0.0, 0.2, 1.5, 2.5, "wall")]), cfg, False, rng)
    half = render_layout(_layout([Obstacle(0.0, -1.0, 0.2, 1.0, 2.5, "wall")]), cfg, False, rng)
    assert open_room.silhouette_px > 200 and open_room.visible_fraction > 0.95
    assert walled.silhouette_px == open_room.silhouette_px and walled.visible_fraction < 0.02
    assert 0.2 < half.visible_fraction < 0.8  # the wall ends at the person's axis


def test_collected_samples_follow_the_rules(small_dataset):
    root, manifest = small_dataset
    a = load_arrays(root, None, list(FIELDS))
    n = len(a["index"])
    assert n == 42 and sorted(a["index"]) == list(range(42))
    assert a["image"].shape == (n, 120, 160, 3) and a["image"].dtype == np.uint8
    assert a["traj"].shape == (n, 8, 2) and a["box"].shape == (n, 4)
    assert set(a["structure"]) == {0, 1, 2}
    assert a["textured"].sum() == sum(is_textured(i) for i in range(42))
    assert np.all(a["visible_fraction"] <= 0.35)
    # about half the trackers stand at a follower's distance from the target (1.8-3.2 m), the rest anywhere
    cfg = CollectConfig(samples=42, seed=5, near_fraction=0.5)
    assert a["near"].tolist() == [is_near(int(i), cfg) for i in a["index"]] and 10 <= a["near"].sum() <= 32
    dist = np.linalg.norm(a["tracker_pose"][:, :2] - a["target_xy"], axis=1)
    assert np.all((dist[a["near"]] >= 1.8 - 1e-4) & (dist[a["near"]] <= 3.2 + 1e-4))
    for i in range(n):
        raw = OccupancyGrid(a["grid"][i], manifest["grid"]["resolution"], tuple(map(float, a["grid_origin"][i])))
        pose = a["tracker_pose"][i].astype(np.float64)
        target = a["target_xy"][i].astype(np.float64)
        # the target is really hidden: the ray to its axis crosses an obstacle on the grid
        assert not segments_free(raw.occupied, raw, pose[None, :2], target)[0], i
        # the expert trajectory avoids obstacles (drone radius) and ends seeing the target at ~2.5 m
        world = body_to_world(np.vstack([np.zeros((1, 2)), a["traj"][i]]), pose)
        infl = raw.inflate(0.15)
        assert segments_free(infl.occupied, infl, world[:-1], world[1:]).all(), i
        assert segments_free(raw.occupied, raw, world[-1:], target)[0], i
        assert 2.0 - 1e-3 <= np.linalg.norm(world[-1] - target) <= 3.0 + 1e-3
        # the box is where the target is: its centre column points at the target's bearing
        b = world_to_body(target[None], pose)[0]
        bearing = math.atan2(b[1], b[0])
        cx_expected = 0.5 - math.tan(bearing) * PinholeCamera().focal_px / 160.0
        assert abs(a["box"][i, 0] - cx_expected) < 0.05, i


def test_stored_layout_re_renders_the_same_view(small_dataset):
    root, manifest = small_dataset
    a = load_arrays(root, None, list(FIELDS))
    checked = 0
    for i in np.flatnonzero(~a["textured"])[:6]:
        layout = layout_from_arrays(a["room"][i], a["obstacles"][i], a["person"][i], a["tracker_pose"][i],
                                    a["target_xy"][i], manifest["structures"][int(a["structure"][i])], 0.1)
        obs = render_layout(layout, SceneConfig(), False, np.random.default_rng(0))
        assert np.abs(obs.rgb.astype(int) - a["image"][i]).mean() < 1.0
        assert abs(obs.visible_fraction - a["visible_fraction"][i]) < 0.03
        # from the expert's end point, facing the target, it is in view
        end = body_to_world(a["traj"][i][-1:], a["tracker_pose"][i].astype(np.float64))[0]
        yaw = math.atan2(a["target_xy"][i][1] - end[1], a["target_xy"][i][0] - end[0])
        seen = render_layout(layout, SceneConfig(), False, np.random.default_rng(0), pose=(end[0], end[1], yaw))
        checked += seen.visible_fraction >= 0.5
    assert checked >= 5


def test_seeded_and_worker_independent(small_dataset, tmp_path):
    root, _ = small_dataset
    a = load_arrays(root, None, ["image", "traj", "box"])
    again = make_sample(7, CollectConfig(samples=42, seed=5, near_fraction=0.5))
    np.testing.assert_array_equal(again["image"], a["image"][7])
    np.testing.assert_array_equal(again["traj"], a["traj"][7])
    other = make_sample(7, CollectConfig(samples=42, seed=6, near_fraction=0.5))
    assert not np.array_equal(other["image"], a["image"][7])
    # two worker processes write the same bytes as one
    collect(CollectConfig(samples=6, workers=2, shard_size=3, seed=5, near_fraction=0.5), tmp_path, progress=lambda s: None)
    b = load_arrays(tmp_path, None, ["image", "traj"])
    np.testing.assert_array_equal(b["image"], a["image"][:6])
    assert read_manifest(tmp_path)["samples"] == 6


def test_splits_are_disjoint():
    for rule in ("rotating20", "mod20"):
        s = split_of(np.arange(100), rule)
        assert (s == "val").sum() == 5 and (s == "test").sum() == 5 and (s == "train").sum() == 90


def test_every_split_holds_the_collectors_mix_of_looks_and_structures():
    """The default rule's held-out splits have the data set's 60 % randomized looks and its three
    structures; the legacy rule (the shipped checkpoints' data set) gives them default looks only."""
    index = np.arange(20000)
    textured = np.array([is_textured(int(i)) for i in index])
    structure = np.array([structure_of(int(i)) for i in index])
    s = split_of(index)
    for split in ("val", "test", "train"):
        assert textured[s == split].mean() == pytest.approx(0.6, abs=0.01)
        for name in ("single", "double", "corridor"):
            assert (structure[s == split] == name).mean() == pytest.approx(1 / 3, abs=0.01)
    legacy = split_of(index, "mod20")
    assert not textured[legacy == "val"].any() and not textured[legacy == "test"].any()
    with pytest.raises(ValueError, match="split rule"):
        split_of(index, "random")


def test_the_manifest_records_the_split_rule_and_a_legacy_one_reads_as_mod20(tmp_path):
    import json
    from bench.planner.dataset import DatasetError, split_rule_of
    collect(CollectConfig(samples=3, workers=1, seed=5, split_rule="mod20"), tmp_path, progress=lambda s: None)
    man = read_manifest(tmp_path)
    assert split_rule_of(man) == "mod20"
    del man["config"]["split_rule"]                     # a manifest written before the rule was recorded
    assert split_rule_of(man) == "mod20"
    (tmp_path / "manifest.json").write_text(json.dumps(man))
    (tmp_path / "collect-config.json").unlink()
    collect(CollectConfig(samples=3, workers=1, seed=5, split_rule="mod20"), tmp_path, progress=lambda s: None)
    with pytest.raises(ValueError, match="split_rule"):  # resuming it under the new default is refused
        collect(CollectConfig(samples=3, workers=1, seed=5), tmp_path, progress=lambda s: None)
    # a truncated shard or one without a field is named, not a zipfile / KeyError traceback
    shard = tmp_path / read_manifest(tmp_path)["shards"][0]["file"]
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="shard_00000.npz is unreadable"):
        load_arrays(tmp_path, "train")
    with np.load(io.BytesIO(data)) as z:
        np.savez(shard, **{k: z[k] for k in z.files if k != "image"})
    with pytest.raises(DatasetError, match=r"lacks the fields \['image'\]"):
        load_arrays(tmp_path, "train")


def test_far_samples_do_not_depend_on_the_near_fraction():
    """The near rule has an RNG of its own: a far sample is the same with or without near samples."""
    cfg = CollectConfig(samples=42, seed=5, near_fraction=0.5)
    far = next(i for i in range(42) if not is_near(i, cfg))
    a = make_sample(far, cfg)
    b = make_sample(far, CollectConfig(samples=42, seed=5, near_fraction=0.0))
    np.testing.assert_array_equal(a["image"], b["image"])
    np.testing.assert_array_equal(a["traj"], b["traj"])
    assert not any(is_near(i, CollectConfig(near_fraction=0.0)) for i in range(50))


def test_long_wall_samples_are_built_of_long_thin_walls():
    """Single and double samples drawn as long walls have the occlusion maps' thin 2.5-9 m walls,
    still hide the target, and the other samples are those of fraction 0."""
    cfg = CollectConfig(samples=42, seed=5, long_wall_fraction=1.0)
    assert not any(is_long_wall(i, cfg) for i in range(42) if structure_of(i) == "corridor")
    for index in (0, 1):  # single, double
        assert is_long_wall(index, cfg)
        row = make_sample(index, cfg)
        walls = row["obstacles"][~np.isnan(row["obstacles"][:, 0])]
        walls = walls[walls[:, 5] == 0]  # the occluders (kind 0), not the clutter
        assert len(walls) == index + 1 and bool(row["long_wall"])
        thin, long_ = np.minimum(walls[:, 2], walls[:, 3]), np.maximum(walls[:, 2], walls[:, 3])
        assert np.all(thin <= 0.2 + 1e-6) and np.all(long_ >= 1.25 - 1e-6), walls
        assert row["visible_fraction"] <= 0.35
    half = CollectConfig(samples=42, seed=5, long_wall_fraction=0.5)
    short = next(i for i in range(42) if structure_of(i) == "single" and not is_long_wall(i, half))
    a, b = make_sample(short, half), make_sample(short, CollectConfig(samples=42, seed=5))
    np.testing.assert_array_equal(a["image"], b["image"])
    assert not bool(a["long_wall"])


def test_a_folder_collected_with_another_config_is_refused(tmp_path, capsys):
    from bench.planner.collect import main

    assert main(["--out", str(tmp_path), "--samples", "2", "--workers", "1", "--shard-size", "1"]) == 0
    capsys.readouterr()
    # resuming with another seed or horizon would keep shards the new manifest misdescribes
    assert main(["--out", str(tmp_path), "--samples", "2", "--workers", "1", "--seed", "7", "--horizon", "4"]) == 2
    err = capsys.readouterr().err
    assert "another configuration" in err and "horizon" in err and "seed" in err
    assert read_manifest(tmp_path)["horizon"] == 8
    # more samples with the same options: the first two shards are kept, one more is built
    assert main(["--out", str(tmp_path), "--samples", "3", "--workers", "1", "--shard-size", "1"]) == 0
    assert "1 to build" in capsys.readouterr().out
    assert read_manifest(tmp_path)["samples"] == 3
