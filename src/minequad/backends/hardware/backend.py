"""HardwareBackend: the real robot's sensors behind the Backend interface, on a wall clock.

Each device runs in its own thread (:mod:`.ouster`, :mod:`.hc05`, :mod:`.zed`, :mod:`.boson`,
:mod:`.t265`, :mod:`.rajant`) and puts typed messages on one queue, stamped on the backend's
``WallClock``; ``advance(t)`` waits until wall time ``t`` and delivers what arrived, in stamp order
within what is waiting, on the caller's thread, so nodes see the same single-threaded callbacks as
in simulation. A device that does not answer within
its timeout at start-up, or stops, is a ``UserError`` naming it and its address.

Streams with no driver here are refused by name at ``subscribe`` (:data:`NO_DRIVER`, from the
sensor registry :data:`minequad.backend.SENSORS`). Actuation goes to the Vision 60 mainboard over
MBLink (:mod:`.mblink`): ``send_twist``, ``set_mode`` and ``state`` are its driver's; with the mainboard
switched off in the config they raise :class:`DriverMissing` instead of dropping commands, and the
stack runs perception only.
"""

from __future__ import annotations

import logging
import queue
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pydantic

from minequad.backend import SENSOR_SITES, SENSORS, Backend, Capabilities, NoDriver, check_stream
from minequad.backends.hardware.boson import BosonConfig, BosonDriver
from minequad.backends.hardware.hc05 import Hc05Driver
from minequad.backends.hardware.mblink import MainboardConfig, MainboardDriver
from minequad.backends.hardware.ouster import OusterDriver, fetch_metadata, fetch_metadata_tcp, load_metadata
from minequad.backends.hardware.rajant import RajantConfig, RajantDriver
from minequad.backends.hardware.t265 import T265DeviceConfig, T265Driver
from minequad.backends.hardware.zed import RESOLUTIONS, ZedDriver, load_zed_calibration
from minequad.clock import WallClock
from minequad.config import BaseConfig, load_config
from minequad.errors import UserError
from minequad.messages import BeamGeometry, Mode, Pose, RobotState, Twist
from minequad.sensors.stereo import StereoConfig

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class Extrinsic(BaseConfig):
    """A pose: a sensor's in the body frame (x forward along its look direction, y left, z up), or the
    body's in the world (``initial_pose``)."""

    position: Vec3
    quaternion: Quat = (1.0, 0.0, 0.0, 0.0)  # w, x, y, z

    @pydantic.field_validator("quaternion")
    @classmethod
    def _unit(cls, q: Quat) -> Quat:
        n = float(np.linalg.norm(q))
        if not np.isfinite(n) or abs(n - 1.0) > 1e-3:
            raise ValueError(f"must be a unit quaternion (w, x, y, z), has norm {n:.4f}")
        return q

    def pose(self) -> Pose:
        q = np.asarray(self.quaternion, float)
        return Pose(np.asarray(self.position, float), q / np.linalg.norm(q))


class ExtrinsicsConfig(BaseConfig):
    """Defaults are the sensor sites of sim/vision60/vision60.xml, so sim and robot agree."""

    lidar: Extrinsic = Extrinsic(position=(0.05, 0.0, 0.2115))
    imu: Extrinsic = Extrinsic(position=(0.0, 0.0, 0.0))
    tof_left: Extrinsic = Extrinsic(position=(0.425, 0.1, -0.04),
                                    quaternion=(0.9212, -0.0778, 0.2468, 0.2905))
    tof_right: Extrinsic = Extrinsic(position=(0.425, -0.1, -0.04),
                                     quaternion=(0.9212, 0.0778, 0.2468, -0.2905))
    t265: Extrinsic = Extrinsic(position=(0.443, 0.0, -0.05))
    zed_left: Extrinsic = Extrinsic(position=(0.455, 0.0315, 0.05))
    zed_right: Extrinsic = Extrinsic(position=(0.455, -0.0315, 0.05))
    boson: Extrinsic = Extrinsic(position=(0.455, 0.0, 0.0))


class OusterConfig(BaseConfig):
    enabled: bool = True
    host: str = "192.168.50.2"  # the sensor (static address, hardware/network/ouster.md)
    metadata: Path | None = None  # saved metadata JSON; None: ask the sensor (api)
    api: Literal["http", "tcp"] = "http"  # FW 2.x: GET /api/v1/sensor/metadata; FW 1.x: TCP text commands
    http_port: int = pydantic.Field(80, ge=1, le=65535)
    tcp_port: int = pydantic.Field(7501, ge=1, le=65535)
    bind: str = "0.0.0.0"  # where its UDP packets arrive (the sensor's udp_dest is this computer)
    lidar_port: int = pydantic.Field(7502, ge=0, le=65535)  # 0: any free port (tests)
    imu_port: int = pydantic.Field(7503, ge=0, le=65535)
    min_valid_fraction: float = pydantic.Field(0.5, ge=0, le=1)  # sweeps with fewer columns are dropped
    timeout_s: float = pydantic.Field(5.0, gt=0)  # first packet at start-up; longest silence after


class Hc05Config(BaseConfig):
    enabled: bool = True
    device: str = "/dev/minequad-hc05"  # udev symlink of the FT232RL (hardware/udev)
    baudrate: int = pydantic.Field(38400, gt=0)  # HC-05 command mode
    max_devices: int = pydantic.Field(9, ge=1, le=99)
    inquiry_units: int = pydantic.Field(2, ge=1, le=48)  # inquiry length in 1.28 s units
    timeout_s: float = pydantic.Field(2.0, gt=0)


class ZedConfig(BaseConfig):
    enabled: bool = True
    device: str = "/dev/minequad-zed"  # V4L2 device (udev symlink), camera index, or a side-by-side video
    calibration: Path = Path("/etc/minequad/zed/SN.conf")  # Stereolabs factory SN<serial>.conf
    stereo: StereoConfig = StereoConfig(pixel_noise_std=1.0)  # rate, resolution, SGBM as in simulation
    timeout_s: float = pydantic.Field(5.0, gt=0)


class HardwareConfig(BaseConfig):
    """Devices of one robot; paths are relative to the YAML file that names them."""

    robot: str = "robot1"
    # A subscription to a stream with no driver (NO_DRIVER) or a switched-off device: "error" raises,
    # "warn" logs which driver is missing and delivers nothing (for nodes that cope without it, such
    # as the mapper without T265 odometry).
    missing_streams: Literal["error", "warn"] = "error"
    ouster: OusterConfig = OusterConfig()
    hc05: Hc05Config = Hc05Config()
    zed: ZedConfig = ZedConfig()
    mainboard: MainboardConfig = MainboardConfig()  # the Vision 60 over MBLink: twist, behaviours, state
    extrinsics: ExtrinsicsConfig = ExtrinsicsConfig()
    # World-from-body at the start where one is known (e.g. DARPA's gate calibration); None: unknown.
    initial_pose: Extrinsic | None = None
    boson: BosonConfig = BosonConfig()  # FLIR Boson (thermal): Y16 video + serial control
    t265: T265DeviceConfig = T265DeviceConfig()  # RealSense T265 odometry (optional pyrealsense2)
    rajant: RajantConfig = RajantConfig()  # Rajant link quality; off: the database's heartbeats


NO_DRIVER: dict[str, str] = {n: s.hardware.reason for n, s in SENSORS.items()
                             if isinstance(s.hardware, NoDriver)}
"""Streams the hardware backend has no driver for, and why (from :data:`minequad.backend.SENSORS`)."""
STREAM_DEVICE: dict[str, str] = {n: s.hardware for n, s in SENSORS.items() if isinstance(s.hardware, str)}
"""The device delivering each stream that has a driver."""
MAINBOARD_OFF = ("the Vision 60 mainboard is switched off in the config (mainboard.enabled: false): no "
                 "actuation, perception only")


def device_enabled(cfg: HardwareConfig, device: str) -> bool:
    """Whether ``device`` (ouster, hc05, zed, boson, t265, rajant, mainboard) is switched on;
    ``zed.stereo.enabled: false`` also turns the camera off."""
    on = bool(getattr(cfg, device).enabled)
    return on and cfg.zed.stereo.enabled if device == "zed" else on


WHEN_OFF = {"rajant": "; the database's HeartbeatMonitor (minequad.db.link) measures each link"}
"""What stands in for a switched-off device, said where its stream is refused."""


class DriverMissing(UserError):
    """The hardware backend has no driver for this stream or actuator."""


class HardwareBackend(Backend):
    """One real robot: sensors out on wall time, twist and behaviours to its mainboard."""

    def __init__(self, config: HardwareConfig | None = None, wait: bool = True) -> None:
        self.cfg = cfg = config or HardwareConfig()
        self.clock = WallClock()
        self._queue: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._subs: dict[str, list[Callable[[Any], None]]] = defaultdict(list)
        self.counts: dict[str, int] = defaultdict(int)
        self.drivers: dict[str, Any] = {}
        ex = cfg.extrinsics
        try:
            if cfg.ouster.enabled:
                o = cfg.ouster
                if o.metadata is not None:
                    meta = load_metadata(o.metadata)
                elif o.api == "tcp":
                    meta = fetch_metadata_tcp(o.host, o.tcp_port, o.timeout_s)
                else:
                    meta = fetch_metadata(o.host, o.http_port, o.timeout_s)
                self.drivers["ouster"] = OusterDriver(
                    meta, self.clock.now, self._emit, o.bind, o.lidar_port, o.imu_port,
                    ex.lidar.pose().rotation_matrix(), o.min_valid_fraction, address=o.host)
            if cfg.hc05.enabled:
                h = cfg.hc05
                self.drivers["hc05"] = Hc05Driver(h.device, self.clock.now, self._emit, h.baudrate,
                                                  h.max_devices, h.inquiry_units, h.timeout_s)
            if device_enabled(cfg, "zed"):
                z = cfg.zed
                cal = load_zed_calibration(z.calibration, z.stereo.resolution)
                self.drivers["zed"] = ZedDriver(z.device, cal, z.stereo, self.clock.now, self._emit)
            if cfg.boson.enabled:
                self.drivers["boson"] = BosonDriver(cfg.boson, self.clock.now, self._emit)
            if cfg.t265.enabled:
                self.drivers["t265"] = T265Driver(cfg.t265, self.clock.now, self._emit)
            if cfg.rajant.enabled:
                self.drivers["rajant"] = RajantDriver(cfg.rajant, self.clock.now, self._emit)
            if cfg.mainboard.enabled:
                self.drivers["mainboard"] = MainboardDriver(cfg.mainboard, self.clock.now)
            for d in self.drivers.values():
                d.start()
            if wait:
                self.wait_ready()
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_config(cls, path: Path | None, overrides: list[str] | None = None, wait: bool = True,
                    ) -> HardwareBackend:
        return cls(load_hardware_config(path, overrides), wait=wait)

    def timeout_s(self, device: str) -> float:
        return float(getattr(self.cfg, device).timeout_s)

    def wait_ready(self, devices: list[str] | None = None) -> None:
        """Block until every (named) device answered; a silent one is a UserError naming it."""
        for name in devices or list(self.drivers):
            self.drivers[name].wait_ready(self.timeout_s(name))

    def _emit(self, stream: str, msg: Any) -> None:  # driver threads
        self._queue.put((stream, msg))

    # ------------------------------------------------------------------ Backend interface
    def robots(self) -> list[str]:
        return [self.cfg.robot]

    def _check_robot(self, robot: str) -> None:
        if robot != self.cfg.robot:
            raise KeyError(f"no robot {robot!r}; robots: {self.cfg.robot}")

    def available_streams(self) -> list[str]:
        return [s for s, dev in STREAM_DEVICE.items() if dev in self.drivers]

    def extrinsic(self, sensor: str) -> Pose:
        """Body-from-sensor pose of ``sensor`` (a site name of the simulated robot)."""
        return getattr(self.cfg.extrinsics, sensor).pose()

    def capabilities(self, robot: str) -> Capabilities:
        self._check_robot(robot)
        on = "mainboard" in self.drivers
        return Capabilities(on, "" if on else MAINBOARD_OFF, frozenset(self.available_streams()))

    def extrinsics(self, robot: str) -> dict[str, Pose]:
        """Every sensor's body-from-sensor pose, from the config (``extrinsics``)."""
        self._check_robot(robot)
        return {name: self.extrinsic(name) for name in SENSOR_SITES}

    def beam_geometry(self, robot: str) -> BeamGeometry:
        """The OS-1's beams from its metadata, as its LidarScans carry them."""
        self._check_robot(robot)
        o = self.drivers.get("ouster")
        if o is None:
            raise UserError("hardware backend: no lidar beam geometry: the ouster is switched off in the "
                            "config (ouster.enabled: false)")
        geo = o.meta.geometry
        return BeamGeometry(geo.elevations.astype(np.float64), geo.azimuths.astype(np.float64))

    def initial_pose(self, robot: str) -> Pose | None:
        self._check_robot(robot)
        return None if self.cfg.initial_pose is None else self.cfg.initial_pose.pose()

    def subscribe(self, robot: str, stream: str, callback: Callable[[Any], None]) -> None:
        check_stream(stream)
        self._check_robot(robot)
        if stream in NO_DRIVER:
            self._missing(DriverMissing(f"hardware backend: no {stream!r} stream: {NO_DRIVER[stream]}"))
        elif STREAM_DEVICE[stream] not in self.drivers:
            dev = STREAM_DEVICE[stream]
            self._missing(UserError(f"hardware backend: {stream!r} comes from the {dev}, which is switched "
                                    f"off in the config ({dev}.enabled: false){WHEN_OFF.get(dev, '')}"))
        self._subs[stream].append(callback)

    def _missing(self, err: UserError) -> None:
        if self.cfg.missing_streams == "error":
            raise err
        log.warning("%s; nothing will be delivered (missing_streams: warn)", err)

    def _mainboard(self, robot: str, what: str) -> MainboardDriver:
        self._check_robot(robot)
        mb = self.drivers.get("mainboard")
        if mb is None:
            raise DriverMissing(f"{what}: {MAINBOARD_OFF}")
        return mb

    def send_twist(self, robot: str, twist: Twist) -> None:
        self._mainboard(robot, "send_twist").command(twist)

    def set_mode(self, robot: str, mode: Mode) -> None:
        self._mainboard(robot, "set_mode").set_mode(mode)

    def state(self, robot: str) -> RobotState:
        return self._mainboard(robot, "state").state()

    def advance(self, t: float) -> None:
        """Wait until wall time ``t``, delivering messages as they arrive (at once if ``t`` is past)."""
        while True:
            self._check_drivers()
            batch = []
            while True:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            if batch:
                self._deliver(batch)
                continue
            remaining = t - self.clock.now()
            if remaining <= 0:
                return
            try:
                self._deliver([self._queue.get(timeout=min(remaining, 0.1))])
            except queue.Empty:
                pass

    def _deliver(self, batch: list[tuple[str, Any]]) -> None:
        batch.sort(key=lambda sm: sm[1].stamp)
        for stream, msg in batch:
            self.counts[stream] += 1
            for cb in self._subs.get(stream, ()):
                cb(msg)

    def _check_drivers(self) -> None:
        now = self.clock.now()
        for name, d in self.drivers.items():
            if d.error is not None:
                raise UserError(f"{name} {d.address}: stopped: {d.error}")
        # the devices that stream on their own: silence longer than their timeout is a stopped device
        for name, last, what in (("mainboard", "last_telemetry_s", "telemetry"),
                                 ("ouster", "last_packet_s", "lidar packet")):
            d = self.drivers.get(name)
            at = None if d is None else getattr(d.counters, last)
            timeout = getattr(self.cfg, name).timeout_s
            if at is not None and now - at > timeout:
                raise UserError(f"{name} {d.address}: no {what} for {now - at:.1f} s "
                                f"({name}.timeout_s: {timeout:g})")

    def close(self) -> None:
        for d in self.drivers.values():
            d.close()
        self.drivers = {}


def load_hardware_config(path: Path | None, overrides: list[str] | None = None) -> HardwareConfig:
    """The config with ``ouster.metadata`` and ``zed.calibration`` resolved against the YAML's folder."""
    cfg = load_config(HardwareConfig, path, overrides)
    if path is not None:
        base = Path(path).resolve().parent
        if cfg.ouster.metadata is not None and not cfg.ouster.metadata.is_absolute():
            cfg.ouster.metadata = base / cfg.ouster.metadata
        if not cfg.zed.calibration.is_absolute():
            cfg.zed.calibration = base / cfg.zed.calibration
        if cfg.t265.bag is not None and not cfg.t265.bag.is_absolute():
            cfg.t265.bag = base / cfg.t265.bag
    if cfg.zed.enabled and cfg.zed.stereo.resolution not in RESOLUTIONS:
        raise UserError(f"zed.stereo.resolution: {cfg.zed.stereo.resolution} is not a ZED Mini mode")
    return cfg
