"""Gradient costmap kept centred on the robot, paper eq. (3)-(4).

The costmap G is the magnitude of the height map's gradient (a slope, dimensionless); unknown is
NaN (infinite cost further on). It lives in the robot frame at cell [i, j] = (x, y) =
((i - window//2) cell, (j - window//2) cell), x forward, y left. Between frames the previous map is
moved by the robot's SE(2) motion (eq. 3) and fused with the new measurement (eq. 4).
"""

from __future__ import annotations

import cv2
import numpy as np

from minequad.planning.config import PlannerConfig


def gradient_map(h: np.ndarray, cell: float) -> np.ndarray:
    """|grad h| by central differences; NaN wherever a difference touches an unknown height."""
    gx, gy = np.gradient(h.astype(np.float32), cell)
    return np.hypot(gx, gy).astype(np.float32)


def se2(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def relative_motion(prev_xy_yaw: tuple[float, float, float], new_xy_yaw: tuple[float, float, float]
                    ) -> np.ndarray:
    """T_2(t+1)^-1 T_2(t): takes a point in the robot frame at t to the robot frame at t+1.

    With T_2(t) the robot's pose (robot -> odometry), this is the paper's eq. (3) operator: its
    "T_2(t+1) T_2^-1(t)" reads the other way round, as the motion applied to the map's frame."""
    return np.linalg.inv(se2(*new_xy_yaw)) @ se2(*prev_xy_yaw)


def propagate(G: np.ndarray, motion: np.ndarray, cfg: PlannerConfig, weight: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (3): G'(t+1) = the map G(t) moved by ``motion`` (3x3 SE(2), frame t -> frame t+1).

    Returns (G', W'): W is how much of a cell is known (1 measured, 0 unknown; by default 1 where
    G is finite). Bilinear resampling carries G*W and W, G' = warp(G W) / warp(W), known where
    W' >= 1/2: NaNs neither spread nor vanish, and W keeps the sub-cell part of the motion, so
    the known region moves by 3 cm steps as well as by whole cells (a thresholded mask, or
    nearest-neighbour resampling, would round small motions away every frame). G' keeps its
    value wherever W' > 0 so that the next frame can carry it on; ``known(G', W')`` is the map.
    Cells coming from outside the old window are unknown.
    """
    n = G.shape[0]
    c = n // 2
    # pixel (col=j, row=i) <-> metric (x=(i-c)cell, y=(j-c)cell): A maps new pixel to old pixel.
    to_metric = np.array([[0.0, cfg.cell, -c * cfg.cell], [cfg.cell, 0.0, -c * cfg.cell], [0, 0, 1]])
    A = np.linalg.inv(to_metric) @ np.linalg.inv(motion) @ to_metric
    M = A[:2].astype(np.float64)
    known = np.isfinite(G)
    W = known.astype(np.float32) if weight is None else np.where(known, weight, 0.0).astype(np.float32)
    interp = cv2.INTER_LINEAR if cfg.propagate_linear else cv2.INTER_NEAREST
    src = np.dstack([np.where(known, G, 0.0) * W, W]).astype(np.float32)
    out = cv2.warpAffine(src, M, (n, n), flags=cv2.WARP_INVERSE_MAP | interp,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0))
    val, wgt = out[..., 0], out[..., 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        res = np.where(wgt > 1e-6, val / wgt, np.nan).astype(np.float32)
    return res, np.where(wgt > 1e-6, wgt, 0.0).astype(np.float32)


def known(G: np.ndarray, W: np.ndarray) -> np.ndarray:
    """G where at least half of the cell is known, NaN elsewhere."""
    return np.where(W >= 0.5, G, np.nan).astype(np.float32)


def fuse(G_prop: np.ndarray, G_meas: np.ndarray) -> np.ndarray:
    """Eq. (4), case by case.

    The paper's case list overlaps (a known G' with an unknown G_m matches both "G' != NaN ->
    average", which would be NaN, and nothing that keeps G'). We implement its evident intent:
    both known -> their average; only the measurement known -> the measurement; only the
    propagated map known -> the propagated map (what the robot saw before and cannot see now,
    e.g. the ground under it); neither -> NaN.
    """
    kp = np.isfinite(G_prop)
    km = np.isfinite(G_meas)
    out = np.full(G_meas.shape, np.nan, dtype=np.float32)
    both = kp & km
    out[both] = 0.5 * (G_prop[both] + G_meas[both])
    only_m = km & ~kp
    out[only_m] = G_meas[only_m]
    only_p = kp & ~km
    out[only_p] = G_prop[only_p]
    return out


class Costmap:
    """The robot-centred gradient map G(t), updated frame by frame (eq. 3 then eq. 4)."""

    def __init__(self, cfg: PlannerConfig) -> None:
        self.cfg = cfg
        self.G = np.full((cfg.window, cfg.window), np.nan, dtype=np.float32)
        self.V = self.G.copy()  # values carried between frames, also where W < 1/2
        self.W = np.zeros((cfg.window, cfg.window), dtype=np.float32)  # known weight, see propagate
        self.pose: tuple[float, float, float] | None = None  # SE(2) pose of the frame G is in

    def update(self, h: np.ndarray, pose_xy_yaw: tuple[float, float, float]) -> np.ndarray:
        """Fuse the height map ``h`` measured at ``pose_xy_yaw`` (odometry frame); return G."""
        G_meas = gradient_map(h, self.cfg.cell)
        meas = np.isfinite(G_meas)
        if self.pose is None:
            self.G = G_meas
            self.V = G_meas.copy()
            self.W = meas.astype(np.float32)
        else:
            V_prop, W_prop = propagate(self.V, relative_motion(self.pose, pose_xy_yaw), self.cfg, self.W)
            G_prop = known(V_prop, W_prop)
            self.G = fuse(G_prop, G_meas)
            # what is remembered below the known level is carried on, not forgotten
            self.V = np.where(np.isfinite(self.G), self.G, V_prop)
            self.W = np.where(meas, np.float32(1.0), W_prop)
        self.pose = tuple(float(v) for v in pose_xy_yaw)  # type: ignore[assignment]
        return self.G
