"""The Backend interface: what the simulator and the real robot both implement.

Sensors come out as typed messages (see :mod:`minequad.messages`) delivered to
subscribers in time order; body twists and modes go in. Everything above this
interface (perception, planning, mapping, database) cannot tell simulation
from hardware; what differs, a backend says: ``capabilities`` (can it move the
robot, which streams it delivers), ``extrinsics`` (sensor mounts),
``beam_geometry`` (the LiDAR's beams) and ``initial_pose``.

Each sensor stream is declared once, in :data:`SENSORS`: its message, config,
simulator model and hardware driver (or why there is none).
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from minequad.clock import Clock
from minequad.messages import (
    BeamGeometry,
    BluetoothScan,
    Imu,
    LidarScan,
    LinkQuality,
    Mode,
    OdomPose,
    Pose,
    RobotState,
    SegmentationImage,
    StereoFrame,
    ThermalImage,
    TofDepth,
    Twist,
)


@dataclass(frozen=True)
class NoDriver:
    """Why the hardware backend has no driver for a stream (refused by name at ``subscribe``)."""

    reason: str


@dataclass(frozen=True)
class Sensor:
    """One stream, declared once; :data:`STREAMS`, the simulator's config sections, event schedule and
    measurement dispatch and the hardware backend's device table all derive from :data:`SENSORS`.

    ``config`` and ``sim`` are ``"module:name"`` references, imported on first use: the sensor models
    pull in MuJoCo, Embree and OpenCV, which a basestation importing this module does not need.
    """

    name: str
    message: type
    config: str  # its config model (fields ``enabled`` and ``rate_hz``)
    section: str  # the SimBackendConfig field holding that config (both ToF cameras share one)
    sim: str  # the function measuring it in the simulator (minequad.backends.simsensors)
    hardware: str | NoDriver  # the HardwareBackend device that delivers it, or why none does
    # When the simulator measures it: "own" = its own event per robot, one period after the start;
    # "motion" = on the robot's motion tick (site poses recorded at this rate from the start, which
    # also de-skew the LiDAR); "network" = one event for all robots (links between every pair).
    tick: Literal["own", "motion", "network"] = "own"
    ground_truth: bool = False  # exists only in simulation (labels, not a measurement)

    def config_model(self) -> type:
        return _resolve(self.config)

    def sim_model(self) -> Callable[..., Any]:
        return _resolve(self.sim)

    @property
    def default_rate_hz(self) -> float:
        return float(self.config_model().model_fields["rate_hz"].default)


def _resolve(ref: str) -> Any:
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


_SIM = "minequad.backends.simsensors"
_TOF = "minequad.sensors.tof:TofConfig"  # both pico flexx
_PICO = "pmd pico flexx: no driver (its Royale SDK is not on PyPI and its USB protocol is not public)"

# The order is the order of each robot's seeded random streams (SeedSequence([seed, robot]).spawn):
# append new sensors at the end, or every simulated stream changes.
SENSORS: dict[str, Sensor] = {s.name: s for s in (
    Sensor("lidar", LidarScan, "minequad.sensors.lidar:LidarConfig", "lidar", f"{_SIM}:lidar", "ouster"),
    Sensor("imu", Imu, "minequad.sensors.imu:ImuConfig", "imu", f"{_SIM}:imu", "ouster", tick="motion"),
    Sensor("tof_left", TofDepth, _TOF, "tof", f"{_SIM}:tof_left", NoDriver(_PICO)),
    Sensor("tof_right", TofDepth, _TOF, "tof", f"{_SIM}:tof_right", NoDriver(_PICO)),
    Sensor("odom", OdomPose, "minequad.sensors.t265:T265Config", "odom", f"{_SIM}:odom", "t265"),
    Sensor("stereo", StereoFrame, "minequad.sensors.stereo:StereoConfig", "stereo", f"{_SIM}:stereo", "zed"),
    Sensor("thermal", ThermalImage, "minequad.sensors.thermal:ThermalConfig", "thermal", f"{_SIM}:thermal",
           "boson"),
    Sensor("segmentation", SegmentationImage, "minequad.sensors.segmentation:SegmentationConfig",
           "segmentation", f"{_SIM}:segmentation",
           NoDriver("ground-truth segmentation exists only in simulation"), ground_truth=True),
    Sensor("bluetooth", BluetoothScan, "minequad.sensors.bluetooth:BluetoothConfig", "bluetooth",
           f"{_SIM}:bluetooth", "hc05"),
    Sensor("link", LinkQuality, "minequad.sensors.radio:RadioConfig", "radio", f"{_SIM}:links", "rajant",
           tick="network"),
)}
"""Every sensor stream: name, message, config, simulator model and hardware driver."""

STREAMS: dict[str, type] = {name: s.message for name, s in SENSORS.items()}
"""Sensor stream names and the message type each carries."""

SENSOR_SITES = ("lidar", "imu", "tof_left", "tof_right", "t265", "zed_left", "zed_right", "boson")
"""The sensor mounts of the Vision 60 payload: the keys of :meth:`Backend.extrinsics`."""


@dataclass(frozen=True)
class Capabilities:
    """What a backend can do for one robot right now."""

    actuation: bool  # can it move the robot (send_twist, set_mode and state work)
    actuation_reason: str  # "" when it can; else why not (the driver's own message)
    streams: frozenset[str]  # the streams it can deliver for this robot now (enabled and driver present)
    ground_truth: bool = False  # True only for the simulator (segmentation labels, true poses)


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

    @abstractmethod
    def capabilities(self, robot: str) -> Capabilities:
        """Whether it can move ``robot`` (and why not) and which streams it delivers."""

    @abstractmethod
    def extrinsics(self, robot: str) -> dict[str, Pose]:
        """Body-from-sensor pose of every sensor site (:data:`SENSOR_SITES`)."""

    @abstractmethod
    def beam_geometry(self, robot: str) -> BeamGeometry:
        """The beam angles of ``robot``'s LiDAR (those of its every LidarScan)."""

    @abstractmethod
    def initial_pose(self, robot: str) -> Pose | None:
        """World-from-body guess at the start where the platform gives one (the simulator: the
        staging pose when the backend was made, what DARPA's gate calibration gives a real team)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release sockets, devices, renderers."""


def check_stream(stream: str) -> None:
    if stream not in STREAMS:
        raise ValueError(f"unknown stream {stream!r}; known: {', '.join(STREAMS)}")
