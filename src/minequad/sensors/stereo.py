"""StereoLabs ZED Mini: a rendered left/right pair and depth from a real stereo matcher.

Depth comes from OpenCV's semi-global block matching on the rendered pair, so
it fails where stereo fails: in the dark beyond the headlight, on textureless
surfaces, at occlusion edges. Pixel noise is added to the renders before
matching, as a real sensor's images carry it.
"""

from __future__ import annotations

import functools
from typing import Literal

import cv2
import numpy as np
import pydantic
from scipy.special import ndtri

from minequad.config import BaseConfig
from minequad.messages import CameraIntrinsics, StereoFrame


class StereoConfig(BaseConfig):
    enabled: bool = True
    rate_hz: float = pydantic.Field(5.0, gt=0, le=100)
    resolution: Literal["672x376", "1280x720"] = "672x376"
    depth: bool = True
    pixel_noise_std: float = pydantic.Field(2.0, ge=0)  # grey levels
    min_depth_m: float = pydantic.Field(0.1, ge=0)
    min_match_depth_m: float = pydantic.Field(0.3, gt=0)  # nearest depth the disparity search covers
    max_depth_m: float = pydantic.Field(15.0, gt=0)
    block_size: int = pydantic.Field(7, ge=3, le=11)  # 7: the texture gate sees enough grain in dim light
    uniqueness_ratio: int = pydantic.Field(10, ge=0, le=50)
    # Reject blocks whose texture (grey-level std with the pixel noise taken out) is below this.
    min_texture: float = pydantic.Field(1.5, ge=0)
    # Depth image (W, H): the pair is area-downscaled to it and matched there, as the ZED SDK's depth at a
    # lower resolution, for a reader that uses no more; None: the image size (a run with artifacts on
    # uses the network's input size, stack.robot.sim_backend).
    depth_size: tuple[pydantic.PositiveInt, pydantic.PositiveInt] | None = None

    @property
    def size(self) -> tuple[int, int]:
        w, h = self.resolution.split("x")
        return int(w), int(h)

    @pydantic.model_validator(mode="after")
    def _depth_within_image(self) -> StereoConfig:
        if self.depth_size is not None:
            (w, h), (iw, ih) = self.depth_size, self.size
            if not (32 <= w <= iw and h <= ih):
                raise ValueError(f"depth_size {w}x{h}: at most the resolution {iw}x{ih}, at least 32 wide")
        return self


@functools.lru_cache(maxsize=8)
def _noise_table(std: float) -> np.ndarray:
    """Gaussian noise of ``std`` grey levels, rounded to whole levels, at the 65536 quantiles of a
    16-bit uniform draw: one random uint16 and one lookup per pixel instead of a float pipeline."""
    q = (np.arange(65536) + 0.5) / 65536
    t = np.floor(std * ndtri(q) + 0.5).astype(np.int16)
    t.setflags(write=False)
    return t


def add_pixel_noise(img: np.ndarray, std: float, rng: np.random.Generator | None) -> np.ndarray:
    """``img`` + N(0, std) per pixel and channel, rounded and clipped to uint8."""
    if rng is None or std <= 0:
        return img
    u = np.frombuffer(rng.bytes(2 * img.size), np.uint16).reshape(img.shape)
    noisy = _noise_table(float(std))[u]
    noisy += img
    np.clip(noisy, 0, 255, out=noisy)
    return noisy.astype(np.uint8)


def num_disparities(k: CameraIntrinsics, baseline_m: float, min_depth_m: float) -> int:
    """Disparity search range covering depths down to ``min_depth_m`` (multiple of 16, >= 16)."""
    d = k.fx * baseline_m / max(min_depth_m, 1e-3)
    return int(np.clip(16 * np.ceil(d / 16), 16, 16 * (k.width // 32)))


def stereo_depth(left: np.ndarray, right: np.ndarray, k: CameraIntrinsics, baseline_m: float,
                 cfg: StereoConfig) -> np.ndarray:
    """Left-camera z-depth (H, W) float32 at ``cfg.depth_size`` (``k``'s size when None) from a rectified
    RGB pair by SGBM; 0 = no match (everywhere when ``cfg.depth`` is off). Matching a half-size pair
    takes a quarter of the time, and doubles the depth error (half the disparity per metre)."""
    kd = k if cfg.depth_size is None else k.scaled(*cfg.depth_size)
    if not cfg.depth:
        return np.zeros((kd.height, kd.width), np.float32)
    gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    area = kd.width * kd.height / (k.width * k.height)
    if area < 1:
        gl = cv2.resize(gl, (kd.width, kd.height), interpolation=cv2.INTER_AREA)
        gr = cv2.resize(gr, (kd.width, kd.height), interpolation=cv2.INTER_AREA)
    ndisp = num_disparities(kd, baseline_m, cfg.min_match_depth_m)
    bs = cfg.block_size
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=ndisp, blockSize=bs,
                                 P1=8 * bs * bs, P2=32 * bs * bs, disp12MaxDiff=1,
                                 uniquenessRatio=cfg.uniqueness_ratio,
                                 speckleWindowSize=max(1, round(100 * area)),  # the same patch of scene
                                 speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disp = sgbm.compute(gl, gr).astype(np.float32) / 16.0
    # No texture, no match: SGBM fills flat dark regions by smoothness, a real ZED reports nothing.
    # (On a downscaled pair the gate keeps the full-size noise: as much rock passes as at full size.)
    g = gl.astype(np.float32)
    mean = cv2.blur(g, (bs, bs))
    var = cv2.blur(g * g, (bs, bs)) - mean * mean
    ok = (disp > 0) & (var >= cfg.min_texture**2 + cfg.pixel_noise_std**2)
    depth = np.where(ok, kd.fx * baseline_m / np.maximum(disp, 1e-6), 0.0)
    depth[(depth < cfg.min_depth_m) | (depth > cfg.max_depth_m)] = 0.0
    return depth.astype(np.float32)


def stereo_frame(stamp: float, left: np.ndarray, right: np.ndarray, k: CameraIntrinsics, baseline_m: float,
                 cfg: StereoConfig, rng: np.random.Generator | None, frame: str = "zed_left") -> StereoFrame:
    left = add_pixel_noise(left, cfg.pixel_noise_std, rng)
    right = add_pixel_noise(right, cfg.pixel_noise_std, rng)
    return StereoFrame(stamp=float(stamp), frame=frame, left=left, right=right,
                       depth=stereo_depth(left, right, k, baseline_m, cfg), intrinsics=k,
                       baseline_m=float(baseline_m))
