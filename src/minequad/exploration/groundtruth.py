"""Scoring a run against the mine's ground truth (mine.json topology): what was explored, which
junctions were met and which branch was taken, and how well the frontiers matched the real branches.

The trajectory is the robot's true pose in the simulator; frontier bearings (odometry frame) are
turned into the world frame with the odometry and true headings of the same instant.
"""

from __future__ import annotations

from typing import Any

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

from minequad.geometry import wrap_angle


def _resample(poly: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return poly[:1]
    q = np.arange(0.0, s[-1] + 1e-9, step)
    return np.stack([np.interp(q, s, poly[:, k]) for k in range(poly.shape[1])], axis=1)


def explored_length(
    graph: nx.Graph,
    scene,
    trajectory: np.ndarray,
    range_m: float = 30.0,
    step_m: float = 1.0,
    eye_m: float = 1.0,
) -> float:
    """Metres of drift centreline within ``range_m`` and in line of sight (through the rock mesh
    ``scene``, a :class:`minequad.sensors.raycast.MeshScene`) of some trajectory point."""
    traj = (
        _resample(np.asarray(trajectory, float), 2.0)
        if len(trajectory) > 1
        else np.asarray(trajectory, float)
    )
    traj = traj + np.array([0.0, 0.0, 0.0])
    total = 0.0
    for _, _, e in graph.edges(data=True):
        pts = _resample(np.asarray(e["polyline"], float), step_m) + np.array([0.0, 0.0, eye_m])
        seen = np.zeros(len(pts), bool)
        for p in traj:
            d = pts - p
            r = np.linalg.norm(d, axis=1)
            cand = ~seen & (r < range_m) & (r > 1e-6)
            if not cand.any():
                continue
            idx = np.nonzero(cand)[0]
            dist, _ = scene.cast(np.repeat(p[None], len(idx), 0), d[idx] / r[idx, None])
            seen[idx[dist >= r[idx] - 0.05]] = True
        total += float(seen.sum()) * step_m
    return total


def _edge_table(graph: nx.Graph) -> list[tuple[int, int, np.ndarray]]:
    return [(u, v, np.asarray(e["polyline"], float)) for u, v, e in graph.edges(data=True)]


def nearest_edges(graph: nx.Graph, xy: np.ndarray) -> list[tuple[int, int]]:
    """The drift (edge u, v) each point lies on: nearest centreline."""
    table = _edge_table(graph)
    dens = [_resample(p, 0.5)[:, :2] for _, _, p in table]
    out = []
    for q in np.asarray(xy, float)[:, :2]:
        d = [float(np.min(np.hypot(*(s - q).T))) for s in dens]
        u, v, _ = table[int(np.argmin(d))]
        out.append((u, v))
    return out


def _drift_from(graph: nx.Graph, node: int, other: int) -> np.ndarray:
    """The polyline of drift (node, other), starting at ``node``."""
    p = np.asarray(graph.edges[node, other]["polyline"], float)
    here = graph.nodes[node]["position"][:2]
    return p[::-1] if np.linalg.norm(p[0, :2] - here) > np.linalg.norm(p[-1, :2] - here) else p


def _point_along(p: np.ndarray, along_m: float) -> np.ndarray:
    """The point ``along_m`` along a polyline (its end if shorter), on a 0.5 m resampling."""
    r = _resample(p, 0.5)
    return r[min(len(r) - 1, int(along_m / 0.5))]


def leaving_bearing(graph: nx.Graph, node: int, other: int, along_m: float = 8.0) -> float:
    """Direction of drift (node, other) leaving ``node``: toward its point ``along_m`` out."""
    p = _drift_from(graph, node, other)
    q = _point_along(p, along_m)
    return float(np.arctan2(q[1] - p[0, 1], q[0] - p[0, 0]))


def point_along(graph: nx.Graph, node: int, other: int, along_m: float) -> np.ndarray:
    return _point_along(_drift_from(graph, node, other), along_m)[:2]


def classify(rel: float, turn_min: float) -> str:
    return "L" if rel >= turn_min else ("R" if rel <= -turn_min else "S")


def junction_passes(
    graph: nx.Graph,
    t: np.ndarray,
    xy: np.ndarray,
    turn_min: float,
    hold: int = 4,
    inside_m: float = 5.0,
) -> list[dict]:
    """Junctions (nodes of degree >= 3) the trajectory went through: entry and exit drift, the action
    (L / R / S relative to the way in, sides from ``turn_min``: the behaviour's, in radians) and every
    branch offered, as bearings relative to the way in."""
    edges = nearest_edges(graph, xy)
    # Inside a junction (within ``inside_m`` of its node) the nearest drift is ambiguous: those samples
    # do not count. Sequence of drifts, keeping only those held for ``hold`` samples.
    junctions = np.array([graph.nodes[n]["position"][:2] for n in graph.nodes if graph.degree[n] >= 3])
    if len(junctions):
        near = np.min(np.linalg.norm(np.asarray(xy, float)[:, None, :2] - junctions[None], axis=2), axis=1)
    else:
        near = np.full(len(edges), np.inf)
    seq: list[tuple[tuple[int, int], int]] = []
    run = 0
    prev = None
    for i, e in enumerate(edges):
        if near[i] < inside_m:
            continue
        run = run + 1 if prev == e else 1
        prev = e
        if run == hold and (not seq or seq[-1][0] != e):
            seq.append((e, i - hold + 1))
    out = []
    for (a, ia), (b, ib) in zip(seq, seq[1:], strict=False):
        common = set(a) & set(b)
        if len(common) != 1:
            continue
        n = common.pop()
        if graph.degree[n] < 3:
            continue
        came = a[0] if a[1] == n else a[1]
        went = b[0] if b[1] == n else b[1]
        into = float(wrap_angle(leaving_bearing(graph, n, came) + np.pi))
        branches = {
            int(o): float(wrap_angle(leaving_bearing(graph, n, o) - into))
            for o in graph.neighbors(n)
            if o != came
        }
        d = np.hypot(*(xy[ia : ib + hold, :2] - graph.nodes[n]["position"][:2]).T)
        k = ia + int(np.argmin(d))
        out.append(
            {
                "node": int(n),
                "t": float(t[k]),
                "index": k,
                "came_from": int(came),
                "went_to": int(went),
                "branches_deg": {o: round(float(np.degrees(r)), 1) for o, r in branches.items()},
                "action": classify(branches[went], turn_min),
                "closest_m": round(float(d.min()), 2),
            }
        )
    return out


def turn_compliance(passes: list[dict], turns: list[str], turn_min: float) -> tuple[int, int]:
    """(junctions where the robot did what the spec asked, junctions where the spec asked something).

    The spec is replayed on the true topology: at each junction, with a turn queued and a branch on that
    side, that turn is expected (and popped); with the queue empty, the branch nearest straight ahead
    (if one is within ``turn_min`` of it)."""
    queue = list(turns)
    ok = n = 0
    for p in passes:
        rel = {int(o): np.radians(r) for o, r in p["branches_deg"].items()}
        if queue:
            side = [o for o, r in rel.items() if classify(r, turn_min) == queue[0]]
            if not side:
                continue
            n += 1
            ok += int(p["went_to"] in side)
            queue.pop(0)
        else:
            o, r = min(rel.items(), key=lambda kv: abs(kv[1]))
            if abs(r) >= turn_min:
                continue
            n += 1
            ok += int(p["went_to"] == o)
    return ok, n


def branch_matches(
    graph: nx.Graph,
    passes: list[dict],
    xy_true: np.ndarray,
    yaw_true: np.ndarray,
    yaw_odom: np.ndarray,
    frontiers: list[list[float]],
    tol: float = np.radians(25.0),
    along_m: float = 10.0,
) -> tuple[int, int, int]:
    """(true positives, false positives, false negatives) of the frontiers at each junction pass,
    at the moment of closest approach, against the real branches (all but the one the robot came by)."""
    tp = fp = fn = 0
    for p in passes:
        k = p["index"]
        n = p["node"]
        here = xy_true[k, :2]
        want = []
        for o in graph.neighbors(n):
            if o == p["came_from"]:
                continue
            q = point_along(graph, n, o, along_m)
            want.append(float(np.arctan2(q[1] - here[1], q[0] - here[0])))
        got = [float(wrap_angle(b - yaw_odom[k] + yaw_true[k])) for b in frontiers[k]]
        used = set()
        for w in want:
            best = [(abs(float(wrap_angle(g - w))), j) for j, g in enumerate(got) if j not in used]
            best = [bj for bj in best if bj[0] <= tol]
            if best:
                used.add(min(best)[1])
                tp += 1
            else:
                fn += 1
        fp += len(got) - len(used)
    return tp, fp, fn


def artifacts_seen(meta: dict, rock_scene: Any, cameras: list[np.ndarray], k: Any, min_px: float = 50.0,
                   max_range_m: float = 15.0) -> set[int]:
    """Indices of the artifacts some camera saw (evaluation only): within ``max_range_m`` of a camera
    pose (4x4 world-from-site, the ZED left's), inside its image, with nothing of the rock between, and
    at least ``min_px`` pixels large (its two largest dimensions' area at that range, intrinsics ``k``)."""
    from minequad.artifacts.geometry import project, site_to_optical

    arts = meta.get("artifacts", [])
    if not arts or not cameras:
        return set()
    P = np.array([a["position"] for a in arts], float)
    dims = np.array([sorted(a.get("size_m", [0.3, 0.3, 0.3]))[-2:] for a in arts], float)
    area = dims[:, 0] * dims[:, 1]
    seen: set[int] = set()
    for T in cameras:
        R, t = T[:3, :3], T[:3, 3]
        d = np.linalg.norm(P - t, axis=1)
        p_opt = site_to_optical((P - t) @ R)
        u, v, z = project(p_opt, k)
        px = k.fx * k.fy * area / np.maximum(d, 1e-3) ** 2
        cand = np.flatnonzero((d <= max_range_m) & (z > 0.1) & (u >= 0) & (u < k.width) & (v >= 0)
                              & (v < k.height) & (px >= min_px))
        cand = [i for i in cand if i not in seen]
        if not cand:
            continue
        dirs = (P[cand] - t) / d[cand, None]
        dist, _ = rock_scene.cast(np.broadcast_to(t, dirs.shape), dirs, np.maximum(d[cand] - 0.3, 0.05))
        seen |= {int(i) for i, h in zip(cand, dist, strict=True) if not np.isfinite(h)}
    return seen


def walked(
    graph: nx.Graph, paths: list[np.ndarray], radius_m: float = 3.0, step_m: float = 1.0
) -> tuple[float, list[float]]:
    """Metres of drift centreline each robot walked (came within ``radius_m`` of, in plan), and of the
    union: where "explored" counts what a robot saw, this counts where it went, so robots that follow
    one another down the same drift add nothing here."""
    pts = [_resample(np.asarray(e["polyline"], float)[:, :2], step_m) for _, _, e in graph.edges(data=True)]
    pts = np.concatenate(pts) if pts else np.zeros((0, 2))
    union = np.zeros(len(pts), bool)
    each = []
    for p in paths:
        p = np.asarray(p, float).reshape(len(p), -1)[:, :2]
        if len(p) == 0 or len(pts) == 0:
            each.append(0.0)
            continue
        d, _ = cKDTree(p).query(pts, distance_upper_bound=radius_m)
        hit = np.isfinite(d)
        union |= hit
        each.append(float(hit.sum()) * step_m)
    return float(union.sum()) * step_m, each
