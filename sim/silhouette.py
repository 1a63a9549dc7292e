"""Amodal (occlusion-free) box of a body made of boxes.

Every box is clipped to the near plane and projected with the same pinhole model as the renderer
(checked against the segmentation in the tests to within about a pixel).
"""

from __future__ import annotations

import numpy as np

from sim.camera import CameraPose, Intrinsics, clip_hull_points, project_camera, to_camera
from sim.people import BOX_EDGES


def amodal_box(corners: np.ndarray, pose: CameraPose, intr: Intrinsics) -> np.ndarray | None:
    """[cx, cy, w, h] px (float64) around the projection of every box, not clipped to the image.

    corners: (P, 8, 3) world m (e.g. `sim.people.silhouette_parts`). The part of a box behind the
    near plane is cut off first; None when the whole body is behind it.
    """
    pc_all = to_camera(pose, corners.reshape(-1, 3)).reshape(corners.shape)
    pts = [clip_hull_points(pc, BOX_EDGES, intr.near) for pc in pc_all]
    pts = [q for q in pts if len(q)]
    if not pts:
        return None
    uv = project_camera(intr, np.concatenate(pts, axis=0))
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[0] - lo[0], hi[1] - lo[1]], dtype=np.float64)
