"""Intel RealSense T265: visual-inertial odometry in its own drifting frame.

The odom pose integrates the true motion increments of the T265 site with a
per-run scale error, a heading random walk that grows with distance (and a
little with time), small translation noise and rare relocalisation jumps:
about 1 % of distance travelled, as users measure. The odom frame is the
sensor's pose when tracking started.
"""

from __future__ import annotations

import numpy as np
import pydantic

from minequad.config import BaseConfig
from minequad.geometry import matrix_to_quat, quat_to_matrix
from minequad.messages import OdomPose, Pose
from minequad.sensors.motion import log_so3


class T265Config(BaseConfig):
    enabled: bool = True
    rate_hz: float = pydantic.Field(200.0, gt=0, le=200.0)
    noise: bool = True
    scale_error_std: float = pydantic.Field(0.007, ge=0)  # per run
    yaw_walk_per_sqrt_m: float = pydantic.Field(9e-4, ge=0)  # rad / sqrt(m travelled)
    yaw_walk_per_sqrt_s: float = pydantic.Field(2e-4, ge=0)  # rad / sqrt(s), drift while standing
    translation_noise_per_sqrt_m: float = pydantic.Field(0.003, ge=0)  # m / sqrt(m), random walk
    jump_rate_hz: float = pydantic.Field(1.0 / 300.0, ge=0)  # relocalisation jumps
    jump_std_m: float = pydantic.Field(0.1, ge=0)


class T265Model:
    """Feed true site poses in time order; get odom poses."""

    def __init__(self, cfg: T265Config, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.scale = 1.0 + (rng.normal() * cfg.scale_error_std if cfg.noise else 0.0)
        self._prev: tuple[float, np.ndarray, np.ndarray] | None = None
        self._pos = np.zeros(3)
        self._rot = np.eye(3)
        self._steps = 0

    def update(self, stamp: float, true_pose: Pose, frame: str = "t265_odom") -> OdomPose:
        cfg = self.cfg
        p = np.asarray(true_pose.position, float)
        r = quat_to_matrix(true_pose.quaternion)
        lin_vel = np.zeros(3)
        ang_vel = np.zeros(3)
        confidence = 3
        if self._prev is not None:
            t0, p0, r0 = self._prev
            dt = max(stamp - t0, 1e-9)
            d_body = r0.T @ (p - p0)  # increment in the previous sensor frame
            d_rot = r0.T @ r
            ds = float(np.linalg.norm(d_body))
            if cfg.noise:
                d_body = d_body * self.scale
                d_body += self.rng.normal(size=3) * cfg.translation_noise_per_sqrt_m * np.sqrt(ds)
                dyaw = (self.rng.normal() * cfg.yaw_walk_per_sqrt_m * np.sqrt(ds)
                        + self.rng.normal() * cfg.yaw_walk_per_sqrt_s * np.sqrt(dt))
                # Heading error is about gravity: the T265 sees gravity, so roll/pitch do not drift.
                c, s = np.cos(dyaw), np.sin(dyaw)
                self._rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ self._rot
                if self.rng.random() < cfg.jump_rate_hz * dt:
                    self._pos = self._pos + self.rng.normal(size=3) * cfg.jump_std_m * np.array([1, 1, 0.3])
                    confidence = 1  # the tracker reports low confidence while it relocalises
            step = self._rot @ d_body
            self._pos = self._pos + step
            self._rot = self._rot @ d_rot
            self._steps += 1
            if self._steps % 100 == 0:  # keep the integrated rotation orthonormal
                self._rot = quat_to_matrix(matrix_to_quat(self._rot))
            lin_vel = step / dt
            ang_vel = log_so3(d_rot) / dt
        self._prev = (float(stamp), p, r)
        pose = Pose(self._pos.copy(), matrix_to_quat(self._rot))
        return OdomPose(stamp=float(stamp), frame=frame, pose=pose,
                        linear_velocity=lin_vel, angular_velocity=ang_vel, confidence=confidence)
