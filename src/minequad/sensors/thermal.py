"""FLIR Boson: a thermal image from per-material temperatures.

Each pixel takes the temperature of the geom the segmentation render sees
there (rock, artifacts by type, robots with warm motors); the optics blur it
slightly, the corners read cooler (vignetting the flat-field correction leaves
behind) and the microbolometer adds temporal noise (NETD).
"""

from __future__ import annotations

import functools
from typing import Literal

import cv2
import numpy as np
import pydantic

from minequad.config import BaseConfig
from minequad.messages import CameraIntrinsics, ThermalCalibration, ThermalImage

SIM_CALIBRATION = ThermalCalibration()  # the default: what the hardware config's boson.calibration starts as


class ThermalConfig(BaseConfig):
    enabled: bool = True
    rate_hz: float = pydantic.Field(5.0, gt=0, le=60)
    resolution: Literal["320x256", "640x512"] = "320x256"
    noise: bool = True
    netd_c: float = pydantic.Field(0.04, ge=0)  # noise-equivalent temperature difference, 40 mK
    vignetting_c: float = pydantic.Field(1.0, ge=0)  # corners read this much cooler
    blur_px: float = pydantic.Field(0.7, ge=0)  # optics point spread (gaussian sigma)
    background_c: float = 12.0  # pixels that see nothing (far tunnel): rock temperature

    @property
    def size(self) -> tuple[int, int]:
        w, h = self.resolution.split("x")
        return int(w), int(h)


def scene_temperature(geom_ids: np.ndarray, geom_temperature: np.ndarray, k: CameraIntrinsics,
                      cfg: ThermalConfig, rng: np.random.Generator | None) -> np.ndarray:
    """(H, W) float32 degrees C the camera sees: what the detector was trained on."""
    seen = geom_ids >= 0
    t = np.where(seen, geom_temperature[np.where(seen, geom_ids, 0)], cfg.background_c).astype(np.float32)
    if cfg.blur_px > 0:
        t = cv2.GaussianBlur(t, (0, 0), cfg.blur_px)
    h, w = t.shape
    t -= cfg.vignetting_c * _radius2(w, h, k.cx, k.cy)
    if cfg.noise and rng is not None:
        t += cfg.netd_c * rng.standard_normal(size=t.shape, dtype=np.float32)
    return t


def thermal_image(stamp: float, geom_ids: np.ndarray, geom_temperature: np.ndarray, k: CameraIntrinsics,
                  cfg: ThermalConfig, rng: np.random.Generator | None, frame: str = "boson") -> ThermalImage:
    """The scene as counts, as the Boson delivers it, through the inverse of the default calibration
    (the hardware config's default too); left unquantized so that the detector decodes exactly
    :func:`scene_temperature` (no retraining for the switch to counts)."""
    t = scene_temperature(geom_ids, geom_temperature, k, cfg, rng)
    return ThermalImage(stamp=float(stamp), frame=frame, counts=SIM_CALIBRATION.to_counts(t), intrinsics=k,
                        calibration=SIM_CALIBRATION)


@functools.lru_cache(maxsize=4)
def _radius2(w: int, h: int, cx: float, cy: float) -> np.ndarray:
    """Squared distance from the principal point, 1 at the corners (the vignetting profile)."""
    v, u = np.mgrid[0:h, 0:w]
    r2 = (((u - cx) ** 2 + (v - cy) ** 2) / (cx**2 + cy**2)).astype(np.float32)
    r2.setflags(write=False)
    return r2
