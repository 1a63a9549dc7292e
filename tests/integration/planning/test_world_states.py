"""Hidden-target plan states from the tracking world in random arenas: the rule, the files, the replay tools."""
import json

import numpy as np
import pytest

from bench.planner import replay, world_states
from bench.planner.expert import segments_free
from sim.occupancy import OccupancyGrid


def test_hidden_in_front_needs_a_box_inside_the_image_and_few_visible_pixels():
    info = {"amodal_box": np.array([80.0, 60.0, 20.0, 60.0]), "unoccluded_pixels": 500, "visible_fraction": 0.2}
    assert world_states.is_hidden_in_front(info, 160, 120, 0.35)
    assert not world_states.is_hidden_in_front({**info, "visible_fraction": 0.5}, 160, 120, 0.35)
    assert not world_states.is_hidden_in_front({**info, "amodal_box": np.array([170.0, 60, 20, 60])}, 160, 120, 0.35)
    assert not world_states.is_hidden_in_front({**info, "amodal_box": None}, 160, 120, 0.35)
    assert not world_states.is_hidden_in_front({**info, "unoccluded_pixels": 0}, 160, 120, 0.35)


def test_collected_states_are_hidden_behind_obstacles_and_feed_the_replay_tools(tmp_path):
    cfg = world_states.StatesConfig(arenas=3, seed=0, steps=200, stride=3)
    res = world_states.collect(str(tmp_path), cfg, jobs=1, progress=lambda s: None)
    files = sorted(tmp_path.glob("*/states-arena_*.npz"))
    assert res["new_states"] > 0 and files
    assert all(f.parent.name == world_states.split_of_arena(int(f.stem.split("_")[1])) for f in files)
    for f in files:
        with np.load(f) as z:
            d = {k: z[k] for k in z.files}
        n = len(d["box"])
        assert d["image"].shape == (n, 120, 160, 3) and d["future"].shape == (n, len(replay.FUTURE_STEPS), 2)
        np.testing.assert_array_equal(d["box"], d["truebox"])
        assert np.all((d["box"][:, 0] >= 0) & (d["box"][:, 0] <= 1) & (d["box"][:, 3] > 0))
        grid = OccupancyGrid(d["grid"], float(d["resolution"]), tuple(d["origin"]))
        # the line of sight from the drone to the target (future[:, 0] is the target then) is blocked
        for pose, fut in zip(d["pose"], d["future"]):
            assert not segments_free(grid.occupied, grid, pose[:2], fut[0])[0]
    # a resumed run builds nothing; another config is refused
    assert world_states.collect(str(tmp_path), cfg, progress=lambda s: None)["new_states"] == 0
    with pytest.raises(ValueError, match="another config"):
        world_states.collect(str(tmp_path), world_states.StatesConfig(arenas=3, stride=4), progress=lambda s: None)
    labels = replay.label(files, progress=lambda s: None)
    assert labels["traj"].shape[1:] == (8, 2) and len(labels["image"]) == len(labels["box"]) <= res["new_states"]


def test_cli_reports_a_bad_config(tmp_path, capsys):
    assert world_states.main(["collect", "--out", str(tmp_path), "--arenas", "0"]) == 2
    assert "arenas" in capsys.readouterr().err
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other"}))
    assert world_states.main(["collect", "--out", str(tmp_path), "--arenas", "1"]) == 2
