"""Recursive pruning of the planned path (Sec. V-B).

A waypoint is removed when the straight, linearly interpolated segment that replaces it costs no
more than the part of the path it replaces (so L(tau) never rises; D(tau) depends only on the
unchanged end points) and stays in T (no C-space cell above the threshold). The recursion is the
Douglas-Peucker one: try the segment from the first to the last waypoint; if it is dearer or leaves
T, split at the waypoint farthest from that segment and prune both halves.

Cost of a segment: L(tau) of the linearly interpolated poses, in steps no longer than the longest
lattice move (sqrt(5) cells) nor one heading bin, with C at the nearest lattice node of each step's
start, so a single lattice edge costs exactly what Dijkstra paid for it. Admissibility is checked
at every half cell and half heading bin along the segment.
"""

from __future__ import annotations

import math

import numpy as np

from minequad.geometry import wrap_angle
from minequad.planning.config import PlannerConfig
from minequad.planning.planner import MAX_STEP_CELLS, step_cost


def lookup(C: np.ndarray, poses: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """C at the nearest lattice node of each (x, y, theta); inf outside the window."""
    K, n0, n1 = C.shape
    half = cfg.window // 2
    i = np.rint(poses[:, 0] / cfg.cell).astype(int) + half
    j = np.rint(poses[:, 1] / cfg.cell).astype(int) + half
    k = np.rint(poses[:, 2] / (2 * np.pi / K)).astype(int) % K
    inside = (i >= 0) & (i < n0) & (j >= 0) & (j < n1)
    out = np.full(len(poses), np.inf)
    out[inside] = C[k[inside], i[inside], j[inside]]
    return out


def interpolate(a: np.ndarray, b: np.ndarray, max_len: float, max_dtheta: float) -> np.ndarray:
    """Poses from a to b (inclusive), linear in x, y and in the shorter turn of theta."""
    dth = float(wrap_angle(b[2] - a[2]))
    n = max(1, math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / max_len - 1e-9),
            math.ceil(abs(dth) / max_dtheta - 1e-9))
    s = np.linspace(0.0, 1.0, n + 1)[:, None]
    out = a[None, :] + s * np.array([b[0] - a[0], b[1] - a[1], dth])[None, :]
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def step_costs(poses: np.ndarray, C: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """The terms of L(tau), one per step between consecutive poses."""
    if len(poses) < 2:
        return np.zeros(0)
    d = np.diff(poses, axis=0)
    c = lookup(C, poses[:-1], cfg)
    return step_cost(d[:, 0], d[:, 1], wrap_angle(d[:, 2]), poses[:-1, 2], c, cfg)


def poses_cost(poses: np.ndarray, C: np.ndarray, cfg: PlannerConfig) -> float:
    """L(tau) of a sequence of poses taken as its steps."""
    return float(np.sum(step_costs(poses, C, cfg)))


def _bins(cfg: PlannerConfig) -> tuple[float, float]:
    return MAX_STEP_CELLS * cfg.cell, 2 * np.pi / cfg.headings


def segment_cost(a: np.ndarray, b: np.ndarray, C: np.ndarray, cfg: PlannerConfig) -> float:
    step, dth = _bins(cfg)
    return poses_cost(interpolate(a, b, step, dth), C, cfg)


def segment_admissible(a: np.ndarray, b: np.ndarray, C: np.ndarray, cfg: PlannerConfig,
                       allow_start: bool = False) -> bool:
    p = interpolate(a, b, cfg.cell / 2, np.pi / cfg.headings)
    c = lookup(C, p[1:] if allow_start else p, cfg)
    return bool(np.all(c <= cfg.cost_threshold))


def path_cost(waypoints: np.ndarray, C: np.ndarray, cfg: PlannerConfig) -> float:
    """L(tau) of the trajectory linearly interpolated between waypoints."""
    return float(sum(segment_cost(waypoints[m], waypoints[m + 1], C, cfg) for m in range(len(waypoints) - 1)))


def prune(path: np.ndarray, C: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """The kept waypoints (a subset of ``path``, first and last always kept)."""
    path = np.asarray(path, dtype=float)
    if len(path) <= 2:
        return path.copy()
    # a lattice edge is one interpolation step (no move is longer than sqrt(5) cells or one
    # heading bin), so its segment cost is its step cost: all of them in one go
    cum = np.concatenate([[0.0], np.cumsum(step_costs(path, C, cfg))])
    keep = np.zeros(len(path), dtype=bool)
    keep[0] = keep[-1] = True

    def rec(a: int, b: int) -> None:
        if b - a < 2:
            return
        if (segment_cost(path[a], path[b], C, cfg) <= cum[b] - cum[a] + 1e-9
                and segment_admissible(path[a], path[b], C, cfg, allow_start=(a == 0))):
            return
        # split at the waypoint farthest from the chord (ties: the middle one)
        p, q = path[a, :2], path[b, :2]
        mid = path[a + 1:b, :2]
        chord = q - p
        norm = np.hypot(*chord)
        if norm > 0:
            dev = np.abs(chord[0] * (mid[:, 1] - p[1]) - chord[1] * (mid[:, 0] - p[0])) / norm
        else:
            dev = np.hypot(mid[:, 0] - p[0], mid[:, 1] - p[1])
        m = a + 1 + (int(np.argmax(dev)) if dev.max() > 1e-9 else (b - a) // 2 - 1)
        keep[m] = True
        rec(a, m)
        rec(m, b)

    rec(0, len(path) - 1)
    return path[keep]
