"""IMU: gyroscope and accelerometer with constant-plus-random-walk bias and white noise.

True rates come from finite differences of the IMU site's poses (see
:mod:`minequad.sensors.motion`); the noise model is the usual continuous-time
one (noise density, bias random walk) discretised at the IMU rate, as Kalibr
and GTSAM's preintegration expect.
"""

from __future__ import annotations

import numpy as np
import pydantic

from minequad.config import BaseConfig
from minequad.messages import Imu


class ImuConfig(BaseConfig):
    enabled: bool = True
    rate_hz: float = pydantic.Field(200.0, ge=100.0, le=2000.0)
    noise: bool = True
    gyro_noise_density: float = pydantic.Field(1.7e-4, ge=0)  # rad/s/sqrt(Hz)
    gyro_bias_std: float = pydantic.Field(0.003, ge=0)  # rad/s, turn-on bias
    gyro_bias_walk: float = pydantic.Field(2e-5, ge=0)  # rad/s^2/sqrt(Hz)
    accel_noise_density: float = pydantic.Field(2.0e-3, ge=0)  # m/s^2/sqrt(Hz)
    accel_bias_std: float = pydantic.Field(0.05, ge=0)  # m/s^2, turn-on bias
    accel_bias_walk: float = pydantic.Field(3e-4, ge=0)  # m/s^3/sqrt(Hz)


class ImuModel:
    """Adds bias, bias drift and white noise to true body rates and specific force."""

    def __init__(self, cfg: ImuConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        on = cfg.noise
        self.gyro_bias = rng.normal(size=3) * cfg.gyro_bias_std if on else np.zeros(3)
        self.accel_bias = rng.normal(size=3) * cfg.accel_bias_std if on else np.zeros(3)

    def measure(self, stamp: float, angular_velocity: np.ndarray, specific_force: np.ndarray,
                frame: str = "imu") -> Imu:
        cfg = self.cfg
        gyro = np.array(angular_velocity, float)
        accel = np.array(specific_force, float)
        if cfg.noise:
            dt = 1.0 / cfg.rate_hz
            self.gyro_bias = self.gyro_bias + self.rng.normal(size=3) * cfg.gyro_bias_walk * np.sqrt(dt)
            self.accel_bias = self.accel_bias + self.rng.normal(size=3) * cfg.accel_bias_walk * np.sqrt(dt)
            white = np.sqrt(cfg.rate_hz)  # noise density -> per-sample standard deviation
            gyro += self.gyro_bias + self.rng.normal(size=3) * cfg.gyro_noise_density * white
            accel += self.accel_bias + self.rng.normal(size=3) * cfg.accel_noise_density * white
        return Imu(stamp=float(stamp), frame=frame, angular_velocity=gyro, linear_acceleration=accel)
