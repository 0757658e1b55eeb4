"""Dynamic fidelity: MuJoCo physics and a trot controller that really walks.

Layers, fastest first:
- joint impedance (kp, kd, feed-forward torque) inside the MuJoCo actuators,
  every physics step (500 Hz at 2 ms), as on the Vision 60's motor drivers;
- leg control every ``control_every`` steps: trot schedule, Raibert footholds on
  the terrain under the foot (rays against the static scene), swing curves,
  inverse kinematics, stance feed-forward torques tau = -J^T f;
- the balance QP (:mod:`minequad.robot.balance`) every ``qp_every`` steps;
- the outer twist loop: integral action on the measured body twist.
"""

from __future__ import annotations

import logging

import numpy as np

from minequad.geometry import quat_to_matrix, wrap_angle
from minequad.messages import Mode
from minequad.robot import gait as G
from minequad.robot import kinematics as K
from minequad.robot.balance import GRAVITY, BalanceQP
from minequad.robot.base import SimRobot, rpy_matrix

log = logging.getLogger(__name__)

ROLL_FOLLOW = 0.0  # fraction of the ground's side slope the trunk follows (0: keep it level sideways)


def _rot_error(R_des: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Axis-angle of R_des R^T (world frame), small-angle safe."""
    E = R_des @ R.T
    c = np.clip((np.trace(E) - 1) / 2, -1.0, 1.0)
    v = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]]) / 2
    s = np.linalg.norm(v)
    if s < 1e-9:
        return v
    return v * np.arctan2(s, c) / s


class DynamicRobot(SimRobot):
    fidelity = "dynamic"

    def __init__(self, world, name, cfg, seed, model):
        super().__init__(world, name, cfg, seed, model)
        dc = cfg.dynamic
        self.qp = BalanceQP(dc.mu, dc.fz_max, dc.tau_ff_max)
        m = world.model
        self.inertia = np.diag(m.body_inertia[self.trunk_body]) + np.diag(model.leg_inertia)  # legs
        self.kp_pos, self.kd_vel = np.array(dc.kp_pos), np.array(dc.kd_vel)
        self.kp_rot, self.kd_rot = np.array(dc.kp_rot), np.array(dc.kd_rot)
        self.forces = np.zeros((4, 3))
        self.tau_ff = np.zeros(12)
        self.q_des = np.zeros(12)

    # ------------------------------------------------------------------ setup
    def reset(self) -> None:
        d = self.world.data
        p, R = self._pose()
        self.feet = self._feet_world(p, R)  # stance anchors / swing state, world
        self.lift = self.feet.copy()
        self.foothold = self.feet.copy()
        self.ground_z = self.feet[:, 2] - self.legs.toe_radius
        self.foothold_ground = self.ground_z.copy()
        self.stance = np.ones(4, dtype=bool)
        self.gait_t = 0.0
        self.walking = False
        self.height_des = self.cfg.gait.stand_height
        self.yaw_des = float(np.arctan2(R[1, 0], R[0, 0]))
        self.v_corr = np.zeros(3)
        self.q_des = d.qpos[self.jq].copy()
        self.recovery = 0.0  # > 0 while folding the legs before standing up from a fall
        self.twist_filt = np.zeros(3)
        self.plane_filt = np.array([self.ground_z.mean(), 0.0, 0.0])  # ground z, pitch, roll to follow
        self.hold_xy: np.ndarray | None = None
        self._cmd_prev = np.zeros(3)

    def _pose(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.world.data
        return d.qpos[self.qadr:self.qadr + 3].copy(), quat_to_matrix(d.qpos[self.qadr + 3:self.qadr + 7])

    def _feet_world(self, p: np.ndarray, R: np.ndarray) -> np.ndarray:
        q = self.world.data.qpos[self.jq].reshape(4, 3)
        return p + K.forward(self.legs, q) @ R.T

    def _on_mode(self, mode: Mode) -> None:
        if self.fallen:
            self._try_recover()

    def _try_recover(self) -> None:
        p, R = self._pose()
        tilt = np.degrees(np.arccos(np.clip(R[2, 2], -1, 1)))
        if tilt > 40.0:
            log.warning("%s: lies on its side (tilt %.0f deg); it cannot right itself", self.name, tilt)
            return
        self.recovery = 0.8
        self.fallen = False
        self._fall_timer = 0.0

    # ------------------------------------------------------------------ control loop
    def control(self, dt: float, solve_qp: bool) -> None:
        cfg, gc = self.cfg, self.cfg.gait
        d = self.world.data
        p, R = self._pose()
        v = d.qvel[self.vadr:self.vadr + 3]
        w_b = d.qvel[self.vadr + 3:self.vadr + 6]
        q = d.qpos[self.jq]
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
        cy, sy = np.cos(yaw), np.sin(yaw)
        Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        # measured twist in the heading frame, filtered over about half a gait cycle
        meas = np.array([*(Rz.T @ v)[:2], (R @ w_b)[2]])
        a = min(1.0, dt / 0.2)
        self.twist_filt += a * (meas - self.twist_filt)
        self._twist_meas = self.twist_filt
        ground = self.world.ground.height(p[0], p[1], p[2] + 0.3)
        height = p[2] - ground if np.isfinite(ground) else np.inf
        if not self.fallen and self.recovery <= 0:
            self._check_fall(dt, R, height)
        if self.fallen:
            self._limp()
            return
        if self.recovery > 0:  # fold legs under the trunk, then stand from there
            self.recovery -= dt
            dc = cfg.dynamic
            self._joint_targets(self.q_sit, np.zeros(12), dc.kp_sit, dc.kd_sit, np.zeros(12), dt)
            if self.recovery <= 0:
                self.feet = self._feet_world(p, R)
                self.ground_z = self.feet[:, 2] - self.legs.toe_radius
                self.foothold_ground = self.ground_z.copy()
                self.plane_filt = np.array([self.ground_z.mean(), 0.0, 0.0])
                self.height_des = max(height, 0.15)
                self.yaw_des = yaw
                self.walking = False
                self.stance[:] = True
                self.hold_xy = None
            return

        # --- command, mode and gait state
        cmd = self._smooth_command(dt)
        sitting = self.mode in (Mode.SIT, Mode.ESTOP)
        want_walk = self.mode == Mode.WALK and abs(self.height_des - gc.stand_height) < 0.02
        if want_walk and not self.walking:
            self.walking, self.gait_t = True, 0.0
        if self.walking:
            prev = self.gait_t
            self.gait_t += dt
            if not want_walk:  # stop when a diagonal pair touches down (all four toes down)
                half = gc.period / 2
                if np.floor(self.gait_t / half) != np.floor(prev / half):
                    self.walking = False
        target_h = gc.sit_height if sitting else gc.stand_height
        if not self.walking:
            ramp = gc.estop_ramp if self.mode == Mode.ESTOP else gc.mode_ramp
            step = (gc.stand_height - gc.sit_height) / ramp * dt
            self.height_des += np.clip(target_h - self.height_des, -step, step)

        # --- outer loop on the measured twist (integrates only once the smoothed command has settled)
        t = self._target
        settled = np.abs(np.array([t.vx, t.vy, t.wz]) - cmd) < 1e-6
        if self.walking and not cfg.dynamic.open_loop:
            err = (cmd - self.twist_filt) * settled
            lim = 0.3
            self.v_corr = np.clip(self.v_corr + cfg.dynamic.twist_ki * err * dt, -lim, lim)
        elif not self.walking:
            self.v_corr *= 0.98
        v_cmd = cmd + (self.v_corr if self.walking else 0.0)
        v_des = Rz @ np.array([v_cmd[0], v_cmd[1], 0.0])
        a_ff = Rz @ np.array([*(cmd[:2] - self._cmd_prev[:2]) / dt, 0.0])  # the smoothing's acceleration
        self._cmd_prev = cmd.copy()
        wz_des = float(v_cmd[2])
        self.yaw_des += wz_des * dt
        self.yaw_des = yaw + float(np.clip(wrap_angle(self.yaw_des - yaw), -0.3, 0.3))

        # --- ground plane from the footholds: trunk height and pitch follow the terrain
        gz = self.ground_z
        front, rear = gz[[0, 2]].mean(), gz[[1, 3]].mean()
        left, right = gz[[0, 1]].mean(), gz[[2, 3]].mean()
        # low-passed (~0.3 s): single footholds on ties or stones must not jerk the trunk about
        plane = np.array([gz.mean(), -np.arctan2(front - rear, 2 * self.legs.abduction_pos[0, 0]),
                          ROLL_FOLLOW * np.arctan2(left - right, 2 * self.legs.hip_pos[0, 1])])
        self.plane_filt += min(1.0, dt / 0.3) * (plane - self.plane_filt)
        pitch_des = float(np.clip(self.plane_filt[1], -0.35, 0.35))
        roll_des = float(np.clip(self.plane_filt[2], -0.2, 0.2))
        z_des = self.plane_filt[0] + self.height_des / np.cos(pitch_des)
        R_des = rpy_matrix(roll_des, pitch_des, self.yaw_des)
        if self.walking or self.hold_xy is None:  # standing still: hold the spot instead of creeping
            self.hold_xy = p[:2].copy()
        p_des = np.array([*self.hold_xy, z_des]) if not self.walking else np.array([p[0], p[1], z_des])

        # --- gait schedule and footholds
        if self.walking:
            phase = G.leg_phases(self.gait_t, gc.period)
            stance = phase < gc.duty
            s = G.swing_progress(phase, gc.duty)
        else:
            stance = np.ones(4, dtype=bool)
            s = np.zeros(4)
        feet_now = self._feet_world(p, R)
        if not self.walking:  # all toes down: they are the ground estimate
            self.ground_z = feet_now[:, 2] - self.legs.toe_radius
        lifted = self.stance & ~stance
        landed = ~self.stance & stance
        if np.any(lifted):
            self.lift[lifted] = feet_now[lifted]
        if np.any(landed):  # proprioceptive terrain estimate: where the toes touched down
            self.feet[landed] = feet_now[landed]
            self.ground_z[landed] = feet_now[landed, 2] - self.legs.toe_radius
        self.stance = stance
        swing = ~stance
        t_stance = gc.period * gc.duty
        if np.any(swing):
            t_rem = (1.0 - s[swing]) * gc.period * (1 - gc.duty)
            hips_b = self.legs.hip_pos[swing]
            ang = wz_des * (t_rem + 0.5 * t_stance)
            ca, sa = np.cos(ang), np.sin(ang)
            hb = Rz @ hips_b.T  # hip offsets in world, yawed
            hx = ca * hb[0] - sa * hb[1]
            hy = sa * hb[0] + ca * hb[1]
            hip_xy = p[:2] + np.stack([hx, hy], 1) + v_des[:2] * t_rem[:, None]
            gain = 0.0 if cfg.dynamic.open_loop else gc.raibert_gain
            xy = G.raibert_foothold(hip_xy, v_des[:2], v[:2], wz_des, t_stance, self.height_des, gain)
            heading = Rz[:2, 0]
            z = np.empty(len(xy))
            for k in range(len(xy)):  # step over edges, not onto them
                xy[k], z[k] = G.choose_foothold(self.world.ground.height, xy[k], heading, p[2] + 0.3)
            z = np.where(np.isfinite(z), z, self.ground_z[swing])
            self.foothold_ground[swing] = z
            self.foothold[swing] = np.column_stack([xy, z + self.legs.toe_radius - 0.01])
            path = G.swing_point(self.lift[swing], self.foothold[swing], s[swing], gc.swing_height)
            self.feet[swing] = path

        # --- joint targets: stance toes held under the desired trunk pose, swing toes on their path
        targets_b = np.empty((4, 3))
        targets_b[stance] = (self.feet[stance] - p_des) @ R_des
        targets_b[swing] = (self.feet[swing] - p) @ R
        q_des = K.inverse(self.legs, targets_b).ravel()
        qd_des = np.zeros((4, 3))
        if np.any(stance):  # toes fixed in the world while the trunk moves at the desired twist
            J = K.jacobian(self.legs, q.reshape(4, 3))
            w_des_b = R.T @ np.array([0.0, 0.0, wz_des])
            rel = -(R.T @ v_des) - np.cross(w_des_b, targets_b[stance])
            qd_des[stance] = np.linalg.solve(J[stance], rel[..., None])[..., 0]

        # --- balance QP: desired wrench from a PD on the trunk state
        if solve_qp:
            kp = self.kp_pos if self.walking else np.maximum(self.kp_pos, [60.0, 60.0, 0.0])
            acc = kp * (p_des - p) + self.kd_vel * (v_des - v) + a_ff
            force = self.mass * (acc + np.array([0.0, 0.0, GRAVITY]))
            e_b = R.T @ _rot_error(R_des, R)
            alpha = self.kp_rot * e_b + self.kd_rot * (np.array([0.0, 0.0, wz_des]) @ R - w_b)
            torque = R @ (self.inertia @ alpha)
            com = d.subtree_com[self.frame_body]
            J = K.jacobian(self.legs, q.reshape(4, 3))
            tmap = -np.einsum("lji,kj->lik", J, R)  # tau_i = -J_i^T R^T f_i
            self.forces = self.qp.solve(feet_now - com, np.concatenate([force, torque]), stance, tmap)
            self.tau_ff = np.einsum("lij,lj->li", tmap, self.forces).ravel()
        kp = np.where(np.repeat(stance, 3), cfg.dynamic.kp_stance, cfg.dynamic.kp_swing)
        kd = np.where(np.repeat(stance, 3), cfg.dynamic.kd_stance, cfg.dynamic.kd_swing)
        tau = np.where(np.repeat(stance, 3), self.tau_ff, 0.0)
        self._joint_targets(q_des, qd_des.ravel(), kp, kd, tau, dt)

    def _joint_targets(self, q_des, qd_des, kp, kd, tau_ff, dt) -> None:
        """Write q_des, kp, kd and feed-forward into the joint impedance actuators (speed-capped)."""
        m, d = self.world.model, self.world.data
        vmax = self.cfg.limits.joint_speed
        q_des = self.q_des + np.clip(q_des - self.q_des, -vmax * dt, vmax * dt)
        qd_des = np.clip(qd_des, -vmax, vmax)
        self.q_des = q_des
        d.ctrl[self.act] = q_des
        m.actuator_gainprm[self.act, 0] = kp
        m.actuator_biasprm[self.act, 1] = -kp
        m.actuator_biasprm[self.act, 2] = -kd
        m.actuator_biasprm[self.act, 0] = tau_ff + kd * qd_des

    def _limp(self) -> None:
        d = self.world.data
        self.q_des = d.qpos[self.jq].copy()
        self._joint_targets(self.q_des, np.zeros(12), 5.0, 1.0, np.zeros(12), 1.0)
