"""MuJoCo rendering for the camera sensors (ZED Mini, FLIR Boson, ground-truth segmentation).

One renderer per image size, shared by every camera of that size. Cameras see
geom groups 0-2 (mine, artifacts, robots) and no sites; the mine has no
lights and MuJoCo's viewer headlight is switched off, so the robots'
spotlights are the only light, as underground.

Renderers draw without multisampling: on CPU Mesa 4x MSAA doubles the cost of
a frame, it only smooths silhouette edges (textures are mip-mapped either way;
stereo matching measured the same with and without it), and it would blend
the id colours of a segmentation render at every edge into ids of other geoms.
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

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, render_range_m: float = 0.0) -> None:
        """``render_range_m`` > 0: static geoms wholly beyond that range of the camera, or behind it,
        are not drawn (the headlight does not reach them; MuJoCo would draw every triangle)."""
        self.model, self.data = model, data
        self.render_range_m = float(render_range_m)
        static = (model.body_weldid[model.geom_bodyid] == 0) & (model.geom_group <= 2)
        self._static = np.flatnonzero(static)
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
            q = self.model.vis.quality
            samples, q.offsamples = int(q.offsamples), 0  # the context takes it at creation
            try:
                self._renderers[key] = mujoco.Renderer(self.model, height=height, width=width)
            finally:
                q.offsamples = samples
        return self._renderers[key]

    def _sync(self) -> None:
        # Camera and light poses are not part of mj_kinematics (which a kinematic world calls).
        mujoco.mj_camlight(self.model, self.data)

    def _update(self, r: mujoco.Renderer, camera: str) -> None:
        """Fill the renderer's scene for ``camera``, leaving out static geoms that are out of range
        or wholly outside the camera's view cone."""
        if self.render_range_m <= 0 or len(self._static) == 0:
            r.update_scene(self.data, camera=camera, scene_option=self.option)
            return
        cam = self.model.camera(camera).id
        pos = self.data.cam_xpos[cam]
        look = -self.data.cam_xmat[cam].reshape(3, 3)[:, 2]  # MuJoCo cameras look along -z
        g = self._static
        rel = self.data.geom_xpos[g] - pos
        dist = np.linalg.norm(rel, axis=1)
        rb = self.model.geom_rbound[g]
        # Cone around the optical axis through the image corners (fovy and the widest aspect used).
        half = np.arctan(np.tan(np.deg2rad(self.model.cam_fovy[cam]) / 2) * np.hypot(1.0, 16 / 9))
        off_axis = np.arccos(np.clip(rel @ look / np.maximum(dist, 1e-9), -1.0, 1.0))
        margin = np.arcsin(np.clip(rb / np.maximum(dist, 1e-9), 0.0, 1.0))
        far = (dist - rb > self.render_range_m) | ((dist > rb) & (off_axis - margin > half))
        hidden = g[far]
        saved = self.model.geom_group[hidden].copy()
        self.model.geom_group[hidden] = 5
        try:
            r.update_scene(self.data, camera=camera, scene_option=self.option)
        finally:
            self.model.geom_group[hidden] = saved

    def rgb(self, camera: str, width: int, height: int) -> np.ndarray:
        self._sync()
        r = self._renderer(width, height)
        r.disable_segmentation_rendering()
        self._update(r, camera)
        return r.render()

    def segmentation(self, camera: str, width: int, height: int) -> np.ndarray:
        """(H, W) geom id per pixel, -1 for none."""
        self._sync()
        r = self._renderer(width, height)
        r.disable_segmentation_rendering()
        self._update(r, camera)
        scn, flags = r.scene, r.scene.flags
        saved = flags.copy()
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            if r._gl_context is not None:
                r._gl_context.make_current()
            mujoco.mjr_render(mujoco.MjrRect(0, 0, width, height), scn, r._mjr_context)
            rgb = np.empty((height, width, 3), np.uint8)
            mujoco.mjr_readPixels(rgb, None, mujoco.MjrRect(0, 0, width, height), r._mjr_context)
        finally:
            flags[:] = saved
        # Colour = segid + 1 (0: nothing); scene geom -> model geom id, -1 for non-geoms (sites, ...).
        n = scn.ngeom
        lut = np.full(n + 1, -1, np.int32)
        for i in range(n):
            g = scn.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.segid >= 0:
                lut[g.segid + 1] = g.objid
        seg = rgb[::-1, :, 0].astype(np.int32)  # GL rows run bottom-up
        if n >= 255:
            seg |= rgb[::-1, :, 1].astype(np.int32) << 8
            seg |= rgb[::-1, :, 2].astype(np.int32) << 16
        return lut[np.minimum(seg, n)]

    def depth(self, camera: str, width: int, height: int) -> np.ndarray:
        """(H, W) float32 ground-truth z-depth in metres (the far plane where nothing is drawn)."""
        self._sync()
        r = self._renderer(width, height)
        r.enable_depth_rendering()
        try:
            self._update(r, camera)
            return r.render()
        finally:
            r.disable_depth_rendering()

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
