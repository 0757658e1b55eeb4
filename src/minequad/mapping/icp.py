"""Projective point-to-plane ICP of a sweep against a panoramic keyframe (frame-to-model).

Data association is projective (KinectFusion style, paper ref. [17]): each
sweep point, moved by the current estimate into the keyframe frame, is
projected into the keyframe panorama and paired with the surface stored at
that pixel; no nearest-neighbour search. The metric is point-to-plane
(Chen and Medioni, ref. [18]), minimised by a few robust (Huber) Gauss-Newton
steps with an early stop. The 6x6 normal matrix comes back for the
degeneracy analysis and the pose-graph covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from minequad.geometry import exp_se3
from minequad.mapping import degeneracy
from minequad.mapping.config import IcpConfig
from minequad.mapping.keyframe import Keyframe


@dataclass
class IcpResult:
    transform: np.ndarray  # 4x4 keyframe from source
    normal_matrix: np.ndarray  # 6x6 over (rotation, translation), at the solution
    total_weight: float
    n_inliers: int
    inlier_fraction: float
    rms_m: float
    iterations: int
    converged: bool
    degeneracy: degeneracy.Degeneracy | None
    ok: bool  # enough inliers to trust the result

    def covariance(self, sigma_m: float, floor: np.ndarray, degenerate_sigma: float) -> np.ndarray:
        """6x6 covariance (rotation, translation) of the estimate, left-perturbation, with a floor
        for unmodelled errors and a large variance along degenerate directions."""
        h = self.normal_matrix / max(sigma_m**2, 1e-12)
        cov = np.linalg.pinv(h + 1e-9 * np.eye(6))
        if self.degeneracy is not None and self.degeneracy.is_degenerate:
            d = self.degeneracy.directions()
            cov = cov + degenerate_sigma**2 * d.T @ d
        return cov + np.diag(np.asarray(floor, float) ** 2)


def register(
    keyframe: Keyframe,
    source: np.ndarray,
    initial: np.ndarray,
    cfg: IcpConfig,
    length_m: float | None = None,
) -> IcpResult:
    """Align ``source`` points (N, 3, own frame) to ``keyframe``; ``initial`` = keyframe from source.

    The association gate shrinks geometrically from ``cfg.gate_start_m`` to ``cfg.gate_end_m`` over
    ``cfg.max_iterations``; ``cfg.row_step``/``col_step`` are the caller's (it subsamples the sweep)."""
    src = np.asarray(source)
    if src.dtype not in (np.float32, np.float64):
        src = src.astype(np.float64)
    if src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"source: expected (N, 3) points, got shape {src.shape}")
    if not np.all(np.isfinite(src)):
        raise ValueError("source: NaN/inf points")
    t = np.array(initial, float)
    if length_m is None:
        length_m = float(np.median(np.linalg.norm(src, axis=1))) if len(src) else 1.0
    n_it = max(cfg.max_iterations, 1)
    gates = np.geomspace(cfg.gate_start_m, cfg.gate_end_m, n_it)
    h = np.zeros((6, 6))
    wsum, n_in, rms, converged, degen = 0.0, 0, np.inf, False, None
    ops = keyframe.ops
    ctx = ops.prepare_icp(keyframe, src)
    it = 0
    for it in range(1, n_it + 1):
        h_it, g, n_it_in, w_it, e2 = ops.normal_equations(ctx, t, float(gates[it - 1]), cfg.huber_m)
        n_in = n_it_in
        if n_in < cfg.min_inliers:
            break
        h, wsum = h_it, w_it
        rms = float(np.sqrt(e2 / n_in))
        degen = degeneracy.analyse(h, wsum, length_m, cfg.degeneracy_threshold)
        delta = -np.linalg.solve(h + 1e-9 * wsum * np.eye(6), g)
        delta = degen.project(delta)
        t = exp_se3(delta) @ t
        if (
            it >= cfg.min_iterations
            and np.linalg.norm(delta[:3]) < cfg.converged_rad
            and np.linalg.norm(delta[3:]) < cfg.converged_m
        ):
            converged = True
            break
    ok_res = n_in >= cfg.min_inliers
    return IcpResult(t, h, wsum, n_in, n_in / max(len(src), 1), rms, it, converged, degen, ok_res)
