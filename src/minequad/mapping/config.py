"""Mapper configuration (``configs/mapper.yaml``); the defaults are the benchmarked settings."""

from __future__ import annotations

from typing import Literal

import pydantic

from minequad.config import BaseConfig


class IcpConfig(BaseConfig):
    row_step: int = pydantic.Field(2, ge=1)  # sweep subsampling for registration
    col_step: int = pydantic.Field(8, ge=1)
    max_iterations: int = pydantic.Field(6, ge=1)
    min_iterations: int = pydantic.Field(2, ge=1)
    gate_start_m: float = pydantic.Field(0.5, gt=0)  # association gate, shrinking over the iterations
    gate_end_m: float = pydantic.Field(0.15, gt=0)
    huber_m: float = pydantic.Field(0.05, gt=0)
    min_inliers: int = pydantic.Field(100, ge=6)
    degeneracy_threshold: float = pydantic.Field(0.025, ge=0)  # normalised eigenvalue below = degenerate
    converged_rad: float = pydantic.Field(1e-4, gt=0)  # early stop: an update smaller than both
    converged_m: float = pydantic.Field(1e-4, gt=0)


class KeyframeConfig(BaseConfig):
    agree_abs_m: float = pydantic.Field(0.10, gt=0)  # ranges within this (or agree_rel) are averaged
    agree_rel: float = pydantic.Field(0.02, ge=0)
    max_confidence: float = pydantic.Field(20.0, ge=1)
    edge_rel: float = pydantic.Field(0.05, ge=0)  # neighbours further apart (relative) make no normal
    normal_cols: int = pydantic.Field(2, ge=1)  # normals from the pixels this many columns left and right
    fuse_col_step: int = pydantic.Field(2, ge=1)  # sweep subsampling for the keyframe update
    min_coverage: float = pydantic.Field(0.6, ge=0, le=1)  # new keyframe below this represented fraction
    max_distance_m: float = pydantic.Field(3.0, gt=0)  # new keyframe beyond this from the origin
    max_angle_deg: float = pydantic.Field(30.0, gt=0)


class GraphConfig(BaseConfig):
    icp_sigma_m: float = pydantic.Field(0.02, gt=0)  # residual noise scaling the ICP information
    icp_floor_rad: float = pydantic.Field(0.001, gt=0)  # unmodelled error added to every ICP edge
    icp_floor_m: float = pydantic.Field(0.01, gt=0)
    degenerate_sigma_m: float = pydantic.Field(10.0, gt=0)  # ... when an odometry edge decides there
    # ... when none does (no T265): the constant-velocity guess ICP kept there. Bounded, so the graph
    # stays well posed (a 10 m sigma beside millimetre ones makes GTSAM's system indeterminate).
    motion_sigma_m: float = pydantic.Field(0.3, gt=0)
    odom: bool = True  # T265 edges between consecutive keyframes
    odom_sigma_m: float = pydantic.Field(0.02, gt=0)
    odom_sigma_per_m: float = pydantic.Field(0.015, ge=0)
    odom_sigma_rad: float = pydantic.Field(0.005, gt=0)
    odom_sigma_rad_per_m: float = pydantic.Field(0.002, ge=0)
    attitude: bool = True  # level every keyframe with the T265's gravity-referenced roll and pitch
    attitude_sigma_rad: float = pydantic.Field(0.005, gt=0)
    robust: Literal["cauchy", "huber"] = "cauchy"
    robust_k: float = pydantic.Field(1.0, gt=0)


class LoopConfig(BaseConfig):
    enabled: bool = True
    radius_m: float = pydantic.Field(8.0, gt=0)
    min_index_gap: int = pydantic.Field(5, ge=2)
    min_path_m: float = pydantic.Field(25.0, ge=0)
    min_overlap: float = pydantic.Field(0.25, ge=0, le=1)
    min_inlier_fraction: float = pydantic.Field(0.25, ge=0, le=1)
    max_rms_m: float = pydantic.Field(0.06, gt=0)
    drift_fraction: float = pydantic.Field(0.05, ge=0)
    drift_floor_m: float = pydantic.Field(0.5, ge=0)
    max_candidates: int = pydantic.Field(2, ge=1)
    max_angle_rad: float = pydantic.Field(0.35, gt=0)  # accepted rotation of the correction
    cloud_step: int = pydantic.Field(3, ge=1)  # the finished keyframe's panorama subsampling for ICP
    # The verification ICP starts from the graph's guess, further off than a sweep's: a wider gate and
    # more iterations (its row_step/col_step are unused: cloud_step subsamples).
    icp: IcpConfig = IcpConfig(max_iterations=25, min_iterations=5, gate_start_m=1.0, gate_end_m=0.1)


class MapperConfig(BaseConfig):
    # Where the hot path runs (minequad.mapping.ops): auto = cuda when torch sees a GPU, else the
    # compiled CPU kernels (numba); numpy = the vectorised reference; cpu/cuda = torch there.
    device: Literal["auto", "numba", "numpy", "cpu", "cuda"] = "auto"
    # The T265: auto = use its messages when they arrive, t265 = the same (MappingNode warns while
    # none has come), none = no odometry (MappingNode does not subscribe; add_odom ignores it): the
    # motion guess is then constant velocity from the ICP poses with the gyro's rotation.
    odometry: Literal["auto", "t265", "none"] = "auto"
    icp: IcpConfig = IcpConfig()
    keyframe: KeyframeConfig = KeyframeConfig()
    graph: GraphConfig = GraphConfig()
    loop: LoopConfig = LoopConfig()
    deskew_translation: bool = True  # besides the IMU de-rotation, remove the odometry translation
    # Without odometry: weight of the newest registered velocity in the smoothed one that de-skews the
    # next sweep and moves its guess (1 = raw, which zigzags undamped; below 1 the error decays).
    velocity_gain: float = pydantic.Field(0.3, gt=0, le=1)
    odom_jump_mps: float = pydantic.Field(0.3, gt=0)  # T265 velocity this far from ICP's: a jump, ignored
    png_col_step: int = pydantic.Field(2, ge=1)  # keyframe depth downsampling for transmission
    png_row_step: int = pydantic.Field(1, ge=1)
