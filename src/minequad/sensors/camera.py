"""MuJoCo rendering for the camera sensors (ZED Mini, FLIR Boson, ground-truth segmentation).

One renderer per image size, shared by every camera of that size. Cameras see
geom groups 0-2 (mine, artifacts, robots) and no sites; the mine has no
lights and MuJoCo's viewer headlight is switched off, so the robots'
spotlights are the only light, as underground.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from minequad.messages import CameraIntrinsics  # noqa: E402


def _use_egl() -> None:
    """Render through EGL even if mujoco was imported (by other code) before MUJOCO_GL was set."""
    from mujoco.rendering.classic import gl_context

    if os.environ.get("MUJOCO_GL") == "egl" and getattr(gl_context, "GLContext", None) is not None \
            and gl_context.GLContext.__module__ != "mujoco.egl":
        from mujoco.egl import GLContext

        gl_context.GLContext = GLContext


def camera_intrinsics(model: mujoco.MjModel, camera: str, width: int, height: int) -> CameraIntrinsics:
    """Pinhole intrinsics of a MuJoCo camera rendered at ``width`` x ``height`` (square pixels)."""
    cam = model.camera(camera)
    f = (height / 2) / np.tan(np.deg2rad(float(cam.fovy[0])) / 2)
    return CameraIntrinsics(width, height, f, f, (width - 1) / 2, (height - 1) / 2)


class CameraRig:
    """Renders RGB and segmentation images of the named cameras of a live model."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model, self.data = model, data
        model.vis.headlight.active = 0
        model.vis.headlight.ambient[:] = 0
        model.vis.headlight.diffuse[:] = 0
        model.vis.headlight.specular[:] = 0
        self.option = mujoco.MjvOption()
        self.option.sitegroup[:] = 0
        self.option.geomgroup[:] = 0
        self.option.geomgroup[:3] = 1
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}

    def _renderer(self, width: int, height: int) -> mujoco.Renderer:
        key = (width, height)
        if key not in self._renderers:
            _use_egl()
            g = self.model.vis.global_
            g.offwidth = max(int(g.offwidth), width)
            g.offheight = max(int(g.offheight), height)
            self._renderers[key] = mujoco.Renderer(self.model, height=height, width=width)
        return self._renderers[key]

    def _sync(self) -> None:
        # Camera and light poses are not part of mj_kinematics (which a kinematic world calls).
        mujoco.mj_camlight(self.model, self.data)

    def rgb(self, camera: str, width: int, height: int) -> np.ndarray:
        self._sync()
        r = self._renderer(width, height)
        r.disable_segmentation_rendering()
        r.update_scene(self.data, camera=camera, scene_option=self.option)
        return r.render()

    def segmentation(self, camera: str, width: int, height: int) -> np.ndarray:
        """(H, W) geom id per pixel, -1 for none."""
        self._sync()
        r = self._renderer(width, height)
        r.enable_segmentation_rendering()
        try:
            r.update_scene(self.data, camera=camera, scene_option=self.option)
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
        return np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int32)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
