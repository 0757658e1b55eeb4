"""The Backend interface: what the simulator and the real robot both implement.

Sensors come out as typed messages (see :mod:`minequad.messages`) delivered to
subscribers in time order; body twists and modes go in. Everything above this
interface (perception, planning, mapping, database) cannot tell simulation
from hardware.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

from minequad.clock import Clock
from minequad.messages import (
    BluetoothScan,
    Imu,
    LidarScan,
    LinkQuality,
    Mode,
    OdomPose,
    RobotState,
    SegmentationImage,
    StereoFrame,
    ThermalImage,
    TofDepth,
    Twist,
)

STREAMS: dict[str, type] = {
    "lidar": LidarScan,
    "imu": Imu,
    "tof_left": TofDepth,
    "tof_right": TofDepth,
    "odom": OdomPose,
    "stereo": StereoFrame,
    "thermal": ThermalImage,
    "segmentation": SegmentationImage,
    "bluetooth": BluetoothScan,
    "link": LinkQuality,
}
"""Sensor stream names and the message type each carries."""


class Backend(ABC):
    """Sensors out, twist and mode in, for one or more robots."""

    clock: Clock

    @abstractmethod
    def robots(self) -> list[str]:
        """Names of the robots this backend serves."""

    @abstractmethod
    def subscribe(self, robot: str, stream: str, callback: Callable[[Any], None]) -> None:
        """Call ``callback(message)`` for each message of ``stream`` (a key of STREAMS)."""

    @abstractmethod
    def send_twist(self, robot: str, twist: Twist) -> None:
        """Body-frame velocity command; clamped to the robot's limits."""

    @abstractmethod
    def set_mode(self, robot: str, mode: Mode) -> None:
        """Sit, stand, walk or estop."""

    @abstractmethod
    def state(self, robot: str) -> RobotState:
        """Latest pose, mode and fall flag."""

    @abstractmethod
    def advance(self, t: float) -> None:
        """Bring the world up to time ``t`` on this backend's clock, delivering the
        messages produced on the way. The simulator steps physics and sensors; the
        hardware backend waits for wall time while its drivers deliver."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release sockets, devices, renderers."""


def check_stream(stream: str) -> None:
    if stream not in STREAMS:
        raise ValueError(f"unknown stream {stream!r}; known: {', '.join(STREAMS)}")
