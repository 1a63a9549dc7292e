"""World-frame coasting (algorithms/tracking/ground.py): odometry, back-projection, CV prediction."""
import math

import numpy as np
import pytest

from algorithms.tracking.ground import GroundConfig, GroundTracker, Odometry, camera_from_hfov
from algorithms.tracking.kalman import sigma2


def test_camera_from_hfov_round_trips_the_fov():
    cam = camera_from_hfov(160, 120, 70.2)
    assert math.degrees(cam.hfov_rad) == pytest.approx(70.2, abs=1e-6)
    assert cam.diag_fov_deg == pytest.approx(82.6, abs=0.01)   # the Tello's diagonal FOV at 4:3


def test_odometry_follows_the_command_conventions():
    o = Odometry()
    o.advance(np.array([1.0, 0.0, 0.0, 0.0]), 2.0)      # 2 m forward along +x
    assert (o.x, o.y) == pytest.approx((2.0, 0.0))
    o.advance(np.array([0.0, 1.0, 0.0, 0.0]), 1.0)      # lateral + = right = -y at yaw 0
    assert (o.x, o.y) == pytest.approx((2.0, -1.0))
    o.advance(np.array([0.0, 0.0, 0.0, math.pi / 2]), 1.0)  # yaw_rate + = clockwise
    assert o.yaw == pytest.approx(-math.pi / 2)
    o.advance(np.array([1.0, 0.0, 0.0, 0.0]), 1.0)      # now heading -y
    assert (o.x, o.y) == pytest.approx((2.0, -2.0))
    p = np.array([3.0, 1.0])
    assert o.to_body(o.to_world(p)) == pytest.approx(p)
    with pytest.raises(ValueError, match="4 finite"):
        o.advance(np.array([np.nan, 0, 0, 0]), 0.1)


def test_box_round_trip_and_a_hidden_walker_is_extrapolated_in_the_world():
    cam = camera_from_hfov(160, 120, 70.2)
    g = GroundTracker(cam, GroundConfig(velocity_tau_s=1e9))
    odom = Odometry()
    box = np.array([80.0, 70.0, 24.5, 70.0])
    g.update(box, 1.0, odom)
    got = g.box(odom, 0.35)
    assert got[[0, 2, 3]] == pytest.approx(box[[0, 2, 3]])
    # a person walking left (+y) at 1 m/s, 3 m ahead, seen for 2 s at 10 Hz by a hovering drone
    f = cam.focal_px
    for k in range(21):
        y = 0.1 * k
        g.predict(0.1)
        h = f * 1.71 / 3.0
        g.update(np.array([80 - f * y / 3.0, 60.0, 0.35 * h, h]), 1.0, odom)
    assert g.velocity == pytest.approx([0.0, 1.0], abs=0.1)
    # hidden for 1 s while the drone flies 1 m forward: the prediction is 2 m ahead, 3 m left
    for _ in range(10):
        odom.advance(np.array([1.0, 0, 0, 0]), 0.1)
        g.predict(0.1, coasting=True)
    assert odom.to_body(g.position) == pytest.approx([2.0, 3.0], abs=0.2)
    b = g.box(odom, 0.35)
    # 56 deg to the left: beyond the image, on its left, as tall as a person at that range
    assert b[0] < 0 and b[3] == pytest.approx(f * 1.71 / 2.0, rel=0.1)


def test_a_point_behind_the_drone_becomes_a_box_off_that_side():
    cam = camera_from_hfov(160, 120, 70.2)
    g = GroundTracker(cam)
    odom = Odometry()
    g.update(np.array([150.0, 60.0, 20.0, 60.0]), 1.0, odom)   # right of centre
    odom.advance(np.array([0.0, 0.0, 0.0, -2.0]), 1.0)          # turn 2 rad left: it is behind-right
    b = g.box(odom, 0.35)
    assert np.all(np.isfinite(b)) and b[0] > cam.width and b[3] > 0


def test_low_confidence_gives_a_smaller_gain_and_a_far_jump_restarts():
    cam = camera_from_hfov(160, 120, 70.2)
    moves = {}
    for c in (1.0, 0.5):
        g = GroundTracker(cam)
        odom = Odometry()
        g.update(np.array([80.0, 60.0, 20.0, 60.0]), 1.0, odom)
        before = g.position
        g.update(np.array([75.0, 60.0, 20.0, 60.0]), c, odom)
        moves[c] = float(np.hypot(*(g.position - before)))
    assert moves[0.5] < moves[1.0]
    cfg = GroundConfig()
    assert sigma2(0.5) > sigma2(1.0)
    linear = GroundTracker(cam, GroundConfig(mode="linear"))
    los = np.array([3.0, 0.0])
    assert linear._noise(los, 0.5) == pytest.approx(linear._noise(los, 1.0))
    # a re-acquisition metres away restarts the filter at the measurement, velocity zero
    g = GroundTracker(cam)
    odom = Odometry()
    g.update(np.array([80.0, 60.0, 20.0, 60.0]), 1.0, odom)
    z = g.update(np.array([10.0, 60.0, 10.0, 30.0]), 1.0, odom)
    assert g.position == pytest.approx(z) and g.velocity == pytest.approx([0.0, 0.0])
    assert cfg.reinit_distance_m < float(np.hypot(*z))


def test_measurement_noise_is_tight_across_the_line_of_sight_only():
    cfg = GroundConfig()
    g = GroundTracker(camera_from_hfov(160, 120, 70.2), cfg)
    los = np.array([3.0, 3.0])                      # 4.24 m away, 45 deg to the left
    r = g._noise(los, 1.0)
    along, across = los / np.hypot(*los), np.array([-1.0, 1.0]) / np.sqrt(2)
    rng = float(np.hypot(*los))
    k = 1.0 + cfg.conf_gain * sigma2(1.0)
    assert along @ r @ along == pytest.approx((cfg.noise_floor_m + cfg.range_noise_frac * rng) ** 2 * k)
    assert across @ r @ across == pytest.approx((cfg.noise_floor_m / 2 + cfg.lateral_noise_frac * rng) ** 2 * k)
    assert along @ r @ across == pytest.approx(0.0, abs=1e-12)
    iso = GroundTracker(g.camera, GroundConfig(lateral_noise_frac=None))._noise(los, 1.0)
    assert iso == pytest.approx(np.eye(2) * iso[0, 0])
    # a target crossing the view at 3 m at 1.5 m/s: its speed is picked up within a second
    # (isotropic noise: 1.0 m/s after the same ten frames)
    odom = Odometry()
    for k in range(10):
        g.predict(0.1)
        g.update(np.array([80.0 - 5.7 * k, 60.0, 20.0, 65.0]), 1.0, odom)
    assert g.velocity[1] > 1.3 and abs(g.velocity[0]) < 0.2


def test_a_bearing_only_update_moves_the_target_across_the_line_of_sight_and_keeps_its_range():
    cam = camera_from_hfov(160, 120, 70.2)
    f = cam.focal_px
    g = GroundTracker(cam)
    odom = Odometry()
    h3 = f * 1.71 / 3.0                                   # a whole person 3 m ahead, centred
    g.update(np.array([80.0, 60.0, 0.35 * h3, h3]), 1.0, odom)
    before = g.position
    # a fragment 0.3 m to the left at 3 m whose height (from its width) reads 6 m: only its
    # column counts, the range stays ~3 m
    frag = np.array([80.0 - f * 0.3 / 3.0, 60.0, 0.35 * h3 / 2, h3 / 2])
    z = g.update(frag, 1.0, odom, bearing_only=True)
    assert float(np.hypot(*z)) == pytest.approx(float(np.hypot(*before)), rel=0.02)
    body = odom.to_body(g.position)
    assert body[0] == pytest.approx(3.0, abs=0.1)         # the full update would put it near 4 m
    # as sure of the bearing as of the prior's: half way across, on the fragment's side
    assert math.atan2(body[1], body[0]) == pytest.approx(0.5 * math.atan2(0.3, 3.0), rel=0.1)
    full = GroundTracker(cam)
    full.update(np.array([80.0, 60.0, 0.35 * h3, h3]), 1.0, odom)
    full.update(frag, 1.0, odom)
    assert odom.to_body(full.position)[0] > 3.5
    # before any sighting there is no range to keep: the box's own is used
    fresh = GroundTracker(cam)
    assert fresh.update(frag, 1.0, odom, bearing_only=True) == pytest.approx(fresh.measure(frag, odom))


def test_config_errors_are_clear():
    with pytest.raises(ValueError, match="lateral_noise_frac"):
        GroundConfig(lateral_noise_frac=-0.1)
    with pytest.raises(ValueError, match="mode"):
        GroundConfig(mode="none")
    with pytest.raises(ValueError, match="velocity_tau_s"):
        GroundConfig(velocity_tau_s=0.0)


def _person_box(cam, x: float, y: float) -> np.ndarray:
    """[cx, cy, w, h] px of a 1.71 m person standing x m ahead, y m to the left (drone at the origin)."""
    f = cam.focal_px
    h = f * 1.71 / x
    return np.array([0.5 * cam.width - f * y / x, 60.0, 0.35 * h, h])


def test_a_look_alike_farther_than_the_target_could_have_walked_is_not_reachable():
    cam = camera_from_hfov(160, 120, 70.2)
    g, odom = GroundTracker(cam), Odometry()
    assert g.reachable(_person_box(cam, 3.0, 2.0), odom, 2.0)        # nothing seen yet: anyone
    g.update(_person_box(cam, 3.0, 0.0), 1.0, odom)                  # seen 3 m ahead, then lost
    for _ in range(5):                                               # 0.5 s later ...
        g.predict(0.1, coasting=True)
    near, beside, far_back = _person_box(cam, 3.0, 0.8), _person_box(cam, 3.0, 2.5), _person_box(cam, 4.0, 0.0)
    assert g.reachable(near, odom, 2.0)            # 0.8 m aside: walkable in 0.5 s
    assert not g.reachable(beside, odom, 2.0)      # 2.5 m aside: not at 2 m/s (+3 sigma of 0.11 m)
    assert g.reachable(far_back, odom, 2.0)        # 1 m farther: within a range error (3 x 0.7 m)
    for _ in range(10):                            # ... 1.5 s later anyone 2.5 m aside could be the target
        g.predict(0.1, coasting=True)
    assert g.reachable(beside, odom, 2.0)
    g.clear()
    assert g.reachable(beside, odom, 0.1)


def test_a_box_cut_by_the_image_edge_is_reachable_anywhere_nearer_on_its_line_of_sight():
    cam = camera_from_hfov(160, 120, 70.2)
    g, odom = GroundTracker(cam), Odometry()
    g.update(_person_box(cam, 1.2, 0.0), 1.0, odom)                  # seen 1.2 m ahead, then lost
    g.predict(0.1, coasting=True)
    # the same person 1.2 m ahead, the image's bottom edge cutting all but 40 px of their 162:
    # the range from that height reads 4.9 m
    whole = _person_box(cam, 1.2, 0.0)
    cut_view = np.array([whole[0], 120.0 - 20.0, whole[2], 40.0])
    assert not g.reachable(cut_view, odom, 2.0)
    assert g.reachable(cut_view, odom, 2.0, cut=True)
    aside = np.array([whole[0] + 60.0, 100.0, whole[2], 40.0])       # 28 deg off that line: still refused
    assert not g.reachable(aside, odom, 2.0, cut=True)


def test_the_planner_point_lies_between_the_last_sighting_and_the_prediction():
    cam = camera_from_hfov(160, 120, 70.2)
    g = GroundTracker(cam, GroundConfig(velocity_tau_s=1e9))
    odom = Odometry()
    assert g.last_seen is None and g.toward_prediction(0.5) is None
    f = cam.focal_px
    for k in range(21):                      # walking left (+y) at 1 m/s, 3 m ahead
        g.predict(0.1)
        h = f * 1.71 / 3.0
        g.update(np.array([80 - f * 0.1 * k / 3.0, 60.0, 0.35 * h, h]), 1.0, odom)
    seen = g.last_seen
    assert seen == pytest.approx([3.0, 2.0], abs=0.1)
    for _ in range(10):                      # hidden for 1 s: the prediction walks on ~1 m
        g.predict(0.1, coasting=True)
    pred = g.position
    assert pred[1] - seen[1] > 0.7
    assert g.toward_prediction(0.0) == pytest.approx(seen)
    assert g.toward_prediction(1.0) == pytest.approx(pred)
    assert g.toward_prediction(0.5) == pytest.approx(0.5 * (seen + pred))
    # the box of a person standing at a given point: the last sighting is drawn right of the prediction
    b_seen, b_pred = g.box(odom, 0.35, seen), g.box(odom, 0.35)
    assert b_seen[0] > b_pred[0] + 10 and b_seen[3] == pytest.approx(f * 1.71 / seen[0], rel=1e-6)
    assert g.box(odom, 0.35, pred) == pytest.approx(b_pred)
    g.last_seen[0] = 99.0                    # a copy: the filter is not changed through it
    assert g.last_seen == pytest.approx(seen)


def test_set_motion_replaces_the_state_and_keeps_the_covariance():
    g = GroundTracker(camera_from_hfov(160, 120, 70.2))
    with pytest.raises(RuntimeError, match="started"):
        g.set_motion(np.zeros(2), np.zeros(2))
    g.update(np.array([80.0, 70.0, 24.5, 70.0]), 1.0, Odometry())
    cov = g._kf.P.copy()
    g.set_motion(np.array([1.0, -2.0]), np.array([0.5, 0.25]))
    assert g.position == pytest.approx([1.0, -2.0]) and g.velocity == pytest.approx([0.5, 0.25])
    assert np.array_equal(g._kf.P, cov)
    with pytest.raises(ValueError, match="finite"):
        g.set_motion(np.array([np.nan, 0.0]), np.zeros(2))
