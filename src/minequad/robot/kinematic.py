"""Kinematic fidelity: the same interface, no physics, for fast mission runs.

The trunk follows the commanded twist through a first-order lag with
acceleration limits and slip noise. Its height, roll and pitch come from the
ground under the four feet (rays against the static scene), the legs animate
with the trot schedule and inverse kinematics of the dynamic controller (so
the sensors bob and sway), and MuJoCo's collision detection on the trunk and
payload boxes rejects any motion into rock (sliding along it where it can).
A foot over a hole or ground steeper than ``max_slope_deg`` topples it.
"""

from __future__ import annotations

import logging
import math

import mujoco
import numpy as np

from minequad.geometry import quat_to_matrix
from minequad.messages import Mode
from minequad.robot import gait as G
from minequad.robot import kinematics as K
from minequad.robot.base import SimRobot, rpy_matrix

log = logging.getLogger(__name__)

PENETRATION = 0.005  # m of trunk-in-rock tolerated (contact solver margin)


class KinematicRobot(SimRobot):
    fidelity = "kinematic"

    def __init__(self, world, name, cfg, seed, model):
        super().__init__(world, name, cfg, seed, model)
        self._hips_xy = self.legs.hip_pos[:, :2].copy()
        self.hips = [tuple(map(float, h)) for h in self._hips_xy]  # hip xy, trunk frame: where it stands
        self._hips_h = np.column_stack([self._hips_xy, np.zeros(4)])
        self._plane_fit = np.linalg.pinv(np.column_stack([np.ones(4), self._hips_xy]))  # least squares, hips

    def place(self, x: float, y: float, yaw: float, floor_z: float) -> None:
        """Stand at (x, y, yaw) over a floor at ``floor_z`` at once (simulator tools: training views);
        whatever happened at the last pose, a fall included, is over."""
        q = self.world.data.qpos
        q[self.qadr:self.qadr + 3] = (x, y, floor_z + self.cfg.gait.stand_height)
        q[self.qadr + 3:self.qadr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        mujoco.mj_forward(self.world.model, self.world.data)
        self.fallen = False
        self._fallen_pose = None
        self.reset()

    def reset(self) -> None:
        m, d = self.world.model, self.world.data
        p, R = d.qpos[self.qadr:self.qadr + 3].copy(), quat_to_matrix(d.qpos[self.qadr + 3:self.qadr + 7])
        self.xy = p[:2].copy()
        self.yaw = float(np.arctan2(R[1, 0], R[0, 0]))
        self.v = np.zeros(3)
        # relative vx, relative vy, yaw-rate slip: a Gauss-Markov state and its low-passed copy
        self._slip_gm, self._slip = np.zeros(3), np.zeros(3)
        self.gait_t = 0.0
        self.height = self.cfg.gait.stand_height
        self.roll = self.pitch = 0.0
        self.plane = np.array([p[2] - self.height, 0.0, 0.0])  # ground: z = c0 + gx fwd + gy left
        self.z = p[2]
        # legs carry no collision in this fidelity: the trunk and payload are what rock stops
        body_of = m.geom_bodyid[self.geom_ids]
        legs = self.geom_ids[body_of != self.trunk_body]
        m.geom_contype[legs] = 0
        m.geom_conaffinity[legs] = 0
        self.check_geoms = self.geom_ids[(body_of == self.trunk_body) & (m.geom_contype[self.geom_ids] != 0)]
        # trunks and payloads also accept contype 2, which every robot's collision geoms carry, so two
        # robots cannot walk through each other (a robot's own legs have no collision here)
        m.geom_conaffinity[self.check_geoms] |= 2
        m.body_conaffinity[self.trunk_body] |= 2  # the broad phase filters on the compiled body masks
        self._check_mask = np.zeros(m.ngeom, dtype=bool)
        self._check_mask[self.check_geoms] = True
        self._robot_mask = np.zeros(m.ngeom, dtype=bool)
        self._robot_mask[self.geom_ids] = True
        self._fallen_pose: tuple[np.ndarray, np.ndarray] | None = None
        self._tolerance = PENETRATION  # trunk-in-rock accepted in a step (more only while working out of it)
        self._qpos, self._qvel, self._quat = np.zeros(19), np.zeros(18), np.zeros(4)
        self._write(p, R, d.qpos[self.jq].copy(), np.zeros(3), np.zeros(3))

    # ------------------------------------------------------------------ interface hooks
    def _on_mode(self, mode: Mode) -> None:
        if self.fallen and mode != Mode.ESTOP:
            plane, ok = self._ground(self.xy, self.yaw)
            if ok == "ok":
                self.fallen = False
                self._fallen_pose = None
                self.plane = plane
                self.height = self.cfg.gait.sit_height
                log.info("%s: stood up", self.name)
            else:
                log.warning("%s: cannot stand up here (%s)", self.name, ok)

    def hold(self) -> None:
        """Re-impose the kinematic pose after a physics step (worlds that mix fidelities)."""
        d = self.world.data
        d.qpos[self.qadr:self.qadr + 19] = self._qpos
        d.qvel[self.vadr:self.vadr + 18] = self._qvel

    def advance(self, dt: float) -> None:
        n = max(1, int(np.ceil(dt / self.cfg.kinematic.dt - 1e-9)))
        for _ in range(n):
            self._substep(dt / n)

    # ------------------------------------------------------------------ one step
    def _substep(self, h: float) -> None:
        kc, gc = self.cfg.kinematic, self.cfg.gait
        if self.fallen:
            self._lie()
            return
        cmd = self._smooth_command(h)
        self.v += (cmd - self.v) * (1.0 - math.exp(-h / kc.lag))
        vx, vy, wz = self.v
        # Toes slip: a Gauss-Markov process (exactly discretised) passed through a first-order
        # low-pass, so the slip is smooth and its statistics, and the accelerations an IMU sees,
        # do not depend on how finely the world is stepped.
        a = math.exp(-h / kc.slip_tau)
        sigma = np.array([kc.slip_std, kc.slip_std, kc.yaw_slip_std])
        self._slip_gm = a * self._slip_gm + sigma * math.sqrt(1.0 - a * a) * self.rng.standard_normal(3)
        self._slip += (self._slip_gm - self._slip) * (1.0 - math.exp(-h / kc.slip_smooth))
        if abs(vx) + abs(vy) + 0.3 * abs(wz) > 1e-3:  # never exactly the commanded twist
            vx, vy = vx * (1.0 + self._slip[0]), vy * (1.0 + self._slip[1])
            wz += self._slip[2]
        v_act = (vx, vy, wz)
        yaw = self.yaw + wz * h
        ym = 0.5 * (self.yaw + yaw)
        c, s = math.cos(ym), math.sin(ym)
        delta = np.array([h * (c * vx - s * vy), h * (s * vx + c * vy)])

        sitting = self.mode in (Mode.SIT, Mode.ESTOP)
        target_h = gc.sit_height if sitting else gc.stand_height
        ramp = gc.estop_ramp if self.mode == Mode.ESTOP else gc.mode_ramp
        step = (gc.stand_height - gc.sit_height) / ramp * h
        self.height += min(step, max(-step, target_h - self.height))
        walking = self.mode == Mode.WALK and abs(self.height - gc.stand_height) < 0.02
        if walking:
            self.gait_t += h

        ok = False
        for attempt in range(3):
            if attempt == 2:  # a trunk corner still on the rock: slide without turning into it
                yaw = self.yaw
            xy = self.xy + delta
            plane, verdict = self._ground(xy, yaw)
            if verdict not in ("ok", "blocked"):
                self._fall(xy, yaw, verdict)
                return
            if verdict == "blocked":  # a ledge taller than a step: no way on
                break
            p, R, q = self._pose(xy, yaw, plane, walking, v_act)
            self._write_pose(p, R, q)
            normal, depth = self._penetration()
            if depth <= self._tolerance:
                ok = True
                # in the rock already (see below): from here on no deeper than this, so it works its way out
                self._tolerance = max(PENETRATION, depth)
                break
            # slide along the rock: drop the part of the motion that goes into it, and step off it by what
            # the turn (a corner swinging into the wall) pressed in beyond that, as contact would push
            n = normal[:2] / max(float(np.hypot(normal[0], normal[1])), 1e-9)
            into = -min(0.0, float(delta @ n))
            delta = delta + into * n + max(0.0, depth - into - self._tolerance + 1e-4) * n
        if not ok:  # stay where we were; the twist dies on the rock
            xy, yaw = self.xy, self.yaw
            plane, _ = self._ground(xy, yaw)
            p, R, q = self._pose(xy, yaw, plane, walking, (0.0, 0.0, 0.0))
            self.v[:] = 0.0
            self._write_pose(p, R, q)
            # Standing still still bobs and tilts with the gait and the ground, and can press a trunk
            # corner into the rock beside it; then every step would be refused and the robot would stand
            # there for good (a contact solver would push it out). Allow what it is in, never deeper.
            self._tolerance = max(PENETRATION, self._penetration()[1])
        ax, ay, aw = (xy[0] - self.xy[0]) / h, (xy[1] - self.xy[1]) / h, (yaw - self.yaw) / h
        cy, sy = math.cos(yaw), math.sin(yaw)
        self._twist_meas = np.array([cy * ax + sy * ay, -sy * ax + cy * ay, aw])
        self.xy, self.yaw, self.plane = xy, yaw, plane
        self._qvel[:3] = (ax, ay, (p[2] - self.z) / h)
        self._qvel[3:6] = R[2] * aw  # world yaw rate in the trunk frame: R^T (0, 0, w)
        self.z = p[2]
        self.world.data.qvel[self.vadr:self.vadr + 18] = self._qvel

    def _ground(self, xy: np.ndarray, yaw: float) -> tuple[np.ndarray, str]:
        """Ground plane under the four hips at (xy, yaw), and whether the robot can stand there.

        The plane is z = c0 + gx * forward + gy * left in the heading frame (gx, gy: slopes).
        """
        kc = self.cfg.kinematic
        c, s = math.cos(yaw), math.sin(yaw)
        ground, z_from = self.world.ground, self.z + 0.3
        x0, y0 = float(xy[0]), float(xy[1])
        feet = [(x0 + c * hx - s * hy, y0 + s * hx + c * hy) for hx, hy in self.hips]
        z = [ground.height(fx, fy, z_from) for fx, fy in feet]
        self._last_feet, self._last_z = np.array(feet), z
        if any(math.isnan(v) for v in z):
            return self.plane, "no ground under a foot (hole)"
        lo, a, b, hi = sorted(z)
        med = 0.5 * (a + b)
        if hi - med > kc.max_step:
            return self.plane, "blocked"
        if med - lo > kc.max_step:
            return self.plane, f"a foot dropped {med - lo:.2f} m"
        plane = self._plane_fit @ np.array(z)
        slope = np.degrees(np.arctan(np.hypot(plane[1], plane[2])))
        if slope > kc.max_slope_deg:
            return plane, f"ground too steep ({slope:.0f} deg)"
        return plane, "ok"

    def _pose(self, xy, yaw, plane, walking, v_act) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Trunk pose on the ground plane and leg joint angles for the trot at this instant."""
        gc = self.cfg.gait
        gx, gy = float(plane[1]), float(plane[2])  # slope along the heading and to the left
        pitch, roll = -math.atan(gx), math.atan(gy)
        z = float(plane[0]) + self.height * math.sqrt(1.0 + gx * gx + gy * gy)
        if walking:  # trot bob (twice per cycle) and sway (once per cycle)
            ph = 2 * math.pi * self.gait_t / gc.period
            act = min(1.0, 0.3 + math.hypot(v_act[0], v_act[1]) / 0.5)
            z += 0.008 * act * math.cos(2 * ph)
            roll += 0.012 * act * math.sin(ph)
        Rrp = rpy_matrix(roll, pitch, 0.0)
        cy, sy = math.cos(yaw), math.sin(yaw)
        R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ Rrp
        p = np.array([xy[0], xy[1], z])
        # toes in the heading frame: stance toes sweep back under the hip at the trunk's velocity,
        # swing toes return along an arc (same trot schedule and IK as the dynamic controller)
        feet = self._hips_h.copy()
        if walking:
            t_st = gc.period * gc.duty
            phase = G.leg_phases(self.gait_t, gc.period)
            stance = phase < gc.duty
            sp = G.swing_progress(phase, gc.duty)
            u = np.where(stance, 0.5 - phase / gc.duty, G.smoothstep(sp) - 0.5)
            # toe velocity relative to the trunk: v + w x hip
            rel_x = v_act[0] - v_act[2] * self._hips_xy[:, 1]
            rel_y = v_act[1] + v_act[2] * self._hips_xy[:, 0]
            feet[:, 0] += u * rel_x * t_st
            feet[:, 1] += u * rel_y * t_st
            lift = np.where(stance, 0.0, gc.swing_height * np.sin(np.pi * sp))
        else:
            lift = 0.0
        feet[:, 2] = feet[:, 0] * gx + feet[:, 1] * gy + (plane[0] + self.legs.toe_radius - z) + lift
        q = K.inverse(self.legs, feet @ Rrp).ravel()  # heading frame -> trunk frame: undo roll and pitch only
        return p, R, q

    def _penetration(self) -> tuple[np.ndarray | None, float]:
        """Contact normal and depth (m) of the deepest trunk/payload penetration into the scene; (None, 0)
        when the trunk touches nothing."""
        m, d = self.world.model, self.world.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if d.ncon == 0:
            return None, 0.0
        con = d.contact
        g1, g2, dist = con.geom1, con.geom2, con.dist
        mine1, mine2 = self._check_mask[g1], self._check_mask[g2]
        other1, other2 = self._robot_mask[g1], self._robot_mask[g2]
        hit = ((mine1 & ~other2) | (mine2 & ~other1)) & (dist < 0.0)
        if not np.any(hit):
            return None, 0.0
        k = int(np.flatnonzero(hit)[np.argmin(dist[hit])])
        n = con.frame[k, :3].copy()  # from geom1 to geom2: make it point from the rock to the robot
        return (n if mine2[k] else -n), float(-dist[k])

    def _write_pose(self, p, R, q) -> None:
        d = self.world.data
        qpos = self._qpos
        qpos[:3] = p
        mujoco.mju_mat2Quat(self._quat, R.ravel())
        qpos[3:7] = self._quat
        qpos[7:] = q
        d.qpos[self.qadr:self.qadr + 19] = qpos
        d.ctrl[self.act] = q

    def _write(self, p, R, q, v_world, w_body) -> None:
        self._write_pose(p, R, q)
        self._qvel[:3], self._qvel[3:6], self._qvel[6:] = v_world, w_body, 0.0
        self.world.data.qvel[self.vadr:self.vadr + 18] = self._qvel

    def _fall(self, xy: np.ndarray, yaw: float, why: str) -> None:
        self.fallen = True
        self.v[:] = 0.0
        self._twist_meas = np.zeros(3)
        log.warning("%s: fell at (%.2f, %.2f): %s", self.name, xy[0], xy[1], why)
        # topple onto the side towards the lowest foot: into the hole, down the slope
        feet, z = self._last_feet, np.array(self._last_z)
        k = int(np.nanargmin(z)) if np.isfinite(z).any() else 0
        out = feet[k] - xy
        xy = feet[k] + 0.4 * out / max(float(np.hypot(*out)), 1e-9)  # tumbles over that edge
        ground = self.world.ground.height(xy[0], xy[1], self.z + 0.3)
        if not np.isfinite(ground):  # nothing below within reach of a ray: a shaft
            ground = float(np.nanmin(z)) if np.isfinite(z).any() else self.z - self.height - 1.0
        p = np.array([xy[0], xy[1], ground + self.legs.hip_offset + 0.05])
        R = rpy_matrix(1.45, 0.0, yaw)
        self.xy, self.yaw = xy.copy(), yaw
        self._fallen_pose = (p, R)
        self._write(p, R, self.q_sit.copy(), np.zeros(3), np.zeros(3))

    def _lie(self) -> None:
        if self._fallen_pose is not None:
            p, R = self._fallen_pose
            self._write(p, R, self.q_sit.copy(), np.zeros(3), np.zeros(3))
