"""What every simulated robot offers, whatever its fidelity: the mainboard's interface.

``command(Twist)`` and ``set_mode(Mode)`` in; ``state()``, ``site_pose(name)``
and ``site_velocity(name)`` out. Subclasses (dynamic, kinematic) decide how the
trunk and legs move.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from minequad.geometry import matrix_to_quat, quat_to_matrix, se3_inverse
from minequad.messages import Mode, Pose, RobotState, Twist
from minequad.robot.config import RobotConfig
from minequad.robot.model import RobotModel

if TYPE_CHECKING:
    from minequad.robot.world import World

log = logging.getLogger(__name__)


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


class CommandError(ValueError):
    """A command the mainboard refuses (not a twist, not finite)."""


class SimRobot:
    """One quadruped of a ``RobotModel`` in a :class:`~minequad.robot.world.World`."""

    fidelity = "base"

    def __init__(self, world: World, name: str, cfg: RobotConfig, seed: int, model: RobotModel):
        self.world, self.name, self.cfg = world, name, cfg
        self.robot_model, self.legs = model, model.legs
        self.q_sit = np.tile(model.q_sit, 4)
        m = world.model
        model.check(m, prefix=f"{name}/")
        self.rng = np.random.default_rng(seed)
        frame = m.body(f"{name}/").id
        self.frame_body = frame
        self.trunk_body = m.body(f"{name}/{model.trunk}").id
        jnt = m.body_jntadr[frame]
        self.qadr = int(m.jnt_qposadr[jnt])  # free joint: qpos[qadr:qadr+7], qvel[vadr:vadr+6]
        self.vadr = int(m.jnt_dofadr[jnt])
        jq = [m.jnt_qposadr[m.joint(f"{name}/{j}").id] for j in model.joint_names]
        if jq != list(range(self.qadr + 7, self.qadr + 19)):
            raise RuntimeError(f"{name}: unexpected joint layout")
        self.jq = slice(self.qadr + 7, self.qadr + 19)
        self.jv = slice(self.vadr + 6, self.vadr + 18)
        act = [m.actuator(f"{name}/{j}").id for j in model.joint_names]
        if act != list(range(act[0], act[0] + 12)):
            raise RuntimeError(f"{name}: actuators not in joint order")
        self.act = slice(act[0], act[0] + 12)
        self.site_ids = {s: m.site(f"{name}/{s}").id for s in model.sites + model.feet}
        self.geom_ids = np.array([g for g in range(m.ngeom) if self._in_robot(m, m.geom_bodyid[g])])
        self.mass = float(m.body_subtreemass[frame])
        self.mode = Mode.STAND
        self.fallen = False
        self._target = Twist()  # clamped command
        self._smoothed = np.zeros(3)  # rate-limited command (vx, vy, wz)
        self._twist_meas = np.zeros(3)
        self._fall_timer = 0.0
        self._clamp_warned = False  # warn once per robot, then log clamping at debug level

    def _in_robot(self, m: mujoco.MjModel, body: int) -> bool:
        while body > 0:
            if body == self.frame_body:
                return True
            body = m.body_parentid[body]
        return False

    # ------------------------------------------------------------------ mainboard interface
    def command(self, twist: Twist) -> Twist:
        """Set the body-frame twist target; out-of-range parts are clamped. Returns what was accepted.

        Raises CommandError for anything that is not a finite :class:`Twist`.
        Ignored (returns a zero twist) while in ESTOP or not walking.
        """
        if not isinstance(twist, Twist):
            raise CommandError(f"{self.name}: command expects a Twist, got {type(twist).__name__}")
        v = np.array([twist.vx, twist.vy, twist.wz], dtype=float)
        if not np.all(np.isfinite(v)):
            raise CommandError(f"{self.name}: twist must be finite, got {twist}")
        lim = np.array([self.cfg.limits.vx, self.cfg.limits.vy, self.cfg.limits.wz])
        c = np.clip(v, -lim, lim)
        if np.any(c != v):
            say = log.debug if self._clamp_warned else log.warning
            say("%s: twist %s clamped to (%.2f, %.2f, %.2f) (limits vx %.1f, vy %.1f, wz %.1f)",
                self.name, tuple(map(float, v)), *c, *lim)
            self._clamp_warned = True
        if self.mode == Mode.ESTOP:
            log.debug("%s: ESTOP active, twist ignored", self.name)
            self._target = Twist()
            return self._target
        self._target = Twist(*map(float, c))
        return self._target

    def set_mode(self, mode: Mode) -> None:
        """SIT, STAND, WALK or ESTOP. ESTOP sits down and latches until another mode is set."""
        if not isinstance(mode, Mode):
            raise CommandError(f"{self.name}: mode must be a Mode, got {mode!r}")
        if mode == Mode.ESTOP:
            self._target = Twist()
        self.mode = mode
        self._on_mode(mode)

    def _on_mode(self, mode: Mode) -> None:
        """Fidelity-specific reaction to a mode change."""

    def state(self) -> RobotState:
        """Pose (ground truth), mode, fall flag and the measured body twist (low-passed, ~0.2 s)."""
        return RobotState(stamp=float(self.world.time), pose=self.body_pose(), mode=self.mode,
                          fallen=self.fallen, twist=Twist(*map(float, self._twist_meas)))

    def body_pose(self) -> Pose:
        d = self.world.data
        q = d.qpos[self.qadr + 3:self.qadr + 7]
        return Pose(d.qpos[self.qadr:self.qadr + 3].copy(), q / np.linalg.norm(q))

    def mounts(self, sites: tuple[str, ...] | None = None) -> dict[str, Pose]:
        """Body-from-site poses of ``sites`` (default: the model's sensor sites). Sensor sites sit on
        the trunk, so these do not change as the robot moves: they are its extrinsics."""
        inv_body = se3_inverse(self.body_pose().matrix())
        return {s: Pose.from_matrix(inv_body @ self.site_pose(s).matrix())
                for s in (self.robot_model.sites if sites is None else sites)}

    def site_pose(self, site: str) -> Pose:
        """World pose of a sensor site (``lidar``, ``imu``, ... or ``FL_foot``)."""
        sid = self._site(site)
        d = self.world.data
        return Pose(d.site_xpos[sid].copy(), matrix_to_quat(d.site_xmat[sid].reshape(3, 3)))

    def site_velocity(self, site: str) -> tuple[np.ndarray, np.ndarray]:
        """(linear, angular) velocity of a trunk-mounted site, world frame, from the trunk twist."""
        sid = self._site(site)
        d = self.world.data
        v = d.qvel[self.vadr:self.vadr + 3]
        R = quat_to_matrix(d.qpos[self.qadr + 3:self.qadr + 7])
        w = R @ d.qvel[self.vadr + 3:self.vadr + 6]  # free-joint angular velocity is in the body frame
        r = d.site_xpos[sid] - d.qpos[self.qadr:self.qadr + 3]
        return v + np.cross(w, r), w

    def camera_name(self, camera: str) -> str:
        """Full MuJoCo camera name, e.g. ``robot1/zed_left``."""
        cameras = self.robot_model.cameras
        if camera not in cameras:
            raise KeyError(f"unknown camera {camera!r}; known: {', '.join(cameras)}")
        return f"{self.name}/{camera}"

    def _site(self, site: str) -> int:
        try:
            return self.site_ids[site]
        except KeyError:
            raise KeyError(f"unknown site {site!r}; known: {', '.join(self.site_ids)}") from None

    # ------------------------------------------------------------------ shared helpers
    def _smooth_command(self, dt: float) -> np.ndarray:
        """Rate-limit the command towards the target (the mainboard never jumps)."""
        walking = self.mode == Mode.WALK and not self.fallen
        t = self._target
        goal = (t.vx, t.vy, t.wz) if walking else (0.0, 0.0, 0.0)
        lin, ang = self.cfg.limits.accel_xy * dt, self.cfg.limits.accel_wz * dt
        s = self._smoothed
        for i, lim in ((0, lin), (1, lin), (2, ang)):
            s[i] += min(lim, max(-lim, goal[i] - s[i]))
        return s

    def _check_fall(self, dt: float, R: np.ndarray, height: float) -> bool:
        f = self.cfg.fall
        tilt = np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))
        bad = tilt > f.tilt_deg or not (f.min_height <= height <= f.max_height)
        self._fall_timer = self._fall_timer + dt if bad else 0.0
        if not self.fallen and self._fall_timer >= f.hold:
            self.fallen = True
            log.warning("%s: fell (tilt %.0f deg, height %.2f m) at t=%.2f", self.name, tilt, height,
                        self.world.time)
        return self.fallen

    def advance(self, dt: float) -> None:  # kinematic robots move here; dynamic ones in control()
        """Move by ``dt`` without physics (kinematic fidelity only)."""

    def control(self, dt: float, solve_qp: bool) -> None:
        """Update actuator targets (dynamic fidelity only)."""
