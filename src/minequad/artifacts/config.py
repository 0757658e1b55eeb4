"""Artifact detection settings (``configs/artifacts.yaml`` overrides; the defaults work)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import pydantic

from minequad.config import BaseConfig
from minequad.resources import model_path, resource

DEFAULT_CHECKPOINT = model_path("artifact_segmenter.pt")
DEFAULT_CALIBRATION = resource("assets", "models") / "report_confidence.json"  # may not exist yet


class SegmenterConfig(BaseConfig):
    checkpoint: Path = DEFAULT_CHECKPOINT
    size: tuple[int, int] = (336, 192)  # network input (W, H): half the ZED's 672x376, multiples of 8
    threads: int = pydantic.Field(1, ge=1, le=64)  # CPU threads for inference (ignored on CUDA)
    fallback_m: float = pydantic.Field(5.0, gt=0)  # IR registration range where stereo has no depth
    # torch, or onnxruntime (the Jetson's path: TensorRT > CUDA > CPU; pip install 'minequad[onnx]')
    runtime: Literal["torch", "onnxruntime"] = "torch"
    # onnxruntime: a directory of `minequad artifacts export-onnx` files (<variant>.onnx); None: the
    # checkpoint exported on first use into ~/.cache/minequad/onnx, keyed by its hash
    onnx: Path | None = None


class LocalizeConfig(BaseConfig):
    min_pixels: int = pydantic.Field(6, ge=1)  # smaller components (at network size) are noise
    min_depth_pixels: int = pydantic.Field(3, ge=1)  # valid stereo depths a component needs
    min_depth_fraction: float = pydantic.Field(0.2, ge=0, le=1)
    max_range_m: float = pydantic.Field(15.0, gt=0)  # the ZED's depth range
    max_pose_age_s: float = pydantic.Field(0.5, gt=0)  # the mapper's pose must be this close in time


class ClusterConfig(BaseConfig):
    distance_m: float = pydantic.Field(1.5, gt=0)  # same class within this -> the same artifact
    window_s: float = pydantic.Field(30.0, gt=0)  # confidence: agreeing / all detections in this window
    min_detections: int = pydantic.Field(1, ge=1)  # report once a cluster has this many


class ArtifactsConfig(BaseConfig):
    rate_hz: float = pydantic.Field(5.0, gt=0, le=30)  # the stereo rate
    segmenter: SegmenterConfig = SegmenterConfig()
    localize: LocalizeConfig = LocalizeConfig()
    cluster: ClusterConfig = ClusterConfig()
    # the reports' confidence model (minequad artifacts calibrate); absent: the paper's ratio
    calibration: Path | None = DEFAULT_CALIBRATION
    thumbnail_px: int = pydantic.Field(96, ge=0, le=512)  # longer side of a report's JPEG crop; 0: none
