"""A static scene (test terrain or mine) plus N quadrupeds of either fidelity.

The world owns one MjModel/MjData with every robot's model (:mod:`minequad.robot.model`)
attached under its name (``robot1/trunk``, ``robot1/zed_left``, ...), and a second,
robot-free model of the static scene used for ground-height rays (so that a ray never
hits a leg).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from dm_control import mjcf

from minequad.errors import UserError
from minequad.geometry import matrix_to_quat
from minequad.robot import kinematics as K
from minequad.robot.arena import Arena, load_mine_arena, make_terrain
from minequad.robot.base import SimRobot, rpy_matrix
from minequad.robot.config import RobotConfig
from minequad.robot.model import RobotModel, robot_model

FIDELITIES = ("dynamic", "kinematic")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class RobotSpec:
    name: str
    fidelity: str = "dynamic"
    pose: tuple[float, float, float] | None = None  # x, y, yaw; None = next staging slot
    seed: int = 0
    model: str | None = None  # robot model (minequad.robot.model.MODELS); None = the config's ``model``


class Ground:
    """Height of the static scene's collision surfaces, by rays straight down."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, self.data)
        # only geometry that collides carries feet: hide purely visual geoms (e.g. mine render mesh)
        visual = (model.geom_contype == 0) & (model.geom_conaffinity == 0)
        model.geom_group[visual] = 5
        model.geom_rgba[:, 3] = 1.0  # rays skip fully transparent geoms
        self.groups = np.array([1, 1, 1, 1, 1, 0], dtype=np.uint8)
        self._gid = np.zeros(1, dtype=np.int32)
        self._down = np.array([0.0, 0.0, -1.0])

    def height(self, x: float, y: float, z_from: float) -> float:
        """Ground z below (x, y) seen from ``z_from``; NaN where there is none (a hole)."""
        d = mujoco.mj_ray(self.model, self.data, np.array([x, y, z_from]), self._down, self.groups, 1, -1,
                          self._gid)
        return z_from - d if d >= 0 else float("nan")

    def heights(self, xy: np.ndarray, z_from: np.ndarray | float) -> np.ndarray:
        z_from = np.broadcast_to(np.asarray(z_from, dtype=float), (len(xy),))
        return np.array([self.height(p[0], p[1], z) for p, z in zip(xy, z_from, strict=True)])


class World:
    """Static scene + robots; ``step(dt)`` advances physics or kinematics of all of them."""

    def __init__(self, arena: Arena, robots: Sequence[RobotSpec], config: RobotConfig | None = None):
        self.arena = arena
        self.config = config or RobotConfig()
        self._check_specs(robots)
        self.models: dict[str, RobotModel] = {s.name: robot_model(s.model or self.config.model)
                                              for s in robots}
        for model in dict.fromkeys(self.models.values()):  # each model once, in robot order
            self._check_config(model)
        root = arena.mjcf_root
        root.option.timestep = self.config.dynamic.physics_dt
        # MuJoCo's native CCD lets small spheres sink through height-field prisms (toes fall through
        # gravel); the libccd path collides them correctly.
        root.option.flag.nativeccd = "disable"
        static = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
        self._fill_hfields(static)
        self.ground = Ground(static)

        slots = iter(arena.start_poses(len(robots)))
        poses = []
        for spec in robots:
            slot = next(slots)
            x, y, yaw = spec.pose if spec.pose is not None else slot
            z_from = arena.meta.get("start_z", 0.0) + 1.0
            gz = self.ground.height(x, y, z_from)
            if not np.isfinite(gz):
                raise UserError(f"robot {spec.name}: no ground under start ({x:.2f}, {y:.2f})")
            poses.append((x, y, yaw, gz))
            r = mjcf.from_path(str(self.models[spec.name].mjcf))
            r.model = spec.name
            for key in r.keyframe.all_children():  # a model's own keyframes lack the free joint's qpos
                key.remove()
            frame = root.attach(r)
            frame.add("freejoint")
            h = self.config.gait.stand_height
            frame.pos = [x, y, gz + h]
            frame.quat = matrix_to_quat(rpy_matrix(0.0, 0.0, yaw))
        self.mjcf_root = root
        self.robots_specs = [spec.name for spec in robots]
        self.model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
        self._fill_hfields(self.model)
        self._scene_contacts()
        self.data = mujoco.MjData(self.model)

        from minequad.robot.dynamic import DynamicRobot
        from minequad.robot.kinematic import KinematicRobot

        self.robots: dict[str, SimRobot] = {}
        for spec in robots:
            model = self.models[spec.name]
            q_stand = K.inverse(model.legs, K.nominal_feet(model.legs, self.config.gait.stand_height)).ravel()
            cls = DynamicRobot if spec.fidelity == "dynamic" else KinematicRobot
            robot = cls(self, spec.name, self.config, spec.seed, model)
            self.data.qpos[robot.jq] = q_stand
            self.data.ctrl[robot.act] = q_stand
            self.robots[spec.name] = robot
        mujoco.mj_forward(self.model, self.data)
        for robot in self.robots.values():
            robot.reset()
        mujoco.mj_forward(self.model, self.data)
        self.dynamic = [r for r in self.robots.values() if r.fidelity == "dynamic"]
        self.kinematic = [r for r in self.robots.values() if r.fidelity == "kinematic"]
        self._phys_steps = 0

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def terrain(cls, kind: str = "flat", n_robots: int = 1, fidelity: str = "dynamic", seed: int = 0,
                config: RobotConfig | None = None) -> World:
        """A test terrain with robots ``robot1`` .. ``robotN``."""
        specs = [RobotSpec(f"robot{i + 1}", fidelity, seed=seed + i) for i in range(n_robots)]
        return cls(make_terrain(kind, seed), specs, config)

    @classmethod
    def mine(cls, mine_dir: Path, n_robots: int = 1, fidelity: str = "kinematic", seed: int = 0,
             config: RobotConfig | None = None) -> World:
        """A mine from ``minequad mine generate``, robots lined up at its start."""
        specs = [RobotSpec(f"robot{i + 1}", fidelity, seed=seed + i) for i in range(n_robots)]
        return cls(load_mine_arena(mine_dir), specs, config)

    @staticmethod
    def _check_specs(robots: Sequence[RobotSpec]) -> None:
        if not robots:
            raise UserError("a world needs at least one robot")
        names = [r.name for r in robots]
        for r in robots:
            if not _NAME.match(r.name):
                raise UserError(f"robot name {r.name!r}: use letters, digits and _ (it is a MuJoCo prefix)")
            if r.fidelity not in FIDELITIES:
                raise UserError(f"robot {r.name}: fidelity {r.fidelity!r} not one of {', '.join(FIDELITIES)}")
        if len(set(names)) != len(names):
            raise UserError(f"robot names must be unique, got {names}")

    def _check_config(self, model: RobotModel) -> None:
        """Settings the model's legs and motors cannot deliver."""
        gc, legs = self.config.gait, model.legs
        if gc.stand_height - legs.toe_radius > legs.reach:
            raise UserError(f"robot.gait.stand_height {gc.stand_height} m: out of reach of the "
                            f"{model.name}'s legs (at most {legs.reach + legs.toe_radius:.3f} m)")
        if self.config.dynamic.tau_ff_max > model.torque_limit:
            raise UserError(f"robot.dynamic.tau_ff_max {self.config.dynamic.tau_ff_max} N m: more than the "
                            f"{model.name}'s joint torque limit {model.torque_limit} N m")

    def _scene_contacts(self) -> None:
        """The scene owns the friction (mud is slippery), the toes own the contact softness.

        Scene geoms get contact priority 2 (their friction wins over the toes'); those left at
        MuJoCo's default softness get the toes' stiffer solref/solimp (a few mm of give).
        """
        m = self.model
        first = next(iter(self.robots_specs))
        toe = m.geom(f"{first}/{self.models[first].toes[0]}").id
        frame_bodies = {m.body(f"{name}/").id for name in self.robots_specs}
        in_robot = np.zeros(m.ngeom, dtype=bool)
        for g in range(m.ngeom):
            b = m.geom_bodyid[g]
            while b > 0 and b not in frame_bodies:
                b = m.body_parentid[b]
            in_robot[g] = b > 0
        scene = ~in_robot
        m.geom_priority[scene] = np.maximum(m.geom_priority[scene], 2)
        default = scene & np.all(np.isclose(m.geom_solref, [0.02, 1.0]), axis=1)
        m.geom_solref[default] = m.geom_solref[toe]
        m.geom_solimp[default] = m.geom_solimp[toe]

    def _fill_hfields(self, model: mujoco.MjModel) -> None:
        for name, samples in self.arena.heightfields.items():
            h = model.hfield(name)
            adr, n = int(h.adr[0]) if np.ndim(h.adr) else int(h.adr), int(h.nrow[0] * h.ncol[0])
            model.hfield_data[adr:adr + n] = samples.ravel()

    # ------------------------------------------------------------------ runtime
    @property
    def time(self) -> float:
        return float(self.data.time)

    def robot(self, name: str) -> SimRobot:
        try:
            return self.robots[name]
        except KeyError:
            raise KeyError(f"no robot {name!r}; robots: {', '.join(self.robots)}") from None

    def step(self, dt: float) -> None:
        """Advance the world by ``dt`` seconds (physics steps of ``physics_dt`` when any robot is dynamic)."""
        if not dt > 0:
            raise ValueError(f"step: dt must be positive, got {dt}")
        m, d = self.model, self.data
        if self.dynamic:
            cfg = self.config.dynamic
            n = max(1, int(round(dt / m.opt.timestep)))
            for _ in range(n):
                if self._phys_steps % cfg.control_every == 0:
                    solve = self._phys_steps % cfg.qp_every == 0
                    for r in self.dynamic:
                        r.control(m.opt.timestep * cfg.control_every, solve)
                mujoco.mj_step(m, d)
                self._phys_steps += 1
                for r in self.kinematic:
                    r.hold()
            if self.kinematic:
                for r in self.kinematic:
                    r.advance(dt)
        else:
            d.time += dt
            for r in self.kinematic:
                r.advance(dt)
        mujoco.mj_kinematics(m, d)
