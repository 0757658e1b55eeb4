"""Rerun views of one planning cycle: height map, costmap, a C-space slice and the paths."""

from __future__ import annotations

import cv2
import numpy as np
import rerun as rr

from minequad.planning.costmap import se2
from minequad.planning.pipeline import Cycle


def colormap(a: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(H, W, 3) uint8 image of ``a``: turbo from lo to hi, unknown / infinite black."""
    ok = np.isfinite(a)
    v = np.zeros(a.shape, np.uint8)
    v[ok] = (255 * np.clip((a[ok] - lo) / max(hi - lo, 1e-9), 0, 1)).astype(np.uint8)
    rgb = cv2.applyColorMap(v, cv2.COLORMAP_TURBO)[..., ::-1].copy()
    rgb[~ok] = 0
    return rgb


def log_cycle(rec: rr.RecordingStream, cyc: Cycle, world_from_robot: np.ndarray, cfg, z_floor: float) -> None:
    """Log under ``planner/``: images in the robot frame, 3-D cells and paths in the world frame.

    ``world_from_robot`` is the 3x3 SE(2) pose of the cycle's robot frame in the world (for display);
    ``z_floor`` the world height the flat views are drawn at."""
    n = cfg.window
    c = n // 2
    # images: row i = x forward, col j = y left; flip both so that forward is up and left is left
    def img(a):
        return a[::-1, ::-1]

    finite_h = cyc.h[np.isfinite(cyc.h)]
    lo, hi = (float(finite_h.min()), float(finite_h.max())) if finite_h.size else (0.0, 1.0)
    rec.log("planner/images/height_map", rr.Image(img(colormap(cyc.h, lo, hi))))
    rec.log("planner/images/costmap", rr.Image(img(colormap(cyc.G, 0.0, cfg.cost_threshold))))
    rec.log("planner/images/cspace_heading0", rr.Image(img(colormap(cyc.C[0], 0.0, cfg.cost_threshold))))

    xs = (np.arange(n) - c) * cfg.cell
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    P = np.stack([X.ravel(), Y.ravel(), np.ones(X.size)])
    W = world_from_robot @ P
    known = np.isfinite(cyc.h).ravel()
    z_h = z_floor + (cyc.h.ravel() - np.nanmin(cyc.h) if known.any() else 0)
    rgb = colormap(cyc.G, 0.0, cfg.cost_threshold).reshape(-1, 3)
    rec.log("planner/world/height_map", rr.Points3D(np.stack([W[0], W[1], z_h], 1)[known], colors=rgb[known],
                                                     radii=cfg.cell / 2))
    C0 = cyc.C[0].ravel()
    adm = C0 <= cfg.cost_threshold
    rec.log("planner/world/admissible_heading0", rr.Points3D(
        np.stack([W[0], W[1], np.full(W.shape[1], z_floor + 0.02)], 1)[adm],
        colors=colormap(cyc.C[0], 0.0, cfg.cost_threshold).reshape(-1, 3)[adm], radii=cfg.cell / 3))

    def to_world(path):
        q = world_from_robot @ np.stack([path[:, 0], path[:, 1], np.ones(len(path))])
        return np.stack([q[0], q[1], np.full(len(path), z_floor + 0.1)], 1)

    if len(cyc.plan.path):
        rec.log("planner/world/path_dijkstra",
                rr.LineStrips3D([to_world(cyc.plan.path)], colors=[[120, 120, 255]], radii=0.015))
        rec.log("planner/world/path_pruned",
                rr.LineStrips3D([to_world(cyc.waypoints)], colors=[[255, 60, 60]], radii=0.03))
        rec.log("planner/world/waypoints",
                rr.Points3D(to_world(cyc.waypoints), colors=[[255, 200, 0]], radii=0.05))
    T = world_from_robot @ se2(0, 0, 0)
    yaw = float(np.arctan2(T[1, 0], T[0, 0]))
    rec.log("planner/world/robot", rr.Boxes3D(
        centers=[[T[0, 2], T[1, 2], z_floor + 0.5]], half_sizes=[[cfg.length / 2, cfg.width / 2, 0.15]],
        rotation_axis_angles=[rr.RotationAxisAngle(axis=[0, 0, 1], radians=yaw)], colors=[[200, 200, 200]]))
    d = world_from_robot[:2, :2] @ cyc.d_des
    rec.log("planner/world/d_des", rr.Arrows3D(origins=[[T[0, 2], T[1, 2], z_floor + 1.0]],
                                               vectors=[[d[0], d[1], 0.0]], colors=[[0, 255, 0]]))
    rec.log("planner/status", rr.TextLog(f"{cyc.plan.status.value}: L={cyc.plan.cost:.3f} "
                                         f"D={cyc.plan.direction_cost:.3f}, {len(cyc.waypoints)} waypoints, "
                                         + ", ".join(f"{k} {v:.1f} ms" for k, v in cyc.ms.items())))
