"""SimBackend: the robot's whole sensor suite in a MuJoCo world, behind the Backend interface.

It owns a :class:`minequad.robot.world.World` (the mine or a test terrain
plus N Vision 60 robots of either fidelity) and produces every stream of
:data:`minequad.backend.SENSORS` for every robot on simulated time, each at
its own rate, delivering messages to subscribers in time order: the registry
gives each stream's config section, when it is measured and the function
that measures it (:mod:`minequad.backends.simsensors`).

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
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from minequad.backend import (  # noqa: E402
    SENSOR_SITES,
    SENSORS,
    STREAMS,
    Backend,
    Capabilities,
    check_stream,
)
from minequad.backends.simconfig import SimBackendConfig  # noqa: E402
from minequad.backends.tiles import tile_render_meshes  # noqa: E402
from minequad.clock import SimClock  # noqa: E402
from minequad.errors import UserError  # noqa: E402
from minequad.messages import BeamGeometry, Mode, Pose, RobotState, Twist  # noqa: E402
from minequad.sensors.camera import CameraRig  # noqa: E402
from minequad.sensors.lidar import beam_angles  # noqa: E402
from minequad.sensors.materials import (  # noqa: E402
    default_materials,
    geom_temperatures,
    reflectivity_table,
)
from minequad.sensors.motion import PoseHistory  # noqa: E402
from minequad.sensors.propagation import TunnelNetwork  # noqa: E402
from minequad.sensors.raycast import BodyCaster, RayCaster, static_scene  # noqa: E402
from minequad.sensors.segmentation import SegmentationConfig, class_id, geom_labels  # noqa: E402

log = logging.getLogger(__name__)

__all__ = ["SegmentationConfig", "SimBackend", "SimBackendConfig"]

_MOTION = [s.name for s in SENSORS.values() if s.tick == "motion"]
if len(_MOTION) != 1:  # the motion tick runs at that sensor's rate
    raise RuntimeError(f"minequad.backend.SENSORS: exactly one sensor on the motion tick, not {_MOTION}")
MOTION_SENSOR = _MOTION[0]


def _consumer(cb: Callable[[Any], None]) -> str:
    owner = getattr(cb, "__self__", None)
    return f"on:{type(owner).__name__ if owner is not None else getattr(cb, '__qualname__', 'callback')}"


class RobotSensors:
    """Per-robot sensor state: pose histories, the stateful noise models, one random stream per sensor."""

    def __init__(self, index: int, robot: Any, cfg: SimBackendConfig) -> None:
        self.index, self.robot = index, robot
        seq = np.random.SeedSequence([cfg.seed, index])
        children = seq.spawn(len(STREAMS))
        self.rng = {s: np.random.default_rng(c) for s, c in zip(STREAMS, children, strict=True)}
        self.lidar_hist = PoseHistory()
        self.imu_hist = PoseHistory()
        self.models: dict[str, Any] = {}

    def model(self, name: str, make: Callable[[], Any]) -> Any:
        """The robot's ``name`` model (an IMU's biases, the T265's drift), made on first use; a model
        draws only from its own stream, so making it late draws what making it early would."""
        if name not in self.models:
            self.models[name] = make()
        return self.models[name]


class SimBackend(Backend):
    """Sensors out, twist and mode in, for every robot of a simulated world."""

    def __init__(self, world: Any, config: SimBackendConfig | None = None, mine: Any = None,
                 sensors_for: list[str] | None = None) -> None:
        """``sensors_for``: the robots whose own sensors tick here (default every robot; a team's robot
        worker measures only its own robot, :mod:`minequad.team.lockstep`)."""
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
        self._headlight: dict[int, np.ndarray] = {}  # light id -> its model diffuse (set_headlight)
        # CPU seconds (all threads): measuring each stream, stepping the world ("world"), and each
        # subscriber's work on the messages ("on:<its class>", e.g. the mapper on every sweep)
        self.stats: Counter[str] = Counter()

        self._sensors = [RobotSensors(i, world.robots[n], cfg) for i, n in enumerate(self._names)]
        self._subs: dict[tuple[str, str], list[Callable[[Any], None]]] = defaultdict(list)
        self._measure = {name: s.sim_model() for name, s in SENSORS.items()}
        # What the platform knows before the start: the mounts and the staging pose (the gate's
        # calibration). Sites sit on the trunk, so body-from-site does not change as the robot moves.
        self._extrinsics: dict[str, dict[str, Pose]] = {}
        self._initial: dict[str, Pose] = {}
        for n in self._names:
            robot = world.robots[n]
            self._extrinsics[n] = robot.mounts(SENSOR_SITES)
            self._initial[n] = robot.body_pose()
        # Event queue: (due, order, tick index, start, rate, kind, robot index). Per robot: the motion
        # tick (from the start), then each own-tick sensor (one period in); then the network sensors.
        self._queue: list[tuple[float, int, int, float, float, str, int]] = []
        t0 = world.time
        order = 0
        on = cfg.enabled_streams()
        own = self._names if sensors_for is None else [self._names[self._index(n)] for n in sensors_for]
        for r in (self._names.index(n) for n in own):
            kinds = ["motion", *[s for s in on if SENSORS[s].tick == "own"]]
            for kind in kinds:
                rate = cfg.stream_config(MOTION_SENSOR if kind == "motion" else kind).rate_hz
                start_k = 0 if kind == "motion" else 1
                heapq.heappush(self._queue, (t0 + start_k / rate, order, start_k, t0, rate, kind, r))
                order += 1
        for kind in (s for s in on if SENSORS[s].tick == "network"):
            rate = cfg.stream_config(kind).rate_hz
            heapq.heappush(self._queue, (t0 + 1 / rate, order, 1, t0, rate, kind, -1))
            order += 1

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_mine(cls, mine_dir: Path, n_robots: int = 1, fidelity: str = "kinematic",
                  config: SimBackendConfig | None = None, robot_config: Any = None) -> SimBackend:
        """``n_robots`` robots (robot1, robot2, ...) in the mine at ``mine_dir``."""
        from minequad.robot.world import RobotSpec
        from minequad.worlds import load_mine

        cfg = config or SimBackendConfig()
        specs = [RobotSpec(f"robot{i + 1}", fidelity, seed=cfg.seed + i) for i in range(n_robots)]
        return cls.in_mine(load_mine(Path(mine_dir)), specs, cfg, robot_config)

    @classmethod
    def in_mine(cls, mine: Any, robots: list[Any], config: SimBackendConfig | None = None,
                robot_config: Any = None, **kw: Any) -> SimBackend:
        """The robots ``robots`` (:class:`minequad.robot.world.RobotSpec`) in a loaded mine."""
        from minequad.robot.arena import mine_arena
        from minequad.robot.world import World

        cfg = config or SimBackendConfig()
        arena = mine_arena(mine)
        if cfg.render_tile_m > 0:
            tile_render_meshes(arena.mjcf_root, cfg.render_tile_m)
        return cls(World(arena, robots, robot_config), cfg, mine, **kw)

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

    def capabilities(self, robot: str) -> Capabilities:
        self._index(robot)
        return Capabilities(True, "", frozenset(self.cfg.enabled_streams()), ground_truth=True)

    def extrinsics(self, robot: str) -> dict[str, Pose]:
        """Body-from-site poses of the robot's MJCF sensor sites."""
        self._index(robot)
        return dict(self._extrinsics[robot])

    def beam_geometry(self, robot: str) -> BeamGeometry:
        self._index(robot)
        return BeamGeometry(*beam_angles(self.cfg.lidar))

    def initial_pose(self, robot: str) -> Pose | None:
        """The robot's body pose when the backend was made: at the staging area of a mine."""
        self._index(robot)
        return self._initial[robot]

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
            self.stats["world"] += time.process_time() - t_a
            self._fire(kind, r, self.world.time)
            heapq.heappush(self._queue, (t0 + (k + 1) / rate, order, k + 1, t0, rate, kind, r))
        t_a = time.process_time()
        self._step_to(t)
        self.stats["world"] += time.process_time() - t_a
        self.clock.sleep_until(t)

    def close(self) -> None:
        if self._rig is not None:
            self._rig.close()
            self._rig = None

    # ------------------------------------------------------------------ simulator-only tools
    # For what only a simulator can do (training data, evaluation against ground truth); no node of the
    # robot's stack calls these.
    def teleport(self, robot: str, x: float, y: float, yaw: float, z: float) -> bool:
        """Put a kinematic robot standing at (x, y, yaw) on the floor found below ``z + 1`` (``z``: about
        the floor height there); False where there is no floor."""
        floor = self.world.ground.height(x, y, z + 1.0)
        if not np.isfinite(floor):
            return False
        self.world.robot(robot).place(x, y, yaw, floor)
        return True

    def set_headlight(self, robot: str, gain: float) -> None:
        """Scale the robot's headlight from its model's brightness (exposure augmentation)."""
        import mujoco

        m, name = self.world.model, self.world.robot(robot).robot_model.headlight
        light = -1 if name is None else mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_LIGHT, f"{robot}/{name}")
        if light < 0:
            return
        base = self._headlight.setdefault(light, m.light_diffuse[light].copy())
        m.light_diffuse[light] = base * gain

    def true_site_pose(self, robot: str, site: str) -> Pose:
        """Ground truth: a sensor site's world pose now."""
        return self.world.robot(robot).site_pose(site)

    # ------------------------------------------------------------------ internals
    def _step_to(self, t: float) -> None:
        dt = t - self.world.time
        if self._quantum:
            n = int(np.floor(dt / self._quantum + 1e-6))
            if n >= 1:
                self.world.step(n * self._quantum)
        elif dt > 1e-12:
            self.world.step(dt)

    def wanted(self, r: int, stream: str) -> bool:
        """Whether anyone subscribed to robot ``r``'s ``stream`` (nothing is computed otherwise)."""
        return bool(self._subs.get((self._names[r], stream)))

    def _publish(self, r: int, stream: str, msg: Any) -> None:
        for cb in self._subs.get((self._names[r], stream), ()):
            t = time.process_time()
            cb(msg)
            self.stats[_consumer(cb)] += time.process_time() - t

    def _measured(self, kind: str, f: Callable[..., Any], *args: Any) -> Any:
        t = time.process_time()
        out = f(*args)
        self.stats[kind] += time.process_time() - t
        return out

    @property
    def rig(self) -> CameraRig:
        if self._rig is None:
            self._rig = CameraRig(self.world.model, self.world.data, self.cfg.render_range_m)
        return self._rig

    def _fire(self, kind: str, r: int, t: float) -> None:
        if kind == "motion":
            self._motion(r, t)
            return
        measure = self._measure[kind]
        if SENSORS[kind].tick == "network":  # robot 0's stream: one draw per pair, whoever listens
            for i, msg in self._measured(kind, lambda: list(measure(self, t, self._sensors[0].rng[kind]))):
                self._publish(i, kind, msg)
            return
        if not self.wanted(r, kind):
            return
        s = self._sensors[r]
        msg = self._measured(kind, measure, self, s, t, s.rng[kind])
        if msg is not None:
            self._publish(r, kind, msg)

    def _motion(self, r: int, t: float) -> None:
        """Record the LiDAR and IMU site poses (de-skew, differentiation), then measure the IMU."""
        s = self._sensors[r]
        c = time.process_time()
        lp, ip = s.robot.site_pose("lidar"), s.robot.site_pose("imu")
        s.lidar_hist.add(t, lp.position, lp.quaternion)
        s.imu_hist.add(t, ip.position, ip.quaternion)
        self.stats["motion"] += time.process_time() - c
        if self.cfg.stream_config(MOTION_SENSOR).enabled and self.wanted(r, MOTION_SENSOR):
            kind = MOTION_SENSOR
            msg = self._measured(kind, self._measure[kind], self, s, t, s.rng[kind])
            if msg is not None:
                self._publish(r, MOTION_SENSOR, msg)

    def node_position(self, name: str) -> np.ndarray:
        """Antenna position of a radio node: a robot (its IMU site) or ``basestation``."""
        if name == "basestation":
            return self.basestation
        return self.world.robot(name).site_pose("imu").position
