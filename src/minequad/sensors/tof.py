"""pmd pico flexx time-of-flight camera: a z-depth image by ray casting.

Depth is metres along the optical axis. The camera loses pixels where the
returned amplitude is too weak (dark or grazing surfaces far away) and outside
0.1-4 m; range noise is a fixed fraction of range, as the datasheet quotes.
"""

from __future__ import annotations

import functools

import numpy as np
import pydantic

from minequad.config import BaseConfig
from minequad.messages import CameraIntrinsics, TofDepth
from minequad.sensors.raycast import RayCaster


class TofConfig(BaseConfig):
    enabled: bool = True
    rate_hz: float = pydantic.Field(5.0, ge=5.0, le=45.0)
    width: int = pydantic.Field(224, gt=0)
    height: int = pydantic.Field(171, gt=0)
    hfov_deg: float = pydantic.Field(62.0, gt=0, lt=170)
    vfov_deg: float = pydantic.Field(45.0, gt=0, lt=170)
    min_range_m: float = pydantic.Field(0.1, ge=0)
    max_range_m: float = pydantic.Field(4.0, gt=0)
    noise: bool = True
    range_noise_frac: float = pydantic.Field(0.01, ge=0)  # sigma as a fraction of range
    # Amplitude threshold, reflectivity * cos / r^2: a 10 % target at 4 m (0.1 / 16) still reads.
    min_signal: float = pydantic.Field(5e-3, gt=0)


def intrinsics(cfg: TofConfig) -> CameraIntrinsics:
    fx = (cfg.width / 2) / np.tan(np.deg2rad(cfg.hfov_deg) / 2)
    fy = (cfg.height / 2) / np.tan(np.deg2rad(cfg.vfov_deg) / 2)
    return CameraIntrinsics(cfg.width, cfg.height, fx, fy, (cfg.width - 1) / 2, (cfg.height - 1) / 2)


def pixel_rays(k: CameraIntrinsics) -> np.ndarray:
    """(H, W, 3) unit rays in the sensor-site frame (x forward, y left, z up) for pixel centres."""
    return _pixel_rays(k.width, k.height, k.fx, k.fy, k.cx, k.cy)


@functools.lru_cache(maxsize=8)
def _pixel_rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    d = np.stack([np.ones(u.shape), -(u - cx) / fx, -(v - cy) / fy], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d.setflags(write=False)
    return d


def tof_depth(caster: RayCaster, position: np.ndarray, rotation: np.ndarray, stamp: float, cfg: TofConfig,
              reflectivity: np.ndarray, rng: np.random.Generator | None, frame: str = "tof",
              exclude_robot: int = -1) -> TofDepth:
    k = intrinsics(cfg)
    rays = pixel_rays(k)
    hits = caster.cast(position, rays.reshape(-1, 3) @ np.asarray(rotation).T, cfg.max_range_m * 1.5,
                       exclude_robot)
    r = np.where(hits.hit, hits.distance, 0.0)
    refl = np.where(hits.material >= 0, reflectivity[np.maximum(hits.material, 0)], 0.0)
    signal = refl * hits.cos_incidence / np.maximum(r, 1e-3) ** 2
    if cfg.noise and rng is not None:
        r = r * (1.0 + cfg.range_noise_frac * rng.normal(size=r.shape))
    valid = hits.hit & (signal >= cfg.min_signal) & (r >= cfg.min_range_m) & (r <= cfg.max_range_m)
    z = np.where(valid, r * rays.reshape(-1, 3)[:, 0], 0.0).astype(np.float32)
    return TofDepth(stamp=float(stamp), frame=frame, depth=z.reshape(k.height, k.width), intrinsics=k)
