"""Stance forces from a single-rigid-body balance QP (MIT Cheetah style), solved with OSQP.

The trunk is one rigid body; the stance toes push on it. Find the twelve toe
forces f that best produce the desired wrench (mass times desired acceleration
plus gravity, inertia times desired angular acceleration) inside friction
pyramids, normal-force bounds and the joint torque limits:

    min_f  (A f - b)^T S (A f - b) + alpha |f|^2
    s.t.   0 <= f_z,i <= c_i f_max,   |f_x,i|, |f_y,i| <= mu f_z,i,
           |J_i^T R^T f_i| <= tau_max

with A = [I ... I; [r_1]x ... [r_4]x] and c_i = 1 for stance toes, 0 for swing
toes. The sparsity is fixed, so OSQP factorises once and every solve only
updates numbers (warm-started).
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

GRAVITY = 9.81


def _skew(r: np.ndarray) -> np.ndarray:
    """(4, 3) vectors -> (4, 3, 3) cross-product matrices."""
    z = np.zeros(len(r))
    return np.stack([np.stack([z, -r[:, 2], r[:, 1]], -1),
                     np.stack([r[:, 2], z, -r[:, 0]], -1),
                     np.stack([-r[:, 1], r[:, 0], z], -1)], 1)


def _pattern_order(pattern: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of a pattern's entries in CSC storage order (column-major)."""
    cols, rows = np.nonzero(pattern.T)
    return rows, cols


class BalanceQP:
    def __init__(self, mu: float, fz_max: float, tau_max: float,
                 weights: tuple[float, ...] = (10, 10, 10, 20, 20, 10), alpha: float = 1e-4):
        self.mu, self.fz_max, self.tau_max, self.alpha = mu, fz_max, tau_max, alpha
        self.S = np.diag(weights).astype(float)
        # constraint rows: 4 fz bounds, 16 friction-pyramid faces, 12 joint torques
        C = np.zeros((32, 12))
        for i in range(4):
            x, y, z = 3 * i, 3 * i + 1, 3 * i + 2
            C[i, z] = 1.0
            for k, (col, sgn) in enumerate(((x, 1), (x, -1), (y, 1), (y, -1))):
                C[4 + 4 * i + k, col] = sgn
                C[4 + 4 * i + k, z] = -mu
        self.C = C
        pattern = C != 0
        for i in range(4):
            pattern[20 + 3 * i:23 + 3 * i, 3 * i:3 * i + 3] = True
        self._a_order = _pattern_order(pattern)
        self.lower = np.concatenate([np.zeros(4), np.full(16, -np.inf), np.full(12, -tau_max)])
        self.upper = np.concatenate([np.full(4, fz_max), np.zeros(16), np.full(12, tau_max)])
        p_pattern = np.triu(np.ones((12, 12), dtype=bool))
        self._p_order = _pattern_order(p_pattern)
        A0 = sp.csc_matrix((np.ones(len(self._a_order[0])), self._a_order), shape=C.shape)
        P0 = sp.csc_matrix((np.ones(len(self._p_order[0])), self._p_order), shape=(12, 12))
        self.prob = osqp.OSQP()
        self.prob.setup(P=P0, q=np.zeros(12), A=A0, l=self.lower, u=self.upper, verbose=False,
                        eps_abs=1e-4, eps_rel=1e-4, max_iter=200, polishing=False, warm_starting=True,
                        adaptive_rho=True)
        self.last = np.zeros(12)

    def solve(self, r: np.ndarray, wrench: np.ndarray, contact: np.ndarray,
              torque_map: np.ndarray | None = None) -> np.ndarray:
        """Toe forces (4, 3), world frame, acting on the robot.

        r: toe positions relative to the centre of mass (4, 3, world axes);
        wrench: desired total force and moment about the CoM (6,);
        contact: (4,) bool, toes allowed to push;
        torque_map: (4, 3, 3) joint torques per unit world force at each toe
        (tau_i = torque_map[i] @ f_i, i.e. -J_i^T R^T); None = no torque limits.
        """
        A = np.zeros((6, 12))
        A[:3] = np.tile(np.eye(3), 4)
        A[3:] = _skew(r).transpose(1, 0, 2).reshape(3, 12)
        H = 2 * (A.T @ self.S @ A) + 2 * self.alpha * np.eye(12)
        g = -2 * A.T @ self.S @ wrench
        C = self.C.copy()
        if torque_map is not None:
            for i in range(4):
                C[20 + 3 * i:23 + 3 * i, 3 * i:3 * i + 3] = torque_map[i]
        upper = self.upper.copy()
        upper[:4] = self.fz_max * contact
        self.prob.update(Px=H[self._p_order], q=g, Ax=C[self._a_order], u=upper)
        res = self.prob.solve(raise_error=False)
        f = res.x
        if f is None or not np.all(np.isfinite(f)):
            f = self.last
        f = np.where(np.repeat(contact, 3), f, 0.0)
        self.last = f
        return f.reshape(4, 3)
