"""The simulated sensor suite's config (``configs/sensors.yaml``): one section per sensor of
:data:`minequad.backend.SENSORS`. Kept apart from :mod:`minequad.backends.sim` so that loading a run
config does not import MuJoCo, the renderer or Embree."""

from __future__ import annotations

from typing import Any

import pydantic

from minequad.backend import SENSORS, STREAMS, check_stream
from minequad.config import BaseConfig
from minequad.sensors.bluetooth import BluetoothConfig
from minequad.sensors.imu import ImuConfig
from minequad.sensors.lidar import LidarConfig
from minequad.sensors.materials import Material
from minequad.sensors.radio import RadioConfig
from minequad.sensors.segmentation import SegmentationConfig
from minequad.sensors.stereo import StereoConfig
from minequad.sensors.t265 import T265Config
from minequad.sensors.thermal import ThermalConfig
from minequad.sensors.tof import TofConfig


class SimBackendConfig(BaseConfig):
    """Every simulated sensor; defaults are the paper's robot at its usual rates. Each section is the
    config of the streams of :data:`minequad.backend.SENSORS` that name it."""

    seed: int = 0
    lidar: LidarConfig = LidarConfig()
    imu: ImuConfig = ImuConfig()
    tof: TofConfig = TofConfig()  # both pico flexx
    odom: T265Config = T265Config()
    stereo: StereoConfig = StereoConfig()
    thermal: ThermalConfig = ThermalConfig()
    segmentation: SegmentationConfig = SegmentationConfig()
    bluetooth: BluetoothConfig = BluetoothConfig()
    radio: RadioConfig = RadioConfig()
    materials: dict[str, Material] = {}  # overrides/additions to the built-in material table
    # Cameras draw only mine tiles within this range (the headlight's reach); 0 draws everything.
    render_range_m: float = pydantic.Field(40.0, ge=0)
    render_tile_m: float = pydantic.Field(20.0, ge=0)  # tile size the mine's render mesh is cut into; 0 = off

    def stream_config(self, stream: str) -> Any:
        check_stream(stream)
        return getattr(self, SENSORS[stream].section)

    def only(self, streams: list[str]) -> SimBackendConfig:
        """A copy with every stream but ``streams`` switched off (a section shared by several streams,
        the two ToF cameras', stays on if any of them is named)."""
        for s in streams:
            check_stream(s)
        cfg = self.model_copy(deep=True)
        for sensor in SENSORS.values():
            getattr(cfg, sensor.section).enabled = False
        for s in streams:
            cfg.stream_config(s).enabled = True
        return cfg

    def enabled_streams(self) -> list[str]:
        """The streams whose section is switched on, in :data:`~minequad.backend.STREAMS` order."""
        return [s for s in STREAMS if self.stream_config(s).enabled]
