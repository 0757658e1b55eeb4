"""Camera geometry for artifact detection: back-projection, the camera rig, IR registration.

Sensor sites follow the robot's convention (x along the look direction, y left, z up); image
pixels follow the optical convention (x right, y down, z forward) with pixel centres at integer
coordinates, ``u = fx * X / Z + cx`` (see :func:`minequad.sensors.camera.camera_intrinsics`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from minequad.geometry import se3_inverse, transform_points
from minequad.messages import CameraIntrinsics, Pose
from minequad.resources import robot_model_dir

# p_site = SITE_FROM_OPTICAL @ p_optical
SITE_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
VISION60_XML = robot_model_dir("vision60") / "vision60.xml"


def backproject(u: np.ndarray, v: np.ndarray, z: np.ndarray, k: CameraIntrinsics) -> np.ndarray:
    """(N, 3) optical-frame points of pixels (u, v) at z-depth ``z``."""
    u, v, z = (np.asarray(a, float) for a in (u, v, z))
    return np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=-1)


def project(p: np.ndarray, k: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) and depth z of (..., 3) optical-frame points."""
    z = p[..., 2]
    zs = np.where(z > 1e-6, z, np.nan)
    return k.fx * p[..., 0] / zs + k.cx, k.fy * p[..., 1] / zs + k.cy, z


def optical_to_site(p: np.ndarray) -> np.ndarray:
    return p @ SITE_FROM_OPTICAL.T


def site_to_optical(p: np.ndarray) -> np.ndarray:
    return p @ SITE_FROM_OPTICAL


@dataclass(frozen=True)
class Rig:
    """Extrinsics of the cameras: 4x4 site-frame transforms ``a_from_b`` (p_a = T @ p_b)."""

    lidar_from_zed: np.ndarray  # the mapper's pose is the LiDAR's
    zed_from_boson: np.ndarray

    @property
    def boson_from_zed(self) -> np.ndarray:
        return se3_inverse(self.zed_from_boson)

    @staticmethod
    def from_extrinsics(extrinsics: dict[str, Pose]) -> Rig:
        """The rig from body-from-sensor poses (a backend's ``extrinsics(robot)``)."""
        lidar, zed, boson = (extrinsics[n].matrix() for n in ("lidar", "zed_left", "boson"))
        return Rig(lidar_from_zed=se3_inverse(lidar) @ zed, zed_from_boson=se3_inverse(zed) @ boson)


@functools.lru_cache(maxsize=4)
def vision60_rig(xml: Path = VISION60_XML) -> Rig:
    """The Vision 60 payload's camera extrinsics, from its MJCF (all sites sit on the trunk), for offline
    tools without a backend; a node asks its backend (:meth:`Rig.from_extrinsics`)."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(xml))
    sites = {n: Pose(np.asarray(model.site(n).pos, float), np.asarray(model.site(n).quat, float))
             for n in ("lidar", "zed_left", "boson")}
    return Rig.from_extrinsics(sites)


def register_thermal(depth: np.ndarray, k_left: CameraIntrinsics, temperature: np.ndarray,
                     k_boson: CameraIntrinsics, boson_from_zed: np.ndarray, fallback_m: float,
                     outside_c: float | None = None) -> np.ndarray:
    """Boson temperature seen by each left-camera pixel (H, W) float32.

    Each left pixel is back-projected with its stereo depth (``fallback_m``, the segmenter config's,
    where the depth is 0
    or not finite: the cameras are ~5 cm apart, so the parallax error of a wrong range is small),
    moved into the Boson by the rig's extrinsics, projected, and bilinearly sampled. Pixels outside
    the Boson's narrower view get ``outside_c`` (default: the image's median, i.e. the background).
    """
    h, w = depth.shape
    if (k_left.width, k_left.height) != (w, h):
        raise ValueError(f"register_thermal: depth {w}x{h} does not match intrinsics "
                         f"{k_left.width}x{k_left.height}")
    if temperature.shape != (k_boson.height, k_boson.width):
        raise ValueError(f"register_thermal: temperature {temperature.shape} does not match intrinsics "
                         f"{k_boson.width}x{k_boson.height}")
    z = np.where(np.isfinite(depth) & (depth > 0), depth, fallback_m).astype(np.float32)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    p = backproject(uu, vv, z, k_left)
    q = site_to_optical(transform_points(boson_from_zed, optical_to_site(p)))
    u, v, zb = project(q, k_boson)
    inside = (zb > 1e-6) & (u > -0.5) & (u < k_boson.width - 0.5) & (v > -0.5) & (v < k_boson.height - 0.5)
    fill = float(np.median(temperature)) if outside_c is None else float(outside_c)
    mx = np.where(inside, u, -1).astype(np.float32)
    my = np.where(inside, v, -1).astype(np.float32)
    out = cv2.remap(temperature.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.where(inside, out, fill).astype(np.float32)
