"""Robot models: the MJCF, its sensor sites and cameras, leg geometry and limits, chosen by name.

dm_control-walker style: the :class:`~minequad.robot.world.World` attaches a model's MJCF under
each robot's name, and the robots and controllers take leg geometry, names and limits from its
:class:`RobotModel`, never from module constants. A second quadruped is one directory
``sim/<name>/`` with its MJCF plus one :class:`RobotModel` in :data:`MODELS`; a run picks it with
``robot.model`` (:class:`~minequad.robot.config.RobotConfig`) or per robot
(:class:`~minequad.robot.world.RobotSpec`). What the spec repeats from the MJCF (geometry, joint
ranges, torque limit, names) is checked against the compiled model (:meth:`RobotModel.check`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from minequad.errors import UserError
from minequad.resources import robot_model_dir
from minequad.robot.kinematics import LegGeometry

# joint axes the kinematics assume, per joint of a leg: abduction about x, hip and knee about y
_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0))


def _fmt(v) -> str:
    return "(" + ", ".join(f"{float(x):g}" for x in np.atleast_1d(v)) + ")"


def model_dir(name: str) -> Path:
    """Folder of a robot model's files (``<name>.xml``, ``scene.xml``)."""
    return robot_model_dir(name)


@dataclass(frozen=True)
class RobotModel:
    """One quadruped: its MJCF (no free joint: the world adds it) and what the code needs to know of it."""

    name: str
    mjcf: Path
    legs: LegGeometry
    leg_names: tuple[str, ...]  # front-left, rear-left, front-right, rear-right (the kinematics' order)
    joints: tuple[str, ...]  # per leg, abduction / hip / knee: MJCF joint and actuator ``{leg}_{joint}``
    joint_range: tuple[tuple[float, float], ...]  # rad, per joint of a leg, as the MJCF limits them
    torque_limit: float  # N m, every joint (the actuators' forcerange)
    sites: tuple[str, ...]  # sensor sites (x along the look direction)
    cameras: tuple[str, ...]  # MuJoCo cameras, each at the site of the same name
    headlight: str | None  # the spotlight the cameras see by
    trunk: str  # trunk body (the free joint's child)
    leg_bodies: tuple[str, ...]  # per leg: abduction, thigh and shank bodies ``{leg}_{part}``
    q_sit: tuple[float, float, float]  # rad, a folded leg (sitting down, standing up, lying fallen)
    leg_inertia: tuple[float, float, float]  # kg m^2 the legs add to the trunk's diagonal (balance QP)

    def __post_init__(self) -> None:
        if len(self.leg_names) != 4 or len(self.joints) != 3 or len(self.joint_range) != 3:
            raise ValueError(f"robot model {self.name}: four legs of three joints expected")
        if len(self.leg_bodies) != 3:
            raise ValueError(f"robot model {self.name}: three bodies per leg expected")
        if not set(self.cameras) <= set(self.sites):
            raise ValueError(f"robot model {self.name}: every camera needs a site of its name")

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The twelve joints in qpos order (leg by leg); actuators carry the same names."""
        return tuple(f"{leg}_{j}" for leg in self.leg_names for j in self.joints)

    @property
    def feet(self) -> tuple[str, ...]:
        """Toe-centre sites, leg order."""
        return tuple(f"{leg}_foot" for leg in self.leg_names)

    @property
    def toes(self) -> tuple[str, ...]:
        """Toe collision spheres, leg order."""
        return tuple(f"{leg}_toe" for leg in self.leg_names)

    def check(self, m: mujoco.MjModel, prefix: str = "") -> None:
        """Raise a UserError naming the MJCF where the compiled model ``m`` disagrees with this spec.

        ``prefix`` is the attachment's name prefix (``robot1/``) in a composed world.
        """
        problems: list[str] = []

        def find(kind: mujoco.mjtObj, name: str) -> int:
            i = mujoco.mj_name2id(m, kind, prefix + name)
            if i < 0:
                problems.append(f"no {kind.name.removeprefix('mjOBJ_').lower()} {name!r}")
            return i

        obj = mujoco.mjtObj
        for s in self.sites + self.feet:
            find(obj.mjOBJ_SITE, s)
        for c in self.cameras:
            find(obj.mjOBJ_CAMERA, c)
        if self.headlight is not None:
            find(obj.mjOBJ_LIGHT, self.headlight)
        find(obj.mjOBJ_BODY, self.trunk)
        lg = self.legs
        for i, leg in enumerate(self.leg_names):
            for j, joint in enumerate(self.joints):
                name = f"{leg}_{joint}"
                jid, aid = find(obj.mjOBJ_JOINT, name), find(obj.mjOBJ_ACTUATOR, name)
                if jid >= 0 and (m.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE
                                 or not np.allclose(m.jnt_axis[jid], _AXES[j])):
                    problems.append(f"joint {name}: a hinge about {_fmt(_AXES[j])} expected")
                if jid >= 0 and not np.allclose(m.jnt_range[jid], self.joint_range[j]):
                    problems.append(f"joint {name}: range {_fmt(m.jnt_range[jid])}, "
                                    f"spec {_fmt(self.joint_range[j])}")
                if aid >= 0 and not np.allclose(m.actuator_forcerange[aid], [-self.torque_limit,
                                                                            self.torque_limit]):
                    problems.append(f"actuator {name}: forcerange {_fmt(m.actuator_forcerange[aid])}, "
                                    f"spec +-{self.torque_limit:g}")
            hip, thigh, shank = (find(obj.mjOBJ_BODY, f"{leg}_{part}") for part in self.leg_bodies)
            foot, toe = find(obj.mjOBJ_SITE, self.feet[i]), find(obj.mjOBJ_GEOM, self.toes[i])
            expect = ((hip, m.body_pos, lg.abduction_pos[i], "abduction joint"),
                      (thigh, m.body_pos, [0.0, lg.side_offset[i], 0.0], "hip_offset"),
                      (shank, m.body_pos, [0.0, 0.0, -lg.thigh], "thigh"),
                      (foot, m.site_pos, [0.0, 0.0, -lg.shank], "shank"),
                      (toe, m.geom_size[:, :1], [lg.toe_radius], "toe_radius"))
            for k, table, want, what in expect:
                if k >= 0 and not np.allclose(table[k], want, atol=1e-9):
                    problems.append(f"leg {leg}: {what} is {_fmt(table[k])} in the MJCF, spec {_fmt(want)}")
        if problems:
            more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
            raise UserError(f"{self.mjcf}: robot model {self.name}: {'; '.join(problems[:3])}{more}")


VISION60 = RobotModel(
    name="vision60",
    mjcf=model_dir("vision60") / "vision60.xml",
    legs=LegGeometry(abduction=((0.3075, 0.1, 0.0), (-0.3075, 0.1, 0.0), (0.3075, -0.1, 0.0),
                                (-0.3075, -0.1, 0.0)),
                     hip_offset=0.12, thigh=0.34, shank=0.34, toe_radius=0.035, min_reach=0.12),
    leg_names=("FL", "RL", "FR", "RR"),
    joints=("abduction", "hip", "knee"),
    joint_range=((-0.7, 0.7), (-1.4, 2.9), (-2.95, -0.05)),
    torque_limit=87.5,
    sites=("lidar", "imu", "tof_left", "tof_right", "t265", "zed_left", "zed_right", "boson"),
    cameras=("zed_left", "zed_right", "boson"),
    headlight="headlight",
    trunk="trunk",
    leg_bodies=("hip", "thigh", "shank"),
    q_sit=(0.0, 1.35, -2.7),
    leg_inertia=(0.2, 0.3, 0.4),
)

MODELS: dict[str, RobotModel] = {"vision60": VISION60}


def robot_model(name: str) -> RobotModel:
    """The registered model called ``name``; a UserError listing the known ones otherwise."""
    try:
        return MODELS[name]
    except KeyError:
        raise UserError(f"unknown robot model {name!r} (known: {', '.join(MODELS)})") from None
