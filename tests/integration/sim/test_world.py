"""TrackingWorld with real pybullet rendering: determinism, collisions, visibility, termination."""

import math

import numpy as np
import pytest

from sim import IdlePolicy, OraclePolicy, TrackingWorld, WorldConfig, aggregate


@pytest.fixture(scope="module")
def room():
    w = TrackingWorld(WorldConfig(map_name="simple_room"))
    yield w
    w.close()


def _actions(n, seed=7):
    rng = np.random.default_rng(seed)
    return [rng.uniform([-1, -1, -0.5, -1], [2, 1, 0.5, 1]) for _ in range(n)]


def test_same_seed_same_episode_bit_for_bit():
    runs = []
    for _ in range(2):
        w = TrackingWorld(WorldConfig(map_name="complex_room"))
        obs, info = w.reset(seed=123)
        frames, infos = [obs], [info]
        for a in _actions(25):
            obs, r, te, tr, info = w.step(a)
            frames.append(obs)
            infos.append(info)
        w.close()
        runs.append((frames, infos))
    (fa, ia), (fb, ib) = runs
    for oa, ob in zip(fa, fb):
        assert oa.rgb.tobytes() == ob.rgb.tobytes() and oa.labels.tobytes() == ob.labels.tobytes()
        assert oa.stamp == ob.stamp
    for a, b in zip(ia, ib):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(a[k], np.ndarray):
                assert np.array_equal(a[k], b[k])
            else:
                assert a[k] == b[k], k
    assert any(len(o.instances) >= 2 for o in fa)  # distractors were in view


def test_observation_shapes_and_ground_truth(room):
    obs, info = room.reset(seed=3)
    assert obs.rgb.shape == (120, 160, 3) and obs.rgb.dtype == np.uint8
    assert obs.labels.shape == (120, 160) and obs.labels.dtype == np.uint8
    assert info["rho"] == pytest.approx(2.5) and abs(info["theta"]) < 1e-9 and info["visible"]
    assert info["visible_fraction"] == 1.0  # unoccluded: same rasterizer, same count
    assert len(obs.instances) == 1
    mask, box = obs.instances[0]
    amodal = info["amodal_box"]
    lo_a, hi_a = amodal[:2] - amodal[2:] / 2, amodal[:2] + amodal[2:] / 2
    lo_m, hi_m = box[:2] - box[2:] / 2, box[:2] + box[2:] / 2
    inside = np.array([0, 0]) < lo_a  # compare the edges that are inside the image
    assert np.all(np.abs(lo_a - lo_m)[inside] < 1.5)
    assert abs(hi_a[0] - hi_m[0]) < 1.5
    gs = room.state
    assert gs.step == 0 and gs.distractors == []


def test_drive_into_wall_never_crosses_and_counts(room):
    room.reset(seed=1)
    room.place_drone(3.0, -1.0, 1.6, 0.0)  # facing east, the wall is at x = 5
    xs, counts = [], []
    for _ in range(30):
        _, _, _, _, info = room.step(np.array([2.0, -0.5, 0.0, 0.0]))  # forward and a bit right
        xs.append(room.state.drone.x)
        counts.append(info["collisions"])
    assert max(xs) <= 5.0 - room.config.drone_radius + 1e-9
    assert counts[-1] >= 15 and counts == sorted(counts)
    assert room.state.drone.y > -1.0  # slid north along the wall (lateral -0.5 = left = north when facing east)


def test_flown_is_the_command_in_free_space_and_what_the_wall_let_through(room):
    from sim.drone import clip_action
    _, info = room.reset(seed=1)
    assert info["flown"] == (0.0, 0.0, 0.0, 0.0)
    room.place_drone(2.0, -1.0, 1.6, 0.0)  # facing east, the wall is at x = 5
    a = np.array([0.8, -0.3, 0.2, 0.4])
    _, _, _, _, info = room.step(a)
    assert not info["collided"]
    assert np.allclose(info["flown"], clip_action(a, room.limits), atol=1e-9)
    room.place_drone(5.0 - room.config.drone_radius - 1e-3, -1.0, 1.6, 0.0)  # at the wall
    _, _, _, _, info = room.step(np.array([0.8, -0.3, 0.0, 0.0]))
    assert info["collided"]
    fwd, lat = info["flown"][:2]
    assert abs(fwd) < 0.05 and lat == pytest.approx(-0.3, abs=0.05), "stopped ahead, slid to the left"


def test_fifty_invisible_steps_terminate(room):
    room.reset(seed=2)
    room.place_drone(4.75, 0.0, 1.6, 0.0)  # nose against the east wall: nothing can be in view
    idle = np.zeros(4)
    for i in range(1, 50):
        _, _, te, tr, info = room.step(idle)
        assert not info["visible"] and info["invisible_streak"] == i
        assert not te and not tr
    _, _, te, tr, info = room.step(idle)
    assert te and not tr and info["invisible_streak"] == 50


def test_behind_wall_and_out_of_range_invisible():
    w = TrackingWorld(WorldConfig(map_name="occlusion_single", randomize=False))
    try:
        w.reset(seed=0)
        w.place_target(0.0, 2.0, 0.0)
        rgb, labels, frac = w.render_from((0.0, 4.5, -math.pi / 2, 1.6))  # same side: clear view
        assert frac == 1.0 and labels.max() == 1
        rgb, labels, frac = w.render_from((0.0, -3.0, math.pi / 2, 1.6))  # behind the central wall
        assert frac == 0.0 and labels.max() == 0
        w.place_drone(0.0, -3.0, 1.6, math.pi / 2)
        _, _, _, _, info = w.step(np.zeros(4))
        assert info["rho"] < 7.5 and abs(info["theta"]) < 0.3 and not info["visible"]
        w.place_target(0.0, 2.0, math.pi / 2)
        w.place_drone(0.0, 4.5, 1.6, math.pi / 2)  # target right behind the camera
        _, _, _, _, info = w.step(np.zeros(4))
        assert info["amodal_box"] is None and info["visible_pixels"] == 0 and not info["visible"]
        assert abs(info["theta"]) > 3.0
        w.place_target(-7.0, 6.0, 0.0)  # far away, clear view down the open half
        w.place_drone(7.0, 6.0, 1.6, math.pi)
        _, _, _, _, info = w.step(np.zeros(4))
        assert info["rho"] > 7.5 and info["visible_pixels"] > 4 and not info["visible"]
    finally:
        w.close()


def test_people_never_inside_obstacles():
    w = TrackingWorld(WorldConfig(map_name="urban_city"))
    try:
        w.reset(seed=5)
        grid = w.occupancy_grid()
        for _ in range(150):
            w.step(np.zeros(4))
            s = w.state
            for x, y, _ in [s.target] + s.distractors:
                assert grid.is_free(x, y)
                for o in w.spec.obstacles:
                    assert not o.contains(x, y, margin=0.15)
    finally:
        w.close()


def test_reference_image_and_render_from(room):
    room.reset(seed=4)
    ref = room.reference_image((128, 256))
    assert ref.shape == (256, 128, 3) and ref.dtype == np.uint8
    corners = ref[[0, 0, -1, -1], [0, -1, 0, -1]]
    assert (corners == corners[0]).all()  # plain background
    shirt = np.array(room.target_appearance.shirt) * 255
    assert (np.abs(ref.astype(float) - shirt).sum(axis=2) < 120).sum() > 500  # the shirt shows
    before = room.state
    rgb, labels, frac = room.render_from((0.0, 0.0, 0.0, 1.5))
    assert rgb.shape == (120, 160, 3) and labels.shape == (120, 160) and 0.0 <= frac <= 1.0
    assert room.state == before


def test_oracle_succeeds_idle_fails():
    w = TrackingWorld(WorldConfig(map_name="simple_room", max_steps=200))
    try:
        stats = {}
        for name, pol in (("oracle", OraclePolicy()), ("idle", IdlePolicy())):
            eps = []
            for seed in (11, 12, 13):
                obs, info = w.reset(seed)
                while True:
                    obs, r, te, tr, info = w.step(pol.act(obs, info))
                    if te or tr:
                        break
                eps.append(w.episode_stats)
            stats[name] = aggregate(eps)
        assert stats["oracle"]["SR"] == 1.0 and stats["oracle"]["EL"] == 200
        assert stats["idle"]["SR"] <= 1 / 3 and stats["idle"]["AR"] < stats["oracle"]["AR"]
    finally:
        w.close()


def test_oracle_full_500_steps(room):
    obs, info = room.reset(seed=21)
    pol = OraclePolicy()
    while True:
        obs, r, te, tr, info = room.step(pol.act(obs, info))
        if te or tr:
            break
    s = room.episode_stats
    assert s.length == 500 and s.success and s.reward_sum > 300


def test_distractors_cross_the_target():
    w = TrackingWorld(WorldConfig(map_name="complex_room"))
    try:
        obs, info = w.reset(seed=1)
        pol = OraclePolicy()
        closest, crowded = np.inf, 0
        for _ in range(200):
            obs, _, _, _, info = w.step(pol.act(obs, info))
            s = w.state
            assert len(s.distractors) == 4
            closest = min(closest, min(math.hypot(x - s.target[0], y - s.target[1]) for x, y, _ in s.distractors))
            crowded += len(obs.instances) >= 2
            assert obs.labels.max() == len(obs.instances)
        assert closest < 1.5 and crowded > 20
    finally:
        w.close()


def test_a_bad_command_is_refused_before_anyone_walks(room):
    room.reset(3)
    before = room.state.target
    for bad in ([np.nan, 0, 0, 0], [0.1, 0.2, 0.3]):
        with pytest.raises(ValueError, match="action"):
            room.step(np.array(bad))
    assert room.state.target == before   # the seeded episode goes on exactly as it would have
