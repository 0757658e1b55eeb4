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

import mujoco
import numpy as np

from minequad.messages import Mode
from minequad.robot import gait as G
from minequad.robot import kinematics as K
from minequad.robot.base import SimRobot, mat_to_quat, quat_to_mat, rpy_matrix
from minequad.robot.dynamic import Q_SIT

log = logging.getLogger(__name__)

PENETRATION = 0.005  # m of trunk-in-rock tolerated (contact solver margin)


class KinematicRobot(SimRobot):
    fidelity = "kinematic"

    def reset(self) -> None:
        m, d = self.world.model, self.world.data
        p, R = d.qpos[self.qadr:self.qadr + 3].copy(), quat_to_mat(d.qpos[self.qadr + 3:self.qadr + 7])
        self.xy = p[:2].copy()
        self.yaw = float(np.arctan2(R[1, 0], R[0, 0]))
        self.v = np.zeros(3)
        self.gait_t = 0.0
        self.height = self.cfg.gait.stand_height
        self.roll = self.pitch = 0.0
        self.plane = np.array([p[2] - self.height, 0.0, 0.0])  # ground z = c0 + cx dx + cy dy about xy
        self.z = p[2]
        self.stance = np.ones(4, dtype=bool)
        # legs carry no collision in this fidelity: the trunk and payload are what rock stops
        body_of = m.geom_bodyid[self.geom_ids]
        legs = self.geom_ids[body_of != self.trunk_body]
        m.geom_contype[legs] = 0
        m.geom_conaffinity[legs] = 0
        self.check_geoms = self.geom_ids[(body_of == self.trunk_body) & (m.geom_contype[self.geom_ids] != 0)]
        self._check_mask = np.zeros(m.ngeom, dtype=bool)
        self._check_mask[self.check_geoms] = True
        self._robot_mask = np.zeros(m.ngeom, dtype=bool)
        self._robot_mask[self.geom_ids] = True
        self.feet = p + K.forward(d.qpos[self.jq].reshape(4, 3)) @ R.T
        self.lift = self.feet.copy()
        self._fallen_pose: tuple[np.ndarray, np.ndarray] | None = None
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
                self.stance[:] = True
                self.feet = self._plane_feet(self.xy, self.yaw, plane, self.height)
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
        self.v += (cmd - self.v) * (1.0 - np.exp(-h / kc.lag))
        moving = float(np.linalg.norm(self.v[:2]) + 0.3 * abs(self.v[2]))
        v_act = self.v.copy()
        if moving > 1e-3:  # toes slip: the achieved twist is never exactly the commanded one
            v_act[:2] *= 1.0 + kc.slip_std * self.rng.standard_normal(2)
            v_act[2] += kc.yaw_slip_std * self.rng.standard_normal()
        yaw = self.yaw + v_act[2] * h
        ym = 0.5 * (self.yaw + yaw)
        c, s = np.cos(ym), np.sin(ym)
        delta = h * np.array([c * v_act[0] - s * v_act[1], s * v_act[0] + c * v_act[1]])

        sitting = self.mode in (Mode.SIT, Mode.ESTOP)
        target_h = gc.sit_height if sitting else gc.stand_height
        step = (gc.stand_height - gc.sit_height) / gc.mode_ramp * h
        self.height += float(np.clip(target_h - self.height, -step, step))
        walking = self.mode == Mode.WALK and abs(self.height - gc.stand_height) < 0.02
        if walking:
            self.gait_t += h

        for attempt in range(2):
            xy = self.xy + delta
            plane, verdict = self._ground(xy, yaw)
            if verdict == "blocked":
                ok = False
            elif verdict != "ok":
                self._fall(xy, yaw, verdict)
                return
            else:
                p, R, q = self._pose(xy, yaw, plane, walking, v_act)
                self._write(p, R, q, np.zeros(3), np.zeros(3))
                normal = self._penetration()
                ok = normal is None
            if ok:
                break
            if attempt == 0 and verdict == "ok":  # slide along the rock
                n = normal[:2] / max(np.linalg.norm(normal[:2]), 1e-9)
                delta = delta - min(0.0, float(delta @ n)) * n if n @ delta < 0 else delta - (delta @ n) * n
                continue
            delta = np.zeros(2)
            yaw = self.yaw
        if not ok:  # stay where we were; the twist dies on the rock
            xy, yaw = self.xy.copy(), self.yaw
            plane, _ = self._ground(xy, yaw)
            p, R, q = self._pose(xy, yaw, plane, walking, np.zeros(3))
            self.v[:] = 0.0
        achieved = np.array([*((xy - self.xy) / h), (yaw - self.yaw) / h])
        cy, sy = np.cos(yaw), np.sin(yaw)
        ax, ay = achieved[0], achieved[1]
        self._twist_meas = np.array([cy * ax + sy * ay, -sy * ax + cy * ay, achieved[2]])
        self.xy, self.yaw, self.plane = xy, yaw, plane
        v_world = np.array([*achieved[:2], (p[2] - self.z) / h])
        self.z = p[2]
        self._write(p, R, q, v_world, np.array([0.0, 0.0, achieved[2]]) @ R)
        self.world.data.time = self.world.time

    def _ground(self, xy: np.ndarray, yaw: float) -> tuple[np.ndarray, str]:
        """Ground plane under the four hips at (xy, yaw), and whether the robot can stand there."""
        kc = self.cfg.kinematic
        c, s = np.cos(yaw), np.sin(yaw)
        off = K.HIP_POS[:, :2] @ np.array([[c, s], [-s, c]])
        pts = xy + off
        z = self.world.ground.heights(pts, self.z + 0.3)
        if not np.all(np.isfinite(z)):
            return self.plane, "no ground under a foot (hole)"
        med = np.median(z)
        if np.any(z - med > kc.max_step):
            return self.plane, "blocked"
        if np.any(med - z > kc.max_step):
            return self.plane, f"a foot dropped {float(np.max(med - z)):.2f} m"
        A = np.column_stack([np.ones(4), off])
        plane = np.linalg.lstsq(A, z, rcond=None)[0]
        slope = np.degrees(np.arctan(np.hypot(plane[1], plane[2])))
        if slope > kc.max_slope_deg:
            return plane, f"ground too steep ({slope:.0f} deg)"
        return plane, "ok"

    def _plane_feet(self, xy: np.ndarray, yaw: float, plane: np.ndarray, height: float) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        off = K.HIP_POS[:, :2] @ np.array([[c, s], [-s, c]])
        return np.column_stack([xy + off, plane[0] + off @ plane[1:] + K.TOE_RADIUS])

    def _pose(self, xy, yaw, plane, walking, v_act) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        gc = self.cfg.gait
        c, s = np.cos(yaw), np.sin(yaw)
        gx = c * plane[1] + s * plane[2]  # slope along the heading and to the left
        gy = -s * plane[1] + c * plane[2]
        pitch, roll = -np.arctan(gx), np.arctan(gy)
        z = plane[0] + self.height / np.cos(np.arctan(np.hypot(gx, gy)))
        if walking:  # trot bob (twice per cycle) and sway (once per cycle)
            ph = 2 * np.pi * self.gait_t / gc.period
            act = min(1.0, 0.3 + float(np.linalg.norm(v_act[:2])) / 0.5)
            z += 0.008 * act * np.cos(2 * ph)
            roll += 0.012 * act * np.sin(ph)
        R = rpy_matrix(roll, pitch, yaw)
        p = np.array([xy[0], xy[1], z])
        # legs: stance toes stay put, swing toes follow the same curve as the dynamic controller
        if walking:
            phase = G.leg_phases(self.gait_t, gc.period)
            stance = phase < gc.duty
            sp = G.swing_progress(phase, gc.duty)
        else:
            stance, sp = np.ones(4, dtype=bool), np.zeros(4)
        lifted = self.stance & ~stance
        if np.any(lifted):
            self.lift[lifted] = self.feet[lifted]
        swing = ~stance
        if walking and np.any(swing):
            t_st = gc.period * gc.duty
            t_rem = (1 - sp[swing]) * gc.period * (1 - gc.duty)
            v_w = np.array([c * v_act[0] - s * v_act[1], s * v_act[0] + c * v_act[1]])
            hips = xy + K.HIP_POS[swing, :2] @ np.array([[c, s], [-s, c]])
            fxy = hips + v_w * (t_rem + 0.5 * t_st)[:, None]
            fz = plane[0] + (fxy - xy) @ plane[1:] + K.TOE_RADIUS
            self.feet[swing] = G.swing_point(self.lift[swing], np.column_stack([fxy, fz]), sp[swing],
                                             gc.swing_height)
        if not walking:  # settle the toes onto the plane under the hips
            self.feet = self._plane_feet(xy, yaw, plane, self.height)
        self.stance = stance
        q = K.inverse((self.feet - p) @ R).ravel()
        return p, R, q

    def _penetration(self) -> np.ndarray | None:
        """Contact normal of the deepest trunk/payload penetration into the scene, or None."""
        m, d = self.world.model, self.world.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if d.ncon == 0:
            return None
        con = d.contact
        g1, g2, dist = con.geom1, con.geom2, con.dist
        mine1, mine2 = self._check_mask[g1], self._check_mask[g2]
        other1, other2 = self._robot_mask[g1], self._robot_mask[g2]
        hit = ((mine1 & ~other2) | (mine2 & ~other1)) & (dist < -PENETRATION)
        if not np.any(hit):
            return None
        k = int(np.flatnonzero(hit)[np.argmin(dist[hit])])
        n = con.frame[k, :3].copy()  # from geom1 to geom2: make it point from the rock to the robot
        return n if mine2[k] else -n

    def _write(self, p, R, q, v_world, w_body) -> None:
        d = self.world.data
        self._qpos = np.concatenate([p, mat_to_quat(R), q])
        self._qvel = np.concatenate([v_world, w_body, np.zeros(12)])
        d.qpos[self.qadr:self.qadr + 19] = self._qpos
        d.qvel[self.vadr:self.vadr + 18] = self._qvel
        d.ctrl[self.act] = q

    def _fall(self, xy: np.ndarray, yaw: float, why: str) -> None:
        self.fallen = True
        self.v[:] = 0.0
        self._twist_meas = np.zeros(3)
        log.warning("%s: fell at (%.2f, %.2f): %s", self.name, xy[0], xy[1], why)
        # topple onto the side, sliding into the hole or down the slope if there is one
        z = self.world.ground.height(xy[0], xy[1], self.z + 0.3)
        if not np.isfinite(z):
            z = self.z - self.height - 0.5
        p = np.array([xy[0], xy[1], z + K.HIP_OFFSET + 0.05])
        R = rpy_matrix(1.45, 0.0, yaw)
        self.xy, self.yaw = xy.copy(), yaw
        self._fallen_pose = (p, R)
        self._write(p, R, Q_SIT.copy(), np.zeros(3), np.zeros(3))

    def _lie(self) -> None:
        if self._fallen_pose is not None:
            p, R = self._fallen_pose
            self._write(p, R, Q_SIT.copy(), np.zeros(3), np.zeros(3))
