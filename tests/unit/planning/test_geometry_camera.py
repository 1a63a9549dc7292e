"""Body/world transforms (hand cases), polyline resampling and the camera back-projection."""
import math

import numpy as np
import pytest

from algorithms.planning.camera import PinholeCamera
from algorithms.planning.geometry import body_to_world, polyline_length, resample_polyline, world_to_body


def test_world_to_body_hand_case():
    pose = (1.0, 2.0, math.pi / 2)  # at (1, 2), facing north
    pts = np.array([[1.0, 3.0], [0.0, 2.0], [2.0, 2.0], [1.0, 1.0]])  # ahead, left(west), right(east), behind
    np.testing.assert_allclose(world_to_body(pts, pose), [[1, 0], [0, 1], [0, -1], [-1, 0]], atol=1e-12)


def test_body_world_round_trip():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(20, 2)) * 3
    pose = (0.3, -1.2, 2.5)
    np.testing.assert_allclose(body_to_world(world_to_body(pts, pose), pose), pts, atol=1e-12)


def test_resample_polyline_arc_length():
    l_path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    out = resample_polyline(l_path, 4)
    np.testing.assert_allclose(out, [[0.5, 0], [1, 0], [1, 0.5], [1, 1]], atol=1e-12)
    assert polyline_length(l_path) == pytest.approx(2.0)
    with_start = resample_polyline(l_path, 3, include_start=True)
    np.testing.assert_allclose(with_start, [[0, 0], [1, 0], [1, 1]], atol=1e-12)
    np.testing.assert_allclose(resample_polyline(np.array([[0.0, 0.0], [0.0, 0.0], [2.0, 0.0]]), 2), [[1, 0], [2, 0]])


def test_camera_fov_numbers():
    cam = PinholeCamera()
    assert cam.focal_px == pytest.approx(100.0 / math.tan(math.radians(41.3)))
    assert math.degrees(cam.hfov_rad) == pytest.approx(70.2, abs=0.2)
    with pytest.raises(ValueError, match="diag_fov_deg"):
        PinholeCamera(diag_fov_deg=0.5)


def test_box_back_projection_matches_sim_projection():
    """A person rendered geometry-wise by the simulator's amodal box is placed back within ~10 %."""
    from sim.camera import CameraPose, Intrinsics
    from sim.people import Appearance, silhouette_parts
    from sim.silhouette import amodal_box

    cam = PinholeCamera()
    intr = Intrinsics(160, 120, 82.6)
    app = Appearance((1, 0, 0), (0, 0, 1), (1, 0.8, 0.7), (0, 0, 0), 1.0)
    for tx, ty in ((4.0, 1.0), (3.0, -0.8), (6.0, 0.0)):
        pose = CameraPose(0.0, 0.0, cam.height_m, 0.0, math.radians(cam.pitch_deg))
        box = amodal_box(silhouette_parts(app, tx, ty, 0.0, np.zeros(4)), pose, intr)
        est = cam.box_to_ground_point(cam.normalize_box(box), person_height_m=1.71)
        assert np.linalg.norm(est - [tx, ty]) < 0.1 * math.hypot(tx, ty), (tx, ty, est)
