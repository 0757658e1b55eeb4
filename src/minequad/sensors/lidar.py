"""Ouster OS-1 64: a spinning 64-beam LiDAR as a motion-distorted range image.

Each column is cast from the sensor pose at that column's own time, so a
moving or turning robot produces the same skew the real sensor does. Range
noise, dropouts and intensity follow a simple link budget: the return signal
goes as reflectivity x cos(incidence) / range^2, which reproduces the
datasheet's reach (120 m at 80 % reflectivity, ~40 m at 10 %) and makes dark,
grazing and distant surfaces noisier and patchier.
"""

from __future__ import annotations

import functools
from typing import Literal

import numpy as np
import pydantic

from minequad.config import BaseConfig
from minequad.messages import LidarScan
from minequad.sensors.raycast import RayCaster


class LidarConfig(BaseConfig):
    enabled: bool = True
    columns: Literal[512, 1024, 2048] = 1024
    rate_hz: Literal[10, 20] = 10
    beams: int = pydantic.Field(64, gt=1)
    vertical_fov_deg: float = pydantic.Field(33.2, gt=0, lt=180)
    min_range_m: float = pydantic.Field(0.8, ge=0)
    max_range_m: float = pydantic.Field(120.0, gt=0)
    noise: bool = True  # off: exact ranges, no dropouts (tests, benchmark comparison)
    distortion: bool = True  # off: every column from the sweep's end pose
    range_sigma_min_m: float = pydantic.Field(0.015, ge=0)  # strong return (datasheet +-1.5 cm)
    range_sigma_max_m: float = pydantic.Field(0.03, ge=0)  # weak return (datasheet +-3 cm)
    beam_divergence_rad: float = pydantic.Field(0.003, ge=0)  # footprint spread at grazing incidence
    # Detection threshold: reflectivity * cos / r^2 at the datasheet's reach (0.8 / 120^2).
    min_signal: float = pydantic.Field(5.6e-5, gt=0)
    strong_signal_ratio: float = pydantic.Field(100.0, gt=1)  # signal/min_signal at best precision
    dropout_prob: float = pydantic.Field(0.001, ge=0, le=1)  # random missing returns anywhere

    @pydantic.model_validator(mode="after")
    def _check_mode(self) -> LidarConfig:
        if self.columns == 2048 and self.rate_hz != 10:
            raise ValueError("the OS-1 runs 2048 columns only at 10 Hz")
        if self.min_range_m >= self.max_range_m:
            raise ValueError("min_range_m must be below max_range_m")
        return self


def beam_angles(cfg: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Elevations (rows, top first) and azimuths (columns) in radians.

    The head spins clockwise seen from above, as the Ouster does: column 0
    looks backwards (azimuth +pi), the middle column forwards (0).
    """
    half = np.deg2rad(cfg.vertical_fov_deg) / 2
    elevations = np.linspace(half, -half, cfg.beams)
    azimuths = np.pi - 2 * np.pi * np.arange(cfg.columns) / cfg.columns
    return elevations, azimuths


@functools.lru_cache(maxsize=8)
def _sensor_directions(beams: int, columns: int, vfov_deg: float) -> np.ndarray:
    cfg = LidarConfig(beams=beams, columns=columns, vertical_fov_deg=vfov_deg)
    d = beam_directions(*beam_angles(cfg))
    d.setflags(write=False)
    return d


def beam_directions(elevations: np.ndarray, azimuths: np.ndarray) -> np.ndarray:
    """(rows, cols, 3) unit directions in the sensor frame."""
    el = elevations[:, None]
    az = azimuths[None, :]
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], -1)


def column_stamps(sweep_end: float, cfg: LidarConfig) -> np.ndarray:
    """Measurement time of each column of the sweep that finishes at ``sweep_end``."""
    period = 1.0 / cfg.rate_hz
    return sweep_end - period + (np.arange(cfg.columns) + 1) * period / cfg.columns


def cast_scan(caster: RayCaster, positions: np.ndarray, rotations: np.ndarray, cfg: LidarConfig,
              exclude_robot: int = -1):
    """Cast every beam: column ``c`` from ``positions[c]`` with ``rotations[c]`` (sensor to world).

    Returns the RayHits, flattened row-major over (rows, cols).
    """
    d_sensor = _sensor_directions(cfg.beams, cfg.columns, cfg.vertical_fov_deg)  # (H, W, 3)
    # d_world[h, w] = rotations[w] @ d_sensor[h, w], as three broadcast products (einsum is slower)
    rot = np.asarray(rotations, np.float64)
    d_world = d_sensor[..., 0, None] * rot[:, :, 0]
    d_world += d_sensor[..., 1, None] * rot[:, :, 1]
    d_world += d_sensor[..., 2, None] * rot[:, :, 2]
    origins = np.broadcast_to(positions[None, :, :], d_world.shape)
    return caster.cast(origins.reshape(-1, 3), d_world.reshape(-1, 3), cfg.max_range_m, exclude_robot)


def returns(distance: np.ndarray, reflectivity: np.ndarray, cos_incidence: np.ndarray, cfg: LidarConfig,
            rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray]:
    """Measured ranges (0 = no return) and intensity (0-255) from true hits.

    Without ``rng`` or with ``cfg.noise`` off the ranges are exact. Computed in float32, the
    precision of the output (8 um at 120 m, far below the range noise).
    """
    r = np.where(np.isfinite(distance), distance, 0.0).astype(np.float32)
    hit = r > 0
    cos_i = np.clip(cos_incidence, 1e-3, 1.0).astype(np.float32)
    rc = np.asarray(reflectivity, np.float32) * cos_i
    ratio = np.where(hit, rc / (np.float32(cfg.min_signal) * np.maximum(r, np.float32(1e-3)) ** 2), 0)
    intensity = np.where(hit, np.float32(255.0) * np.clip(rc, 0, 1), 0)
    valid = hit & (r >= cfg.min_range_m) & (r <= cfg.max_range_m)
    if cfg.noise and rng is not None:
        # Detection probability rises steeply around the threshold (ratio 1 -> 50 %).
        p_detect = 1 / (1 + np.maximum(ratio, np.float32(1e-6)) ** -4)
        valid &= rng.random(r.shape, dtype=np.float32) < p_detect * np.float32(1.0 - cfg.dropout_prob)
        # Precision degrades from sigma_min (strong) to sigma_max (at threshold), plus footprint spread.
        weak = 1 - np.clip(np.log(np.maximum(ratio, 1)) / np.float32(np.log(cfg.strong_signal_ratio)), 0, 1)
        sigma = cfg.range_sigma_min_m + (cfg.range_sigma_max_m - cfg.range_sigma_min_m) * weak
        tan_i = np.minimum(np.sqrt(1 - cos_i**2) / cos_i, 20)
        spread = np.float32(0.5 * cfg.beam_divergence_rad) * r * tan_i
        sigma = np.sqrt(sigma**2 + spread**2)
        r = r + rng.standard_normal(r.shape, dtype=np.float32) * sigma
        intensity = intensity * (1 + np.float32(0.05) * rng.standard_normal(r.shape, dtype=np.float32))
        valid &= r > 0
    else:
        valid &= ratio >= 1.0
    ranges = np.where(valid, r, 0).astype(np.float32)
    intensity = np.where(valid, np.clip(intensity, 0, 255), 0).astype(np.float32)
    return ranges, intensity


def lidar_scan(caster: RayCaster, positions: np.ndarray, rotations: np.ndarray, sweep_end: float,
               cfg: LidarConfig, reflectivity: np.ndarray, rng: np.random.Generator | None,
               frame: str = "lidar", exclude_robot: int = -1) -> LidarScan:
    """One sweep ending at ``sweep_end``; ``positions``/``rotations`` give the sensor pose per column
    (use :func:`column_stamps` to know when). ``reflectivity`` maps caster material index -> [0, 1]."""
    el, az = beam_angles(cfg)
    hits = cast_scan(caster, positions, rotations, cfg, exclude_robot)
    refl = np.where(hits.material >= 0, reflectivity[np.maximum(hits.material, 0)], 0.0)
    ranges, intensity = returns(hits.distance, refl, hits.cos_incidence, cfg, rng)
    shape = (cfg.beams, cfg.columns)
    return LidarScan(stamp=float(sweep_end), frame=frame, ranges=ranges.reshape(shape),
                     intensity=intensity.reshape(shape), column_stamps=column_stamps(sweep_end, cfg),
                     elevations=el, azimuths=az)
