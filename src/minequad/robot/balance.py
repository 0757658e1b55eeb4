"""Stance forces from a single-rigid-body balance QP (MIT Cheetah style), solved with OSQP.

The trunk is one rigid body; the stance toes push on it. Find the twelve toe
forces f that best produce the desired wrench (mass times desired acceleration
plus gravity, inertia times desired angular acceleration) inside friction
pyramids and normal-force bounds:

    min_f  (A f - b)^T S (A f - b) + alpha |f|^2
    s.t.   0 <= f_z,i <= c_i f_max,   |f_x,i|, |f_y,i| <= mu f_z,i

with A = [I ... I; [r_1]x ... [r_4]x] and c_i = 1 for stance toes, 0 for
swing toes. The sparsity is fixed, so OSQP factorises once and every solve only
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


class BalanceQP:
    def __init__(self, mu: float, fz_max: float, weights: tuple[float, ...] = (1, 1, 10, 20, 20, 10),
                 alpha: float = 1e-4):
        self.mu, self.fz_max, self.alpha = mu, fz_max, alpha
        self.S = np.diag(weights).astype(float)
        self.triu = np.triu_indices(12)
        # constraint rows per leg: fz bound, fx - mu fz, -fx - mu fz, fy - mu fz, -fy - mu fz
        C = np.zeros((20, 12))
        for i in range(4):
            x, y, z = 3 * i, 3 * i + 1, 3 * i + 2
            C[i, z] = 1.0
            for k, (col, sgn) in enumerate(((x, 1), (x, -1), (y, 1), (y, -1))):
                C[4 + 4 * i + k, col] = sgn
                C[4 + 4 * i + k, z] = -mu
        self.C = sp.csc_matrix(C)
        self.lower = np.concatenate([np.zeros(4), np.full(16, -np.inf)])
        self.upper = np.concatenate([np.full(4, fz_max), np.zeros(16)])
        P0 = sp.csc_matrix(np.triu(np.ones((12, 12))))
        self.prob = osqp.OSQP()
        self.prob.setup(P=P0, q=np.zeros(12), A=self.C, l=self.lower, u=self.upper, verbose=False,
                        eps_abs=1e-4, eps_rel=1e-4, max_iter=200, polishing=False, warm_starting=True,
                        adaptive_rho=True)
        # P0's CSC data follows column-major upper-triangle order
        rows, cols = np.nonzero(np.triu(np.ones((12, 12))).T)
        self._p_order = (cols, rows)  # (row, col) of each CSC entry
        self.last = np.zeros(12)

    def solve(self, r: np.ndarray, wrench: np.ndarray, contact: np.ndarray) -> np.ndarray:
        """Toe forces (4, 3), world frame, acting on the robot.

        r: toe positions relative to the centre of mass (4, 3, world axes);
        wrench: desired total force and moment about the CoM (6,);
        contact: (4,) bool, toes allowed to push.
        """
        A = np.zeros((6, 12))
        A[:3] = np.tile(np.eye(3), 4)
        A[3:] = _skew(r).transpose(1, 0, 2).reshape(3, 12)
        H = 2 * (A.T @ self.S @ A) + 2 * self.alpha * np.eye(12)
        g = -2 * A.T @ self.S @ wrench
        upper = self.upper.copy()
        upper[:4] = self.fz_max * contact
        self.prob.update(Px=H[self._p_order], q=g, u=upper)
        res = self.prob.solve()
        f = res.x
        if f is None or not np.all(np.isfinite(f)):
            f = self.last
        f = np.where(np.repeat(contact, 3), f, 0.0)
        self.last = f
        return f.reshape(4, 3)
