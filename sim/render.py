"""Renderer interface and its pybullet TinyRenderer backend (CPU, headless, no system GL).

A renderer holds a scene of boxes: static boxes and articulated bodies (a base box plus box links on
revolute / fixed joints, e.g. a humanoid). Handles are small non-negative ints; the segmentation
image holds, per pixel, the handle of the visible body (-1 = background). Nothing here knows about
people, targets or maps.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import cv2
import numpy as np
import pybullet as p

from sim.camera import CameraPose, Intrinsics


@dataclass(frozen=True)
class BoxPart:
    """A box: half extents (3,) m, centre offset (3,) m in its frame, colour RGBA in [0, 1]."""

    half_extents: tuple[float, float, float]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)


@dataclass(frozen=True)
class LinkPart:
    """A box link attached to the base: joint position (3,) m in the base frame, joint axis in the
    base frame (revolute) or None (fixed). The box offset is relative to the joint."""

    box: BoxPart
    joint_position: tuple[float, float, float]
    joint_axis: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class ArticulatedSpec:
    """Base box plus links; the base frame origin is the body's pose."""

    base: BoxPart
    links: tuple[LinkPart, ...] = ()


@dataclass(frozen=True)
class Lighting:
    """Directional light: direction (3,) towards the light, colour RGB [0, 1], shading coefficients."""

    direction: tuple[float, float, float] = (0.4, -0.3, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.4
    specular: float = 0.05


@dataclass
class RenderOutput:
    """rgb (H, W, 3) uint8; seg (H, W) int32 handles (-1 background); depth (H, W) float32 m or None."""

    rgb: np.ndarray
    seg: np.ndarray
    depth: np.ndarray | None = field(default=None)


class Renderer(Protocol):
    """What the world needs from a rendering backend. All calls block until done."""

    def add_box(self, part: BoxPart, position: Sequence[float], yaw: float = 0.0) -> int:
        """Add a static box; returns its handle."""

    def add_articulated(self, spec: ArticulatedSpec, position: Sequence[float], yaw: float = 0.0) -> int:
        """Add an articulated body; returns its handle (all its parts share it in `seg`)."""

    def set_pose(self, handle: int, position: Sequence[float], yaw: float) -> None:
        """Move a body: base position (3,) m, yaw rad about +z."""

    def set_joint_angles(self, handle: int, angles: Sequence[float]) -> None:
        """Set one angle (rad) per revolute link, in link order (fixed links skipped)."""

    def set_color(self, handle: int, part: int, rgba: Sequence[float], texture: int | None = None) -> None:
        """Recolour part (-1 = base, i = link i); texture: a `load_texture` id or None for none."""

    def load_texture(self, rgb: np.ndarray) -> int:
        """Register an (h, w, 3) uint8 texture; returns its id."""

    def render(self, pose: CameraPose, intr: Intrinsics, light: Lighting, segmentation: bool = True,
               depth: bool = False) -> RenderOutput:
        """Render the scene from `pose`."""

    def close(self) -> None:
        """Release the backend."""


def _quat_yaw(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


class PyBulletRenderer:
    """`Renderer` on pybullet's TinyRenderer in its own DIRECT client (one per instance).

    About 3 ms per 160x120 frame for a few hundred boxes on one core; cost grows with covered
    pixels and triangles, so keep the geometry to boxes and tile big surfaces (TinyRenderer draws
    huge triangles near the camera as black wedges).
    """

    def __init__(self) -> None:
        self._cid = p.connect(p.DIRECT)
        self._revolute: dict[int, list[int]] = {}
        self._blank_texture: int | None = None

    def add_box(self, part: BoxPart, position: Sequence[float], yaw: float = 0.0) -> int:
        vs = p.createVisualShape(p.GEOM_BOX, halfExtents=part.half_extents, rgbaColor=part.rgba,
                                 visualFramePosition=part.offset, physicsClientId=self._cid)
        uid = p.createMultiBody(0, -1, vs, basePosition=position, baseOrientation=_quat_yaw(yaw),
                                physicsClientId=self._cid)
        self._revolute[uid] = []
        return uid

    def add_articulated(self, spec: ArticulatedSpec, position: Sequence[float], yaw: float = 0.0) -> int:
        c = self._cid

        def vis(b: BoxPart) -> int:
            return p.createVisualShape(p.GEOM_BOX, halfExtents=b.half_extents, rgbaColor=b.rgba,
                                       visualFramePosition=b.offset, physicsClientId=c)

        n = len(spec.links)
        uid = p.createMultiBody(
            baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vis(spec.base),
            basePosition=position, baseOrientation=_quat_yaw(yaw),
            linkMasses=[0.0] * n, linkCollisionShapeIndices=[-1] * n,
            linkVisualShapeIndices=[vis(lk.box) for lk in spec.links],
            linkPositions=[lk.joint_position for lk in spec.links], linkOrientations=[(0, 0, 0, 1)] * n,
            linkInertialFramePositions=[(0, 0, 0)] * n, linkInertialFrameOrientations=[(0, 0, 0, 1)] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=[p.JOINT_FIXED if lk.joint_axis is None else p.JOINT_REVOLUTE for lk in spec.links],
            linkJointAxis=[lk.joint_axis or (0, 0, 1) for lk in spec.links],
            physicsClientId=c,
        )
        self._revolute[uid] = [i for i, lk in enumerate(spec.links) if lk.joint_axis is not None]
        return uid

    def set_pose(self, handle: int, position: Sequence[float], yaw: float) -> None:
        p.resetBasePositionAndOrientation(handle, position, _quat_yaw(yaw), physicsClientId=self._cid)

    def set_joint_angles(self, handle: int, angles: Sequence[float]) -> None:
        joints = self._revolute[handle]
        if len(angles) != len(joints):
            raise ValueError(f"angles needs {len(joints)} values for body {handle}, got {len(angles)}")
        for j, a in zip(joints, angles):
            p.resetJointState(handle, j, float(a), physicsClientId=self._cid)

    def set_color(self, handle: int, part: int, rgba: Sequence[float], texture: int | None = None) -> None:
        if texture is None:
            if self._blank_texture is None:
                self._blank_texture = self.load_texture(np.full((2, 2, 3), 255, np.uint8))
            texture = self._blank_texture
        p.changeVisualShape(handle, part, rgbaColor=list(rgba), textureUniqueId=texture, physicsClientId=self._cid)

    def load_texture(self, rgb: np.ndarray) -> int:
        fd, path = tempfile.mkstemp(suffix=".png", prefix="oavat_tex_")
        os.close(fd)
        try:
            cv2.imwrite(path, cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR))
            tid = p.loadTexture(path, physicsClientId=self._cid)
        finally:
            os.remove(path)
        if tid < 0:
            raise RuntimeError("pybullet could not load a texture")
        return tid

    def render(self, pose: CameraPose, intr: Intrinsics, light: Lighting, segmentation: bool = True,
               depth: bool = False) -> RenderOutput:
        f, _, up = pose.axes()
        eye = pose.position
        view = p.computeViewMatrix(eye.tolist(), (eye + f).tolist(), up.tolist(), physicsClientId=self._cid)
        proj = p.computeProjectionMatrixFOV(math.degrees(intr.vfov), intr.width / intr.height, intr.near, intr.far,
                                            physicsClientId=self._cid)
        flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
        _, _, rgba, zbuf, seg = p.getCameraImage(
            intr.width, intr.height, view, proj, renderer=p.ER_TINY_RENDERER, shadow=0, flags=flags,
            lightDirection=list(light.direction), lightColor=list(light.color),
            lightAmbientCoeff=light.ambient, lightDiffuseCoeff=light.diffuse, lightSpecularCoeff=light.specular,
            physicsClientId=self._cid,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(intr.height, intr.width, 4)[:, :, :3].copy()
        seg_img = (np.asarray(seg, dtype=np.int32).reshape(intr.height, intr.width) if segmentation
                   else np.full((intr.height, intr.width), -1, np.int32))
        dep = None
        if depth:
            zb = np.asarray(zbuf, dtype=np.float32).reshape(intr.height, intr.width)
            dep = (intr.far * intr.near / (intr.far - (intr.far - intr.near) * zb)).astype(np.float32)
        return RenderOutput(rgb, seg_img, dep)

    def close(self) -> None:
        if self._cid >= 0:
            try:
                p.disconnect(physicsClientId=self._cid)
            except p.error:
                pass
            self._cid = -1
