"""Closed-loop plan states re-planned offline (`oavat planner replay`): recording and scoring."""
import json

import numpy as np
import pytest

from bench.planner import replay
from sim.occupancy import OccupancyGrid


def _wall_state(path):
    """One state: drone at the origin facing +x, a wall 2 m ahead (y in [-1, 1]), the target 1 m
    behind it at (3, 0) walking left (+y) 1 m per second; 10 x 10 m room at 0.1 m."""
    g = np.zeros((100, 100), dtype=bool)
    xs = -5 + np.arange(100) * 0.1
    g[np.ix_((xs >= -1.0) & (xs <= 1.0), (xs >= 1.9) & (xs <= 2.1))] = True
    future = np.array([[[3.0, 0.0], [3.0, 1.0], [3.0, 2.0], [3.0, 3.0]]])
    rng = np.random.default_rng(0)
    np.savez_compressed(path, image=rng.integers(0, 255, (1, 120, 160, 3), dtype=np.uint8),
                        box=np.array([[0.5, 0.62, 0.16, 0.4]]), truebox=np.array([[0.5, 0.62, 0.16, 0.4]]),
                        pose=np.zeros((1, 3)), future=future, seed=np.array([0]), success=np.array([False]),
                        grid=g, origin=np.array([-5.0, -5.0]), resolution=np.float64(0.1))
    return OccupancyGrid(g, 0.1, (-5.0, -5.0))


def test_score_measures_sight_lines_collisions_and_length(tmp_path, capsys):
    _wall_state(tmp_path / "s.npz")
    res = replay.score([tmp_path / "s.npz"], ["stay", "straight", "full", "nobox"])
    assert res["states"] == 1 and res["future_s"] == [0.0, 1.0, 2.0, 3.0]
    # staying put: the wall hides the target until it walks out beyond the wall's end (y > 1)
    assert res["stay"]["los_at_end"] == [0.0, 0.0, 1.0, 1.0]
    assert res["stay"]["collision_rate"] == 0.0 and res["stay"]["length_m"] == 0.0
    # the straight line to 2.5 m short of a target ~2.5 m away barely moves and sees nothing behind the wall
    assert res["straight"]["los_at_end"][0] == 0.0
    for name in ("full", "nobox"):
        assert 0.0 <= res[name]["collision_rate"] <= 1.0 and res[name]["length_m"] > 0.0
    assert res["expert"]["reachable"] == 1.0 and res["expert"]["length_m"] > 0.5
    assert replay.main(["score", str(tmp_path), "--variants", "stay", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["stay"]["los_at_end"] == [0.0, 0.0, 1.0, 1.0]


def test_unknown_variant_and_no_states_are_clear_errors(tmp_path, capsys):
    _wall_state(tmp_path / "s.npz")
    with pytest.raises(ValueError, match="unknown variants"):
        replay.score([tmp_path / "s.npz"], ["nope"])
    assert replay.main(["score", str(tmp_path / "missing")]) == 2
    assert "not found" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert replay.main(["score", str(tmp_path / "empty")]) == 2
    assert "no .npz" in capsys.readouterr().err


def test_record_keeps_the_planner_calls_of_a_real_episode(tmp_path):
    """A real lock-step episode on the occlusion map: every stored state is one the planner was
    asked to plan on, with the drone's pose and the target's future positions."""
    states = replay.record_map("oavat", "occlusion_single", 1, 2000, max_steps=500, progress=lambda s: None)
    assert states is not None   # episode 2000 of this map loses its target behind the wall
    n = len(states["box"])
    assert states["image"].shape == (n, 120, 160, 3) and states["future"].shape == (n, 4, 2)
    assert np.all(np.isfinite(states["box"])) and np.all(states["box"][:, 2:] > 0)
    assert np.all(np.linalg.norm(np.diff(states["future"], axis=1), axis=2) <= 0.2 * 10 + 1e-6)  # walking speed
    assert states["grid"].dtype == bool and states["grid"].any()
    with pytest.raises(ValueError, match="no planner"):
        replay.record_map("oavat-pid", "occlusion_single", 1, 2000, max_steps=20, progress=lambda s: None)


def test_label_gives_the_expert_path_to_a_viewpoint_of_the_target_one_second_on(tmp_path, capsys):
    grid = _wall_state(tmp_path / "s.npz")
    out = replay.label([tmp_path / "s.npz"], progress=lambda s: None)
    assert out["image"].shape == (1, 120, 160, 3) and out["box"].shape == (1, 4) and out["traj"].shape == (1, 8, 2)
    traj = out["traj"][0].astype(float)   # body frame = world frame here (pose 0)
    from bench.planner.expert import segments_free
    pts = np.vstack([np.zeros((1, 2)), traj])
    inflated = grid.inflate(0.15)
    assert np.all(segments_free(inflated.occupied, inflated, pts[:-1], pts[1:]))
    # the end sees where the target is 1 s on, (3, 1), past the wall's end at y = 1
    assert segments_free(grid.occupied, grid, traj[-1:], np.array([3.0, 1.0]))[0]
    assert traj[-1, 1] > 0.5            # round the wall on the side the target walks to
    np.testing.assert_array_equal(out["image"][0], np.load(tmp_path / "s.npz")["image"][0])
    assert replay.main(["label", str(tmp_path), "--out", str(tmp_path / "labels" / "l.npz")]) == 0
    assert np.load(tmp_path / "labels" / "l.npz")["traj"].shape == (1, 8, 2)
    # a state whose target cannot be seen from anywhere reachable is dropped; none left is an error
    with np.load(tmp_path / "s.npz") as z:
        d = dict(z)
    d["pose"] = np.array([[2.0, 0.0, 0.0]])   # inside the wall
    np.savez_compressed(tmp_path / "bad.npz", **d)
    assert replay.main(["label", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "x.npz")]) == 2
    assert "nothing to label" in capsys.readouterr().err


def test_box_scale_conditions_the_full_planner_on_a_smaller_box_and_nothing_else(tmp_path, monkeypatch, capsys):
    _wall_state(tmp_path / "s.npz")
    seen = []

    class Recording:
        def __init__(self, inner):
            self.inner = inner

        def plan(self, image, box, seed=None):
            seen.append(np.asarray(box, dtype=np.float64).copy())
            return self.inner.plan(image, box, seed=seed)

    real = replay._planners
    monkeypatch.setattr(replay, "_planners",
                        lambda variants, weights: {k: Recording(v) for k, v in real(variants, weights).items()})
    plain = replay.score([tmp_path / "s.npz"], ["full", "straight"])
    half = replay.score([tmp_path / "s.npz"], ["full", "straight"], box_scale=0.5)
    stored = np.array([0.5, 0.62, 0.16, 0.4])
    assert np.allclose(seen[0], stored) and np.allclose(seen[1], stored)          # full, straight
    assert np.allclose(seen[2], [0.5, 0.62, 0.08, 0.2]) and np.allclose(seen[3], stored)
    assert half["straight"] == plain["straight"]
    assert replay.main(["score", str(tmp_path), "--variants", "stay", "--box-scale", "0"]) == 2
    assert "box_scale" in capsys.readouterr().err
