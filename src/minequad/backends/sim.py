"""SimBackend: the robot's whole sensor suite in a MuJoCo world, behind the Backend interface.

It owns a :class:`minequad.robot.world.World` (the mine or a test terrain
plus N Vision 60 robots of either fidelity) and produces every stream of
:data:`minequad.backend.STREAMS` for every robot on simulated time, each at
its own rate, delivering messages to subscribers in time order.

Every sensor tick steps the world to the tick's time and measures there. In a
dynamic world time moves in whole physics steps, so a tick measures at the
last physics step at or before its nominal time and is stamped with that
(true) time; in a kinematic world ticks are exact. The IMU tick also records
the LiDAR and IMU site poses: the LiDAR casts each column from the pose
interpolated at the column's time (motion distortion), the IMU differentiates
them. A stream nobody subscribed to is not computed.

Rays (LiDAR, ToF, Bluetooth/radio line of sight) go to the mine's ``mesh.npz``
in Embree plus the other robots (:mod:`minequad.sensors.raycast`); cameras
render the MuJoCo scene, where every robot is, with the mine's render mesh cut
into tiles (:mod:`minequad.backends.tiles`) so only what the headlight reaches
is drawn. ``stats`` holds the CPU seconds spent per sensor and in world steps.
"""

from __future__ import annotations

import heapq
import logging
import os
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pydantic

os.environ.setdefault("MUJOCO_GL", "egl")

from minequad.backend import STREAMS, Backend, check_stream  # noqa: E402
from minequad.backends.tiles import tile_render_meshes  # noqa: E402
from minequad.clock import SimClock  # noqa: E402
from minequad.config import BaseConfig  # noqa: E402
from minequad.errors import UserError  # noqa: E402
from minequad.messages import LinkQuality, Mode, RobotState, Twist  # noqa: E402
from minequad.sensors import bluetooth, radio  # noqa: E402
from minequad.sensors.bluetooth import BluetoothConfig  # noqa: E402
from minequad.sensors.camera import CameraRig, camera_intrinsics  # noqa: E402
from minequad.sensors.imu import ImuConfig, ImuModel  # noqa: E402
from minequad.sensors.lidar import LidarConfig, column_stamps, lidar_scan  # noqa: E402
from minequad.sensors.materials import (  # noqa: E402
    Material,
    default_materials,
    geom_temperatures,
    reflectivity_table,
)
from minequad.sensors.motion import PoseHistory, body_rates, specific_force  # noqa: E402
from minequad.sensors.propagation import TunnelNetwork, propagation_path  # noqa: E402
from minequad.sensors.radio import RadioConfig  # noqa: E402
from minequad.sensors.raycast import BodyCaster, RayCaster, static_scene  # noqa: E402
from minequad.sensors.segmentation import class_id, geom_labels, segmentation_image  # noqa: E402
from minequad.sensors.stereo import StereoConfig, stereo_frame  # noqa: E402
from minequad.sensors.t265 import T265Config, T265Model  # noqa: E402
from minequad.sensors.thermal import ThermalConfig, thermal_image  # noqa: E402
from minequad.sensors.tof import TofConfig, tof_depth  # noqa: E402

log = logging.getLogger(__name__)


class SegmentationConfig(BaseConfig):
    enabled: bool = True
    rate_hz: float = pydantic.Field(5.0, gt=0, le=100)
    camera: Literal["zed_left", "boson"] = "zed_left"  # rendered at that camera's resolution


class SimBackendConfig(BaseConfig):
    """Every simulated sensor; defaults are the paper's robot at its usual rates."""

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
        return {"lidar": self.lidar, "imu": self.imu, "tof_left": self.tof, "tof_right": self.tof,
                "odom": self.odom, "stereo": self.stereo, "thermal": self.thermal,
                "segmentation": self.segmentation, "bluetooth": self.bluetooth, "link": self.radio}[stream]

    def only(self, streams: list[str]) -> SimBackendConfig:
        """A copy with every stream but ``streams`` switched off."""
        for s in streams:
            check_stream(s)
        cfg = self.model_copy(deep=True)
        for s in STREAMS:
            sc = cfg.stream_config(s)
            if s in ("tof_left", "tof_right"):
                sc.enabled = "tof_left" in streams or "tof_right" in streams
            else:
                sc.enabled = s in streams
        return cfg


class _RobotSensors:
    """Per-robot sensor state: pose histories, noise models, random streams."""

    def __init__(self, index: int, robot: Any, cfg: SimBackendConfig) -> None:
        self.index, self.robot = index, robot
        seq = np.random.SeedSequence([cfg.seed, index])
        children = seq.spawn(len(STREAMS))
        self.rng = {s: np.random.default_rng(c) for s, c in zip(STREAMS, children, strict=True)}
        self.lidar_hist = PoseHistory()
        self.imu_hist = PoseHistory()
        self.imu = ImuModel(cfg.imu, self.rng["imu"])
        self.t265 = T265Model(cfg.odom, self.rng["odom"])


class SimBackend(Backend):
    """Sensors out, twist and mode in, for every robot of a simulated world."""

    def __init__(self, world: Any, config: SimBackendConfig | None = None, mine: Any = None) -> None:
        self.world = world
        self.cfg = cfg = config or SimBackendConfig()
        self.clock = SimClock(world.time)
        self._names = list(world.robots)
        m, d = world.model, world.data
        self._quantum = float(m.opt.timestep) if getattr(world, "dynamic", None) else 0.0
        if self._quantum and cfg.imu.rate_hz * self._quantum > 1.0 + 1e-9:
            raise UserError(f"imu.rate_hz: {cfg.imu.rate_hz} Hz is faster than the physics "
                            f"({1 / self._quantum:.0f} Hz)")

        # Static scene for rays: the mine's mesh (rock and artifacts) or a test terrain's geoms.
        if mine is not None:
            verts, faces = mine.vertices, mine.faces
            fmat, finst = mine.face_material, mine.face_instance
            materials = list(mine.meta["materials"])
            artifacts = list(mine.meta.get("artifacts", []))
            self.network: TunnelNetwork | None = TunnelNetwork(mine.meta)
            start = np.asarray(mine.meta["start"]["position"], float)
        else:
            verts, faces, fmat, materials = static_scene(m, d)
            finst = np.full(len(faces), -1)
            artifacts = []
            self.network = None
            start = np.zeros(3)
        self.artifacts = artifacts
        self.caster = RayCaster(verts, faces, fmat, finst, materials, BodyCaster(m, d, self._names))
        table = {**default_materials(), **cfg.materials}
        self.reflectivity = reflectivity_table(table, self.caster.materials)
        self.geom_class, self.geom_instance = geom_labels(m, artifacts)
        self.geom_temperature = geom_temperatures(m, table, self.geom_instance,
                                                  [a["type"] for a in artifacts], self._names)
        phone = class_id("cell_phone")
        self.phones = [(i, np.asarray(a["position"], float)) for i, a in enumerate(artifacts)
                       if class_id(a["type"]) == phone]
        self.basestation = (np.asarray(cfg.radio.basestation, float) if cfg.radio.basestation is not None
                            else start + np.array([0.0, 0.0, 1.0]))
        self._rig: CameraRig | None = None
        self.stats: Counter[str] = Counter()  # CPU seconds (all threads) per sensor kind and in world steps

        self._sensors = [_RobotSensors(i, world.robots[n], cfg) for i, n in enumerate(self._names)]
        self._subs: dict[tuple[str, str], list[Callable[[Any], None]]] = defaultdict(list)
        # Event queue: (due, order, tick index, start, rate, kind, robot index)
        self._queue: list[tuple[float, int, int, float, float, str, int]] = []
        t0 = world.time
        order = 0
        kinds = ["motion", *[s for s in STREAMS if s != "link"]]
        for r in range(len(self._names)):
            for kind in kinds:
                rate = cfg.imu.rate_hz if kind in ("motion", "imu") else cfg.stream_config(kind).rate_hz
                if kind == "imu" or (kind != "motion" and not cfg.stream_config(kind).enabled):
                    continue  # the IMU is read on the motion tick
                start_k = 0 if kind == "motion" else 1
                heapq.heappush(self._queue, (t0 + start_k / rate, order, start_k, t0, rate, kind, r))
                order += 1
        if cfg.radio.enabled:
            rate = cfg.radio.rate_hz
            heapq.heappush(self._queue, (t0 + 1 / rate, order, 1, t0, rate, "link", -1))

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_mine(cls, mine_dir: Path, n_robots: int = 1, fidelity: str = "kinematic",
                  config: SimBackendConfig | None = None, robot_config: Any = None) -> SimBackend:
        from minequad.robot.arena import load_mine_arena
        from minequad.robot.world import RobotSpec, World
        from minequad.worlds import load_mine

        cfg = config or SimBackendConfig()
        mine = load_mine(Path(mine_dir))
        arena = load_mine_arena(Path(mine_dir))
        if cfg.render_tile_m > 0:
            tile_render_meshes(arena.mjcf_root, cfg.render_tile_m)
        specs = [RobotSpec(f"robot{i + 1}", fidelity, seed=cfg.seed + i) for i in range(n_robots)]
        return cls(World(arena, specs, robot_config), cfg, mine)

    @classmethod
    def from_terrain(cls, kind: str = "flat", n_robots: int = 1, fidelity: str = "kinematic",
                     config: SimBackendConfig | None = None, robot_config: Any = None) -> SimBackend:
        from minequad.robot.world import World

        seed = (config or SimBackendConfig()).seed
        return cls(World.terrain(kind, n_robots=n_robots, fidelity=fidelity, seed=seed, config=robot_config),
                   config)

    # ------------------------------------------------------------------ Backend interface
    def robots(self) -> list[str]:
        return list(self._names)

    def _index(self, robot: str) -> int:
        try:
            return self._names.index(robot)
        except ValueError:
            raise KeyError(f"no robot {robot!r}; robots: {', '.join(self._names)}") from None

    def subscribe(self, robot: str, stream: str, callback: Callable[[Any], None]) -> None:
        check_stream(stream)
        self._index(robot)
        if not self.cfg.stream_config(stream).enabled:
            log.warning("%s/%s is switched off in the sensor config: no messages will come", robot, stream)
        self._subs[(robot, stream)].append(callback)

    def send_twist(self, robot: str, twist: Twist) -> None:
        self.world.robot(robot).command(twist)

    def set_mode(self, robot: str, mode: Mode) -> None:
        self.world.robot(robot).set_mode(mode)

    def state(self, robot: str) -> RobotState:
        return self.world.robot(robot).state()

    def advance(self, t: float) -> None:
        while self._queue and self._queue[0][0] <= t + 1e-12:
            due, order, k, t0, rate, kind, r = heapq.heappop(self._queue)
            t_a = time.process_time()
            self._step_to(due)
            t_b = time.process_time()
            self._fire(kind, r, self.world.time)
            self.stats["world"] += t_b - t_a
            self.stats[kind] += time.process_time() - t_b
            heapq.heappush(self._queue, (t0 + (k + 1) / rate, order, k + 1, t0, rate, kind, r))
        t_a = time.process_time()
        self._step_to(t)
        self.stats["world"] += time.process_time() - t_a
        self.clock.sleep_until(t)

    def close(self) -> None:
        if self._rig is not None:
            self._rig.close()
            self._rig = None

    # ------------------------------------------------------------------ internals
    def _step_to(self, t: float) -> None:
        dt = t - self.world.time
        if self._quantum:
            n = int(np.floor(dt / self._quantum + 1e-6))
            if n >= 1:
                self.world.step(n * self._quantum)
        elif dt > 1e-12:
            self.world.step(dt)

    def _wanted(self, r: int, stream: str) -> bool:
        return bool(self._subs.get((self._names[r], stream)))

    def _publish(self, r: int, stream: str, msg: Any) -> None:
        for cb in self._subs.get((self._names[r], stream), ()):
            cb(msg)

    @property
    def rig(self) -> CameraRig:
        if self._rig is None:
            self._rig = CameraRig(self.world.model, self.world.data, self.cfg.render_range_m)
        return self._rig

    def _fire(self, kind: str, r: int, t: float) -> None:
        if kind == "link":
            self._links(t)
            return
        s = self._sensors[r]
        robot = s.robot
        cfg = self.cfg
        if kind == "motion":
            lp, ip = robot.site_pose("lidar"), robot.site_pose("imu")
            s.lidar_hist.add(t, lp.position, lp.quaternion)
            s.imu_hist.add(t, ip.position, ip.quaternion)
            if cfg.imu.enabled and len(s.imu_hist) >= 3 and self._wanted(r, "imu"):
                ts, ps, qs = s.imu_hist.last(3)
                gyro = body_rates(qs[1], qs[2], ts[2] - ts[1])
                self._publish(r, "imu", s.imu.measure(t, gyro, specific_force(ts, ps, qs[2]), frame="imu"))
            return
        if not self._wanted(r, kind):
            return
        rng = s.rng[kind]
        if kind == "lidar":
            lp = robot.site_pose("lidar")
            s.lidar_hist.add(t, lp.position, lp.quaternion)
            if cfg.lidar.distortion:
                pos, rot = s.lidar_hist.interpolate(column_stamps(t, cfg.lidar))
            else:
                pos = np.repeat(lp.position[None], cfg.lidar.columns, 0)
                rot = np.repeat(lp.rotation_matrix()[None], cfg.lidar.columns, 0)
            msg = lidar_scan(self.caster, pos, rot, t, cfg.lidar, self.reflectivity, rng, "lidar", r)
        elif kind in ("tof_left", "tof_right"):
            p = robot.site_pose(kind)
            msg = tof_depth(self.caster, p.position, p.rotation_matrix(), t, cfg.tof, self.reflectivity, rng,
                            kind, r)
        elif kind == "odom":
            msg = s.t265.update(t, robot.site_pose("t265"))
        elif kind == "stereo":
            w, h = cfg.stereo.size
            cam_l, cam_r = robot.camera_name("zed_left"), robot.camera_name("zed_right")
            k = camera_intrinsics(self.world.model, cam_l, w, h)
            base = float(np.linalg.norm(robot.site_pose("zed_left").position
                                        - robot.site_pose("zed_right").position))
            msg = stereo_frame(t, self.rig.rgb(cam_l, w, h), self.rig.rgb(cam_r, w, h), k, base, cfg.stereo,
                               rng, "zed_left")
        elif kind == "segmentation":
            w, h = cfg.stereo.size if cfg.segmentation.camera == "zed_left" else cfg.thermal.size
            ids = self.rig.segmentation(robot.camera_name(cfg.segmentation.camera), w, h)
            msg = segmentation_image(t, ids, self.geom_class, self.geom_instance, cfg.segmentation.camera)
        elif kind == "thermal":
            w, h = cfg.thermal.size
            cam = robot.camera_name("boson")
            ids = self.rig.segmentation(cam, w, h)
            msg = thermal_image(t, ids, self.geom_temperature, camera_intrinsics(self.world.model, cam, w, h),
                                cfg.thermal, rng, "boson")
        elif kind == "bluetooth":
            here = robot.site_pose("imu").position
            phones = []
            for i, pos in self.phones:
                dist, bends, _ = propagation_path(self.network, self.caster.mesh, here, pos, margin_m=0.5)
                phones.append((i, dist, bends))
            msg = bluetooth.inquiry(t, phones, cfg.bluetooth, rng, "bluetooth")
        else:
            raise ValueError(f"unknown sensor event {kind!r}")
        self._publish(r, kind, msg)

    def node_position(self, name: str) -> np.ndarray:
        """Antenna position of a radio node: a robot (its IMU site) or ``basestation``."""
        if name == "basestation":
            return self.basestation
        return self.world.robot(name).site_pose("imu").position

    def _links(self, t: float) -> None:
        nodes = [*self._names, "basestation"]
        rng = self._sensors[0].rng["link"]
        for i, a in enumerate(nodes):
            for b in nodes[i + 1:]:
                ia = self._names.index(a)
                ib = self._names.index(b) if b in self._names else -1
                if not (self._wanted(ia, "link") or (ib >= 0 and self._wanted(ib, "link"))):
                    continue
                dist, bends, _ = propagation_path(self.network, self.caster.mesh, self.node_position(a),
                                                  self.node_position(b))
                q = radio.link_quality(t, b, dist, bends, self.cfg.radio, rng)
                self._publish(ia, "link", q)
                if ib >= 0:
                    self._publish(ib, "link", LinkQuality(t, a, q.connected, q.rssi_dbm, q.bandwidth_bps))
