"""The laid-out tunnel network: node positions and drift centrelines, plus clearance tests.

A drift's centreline runs along its floor. Two drifts may only meet at a shared
node; elsewhere their centrelines must stay apart by the sum of their half
widths plus a rock wall, so that tunnel volumes, not just lines, never touch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np


@dataclass
class Drift:
    a: int
    b: int
    listed_m: float
    polyline: np.ndarray  # (N, 3) floor centreline from node a to node b
    floor: str = "concrete"
    width_knots: np.ndarray = field(default_factory=lambda: np.array([4.0]))  # every KNOT_M along
    height_knots: np.ndarray = field(default_factory=lambda: np.array([3.0]))
    reserve_m: float = 0.0  # width kept clear at layout time (>= every width knot)

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.polyline, axis=0), axis=1).sum())

    @property
    def max_width(self) -> float:
        return max(float(self.width_knots.max()), self.reserve_m)


KNOT_M = 10.0  # spacing of the width/height knots along a drift


@dataclass
class Network:
    nodes: dict[int, np.ndarray]
    drifts: list[Drift]
    notes: dict = field(default_factory=dict)

    def graph(self) -> nx.Graph:
        g = nx.Graph()
        for k, p in self.nodes.items():
            g.add_node(k, position=p)
        for i, d in enumerate(self.drifts):
            g.add_edge(d.a, d.b, index=i, length=d.length_m, polyline=d.polyline)
        return g


def arc_length(poly: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])


def resample(poly: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` metres of arc (ends kept exactly)."""
    s = arc_length(poly)
    n = max(2, int(np.ceil(s[-1] / step)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, poly[:, k]) for k in range(poly.shape[1])], axis=1)


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Shortest distance between segments p0p1 and q0q1 (row-wise, any dimension)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    a = np.maximum(a, 1e-12)
    e = np.maximum(e, 1e-12)
    den = a * e - b * b
    s = np.where(den > 1e-12, np.clip((b * f - c * e) / np.maximum(den, 1e-12), 0, 1), 0.0)
    t = (b * s + f) / e
    s = np.where(t < 0, np.clip(-c / a, 0, 1), np.where(t > 1, np.clip((b - c) / a, 0, 1), s))
    t = np.clip(t, 0, 1)
    diff = (p0 + s[:, None] * d1) - (q0 + t[:, None] * d2)
    return np.linalg.norm(diff, axis=1)


def _end_dir(poly: np.ndarray, at_start: bool, reach: float = 3.0) -> np.ndarray:
    p = poly if at_start else poly[::-1]
    s = arc_length(p[:, :2])
    k = min(int(np.searchsorted(s, reach)), len(p) - 1)
    v = p[k, :2] - p[0, :2]
    return v / max(np.linalg.norm(v), 1e-9)


@dataclass
class Conflict:
    i: int
    j: int
    distance: float
    needed: float
    where: np.ndarray


def junction_radius(clear: float, angle: float) -> float:
    """How far from a shared node two drifts at ``angle`` need before they are ``clear`` apart."""
    return clear / (2.0 * max(np.sin(angle / 2.0), 1e-3)) + 1.0


class SegmentSet:
    """Plan-view segments of one drift, cached for repeated clearance tests."""

    def __init__(self, d: Drift, step: float = 2.0):
        p = resample(d.polyline[:, :2], step)
        self.drift = d
        self.p0, self.p1 = p[:-1], p[1:]
        self.mid = 0.5 * (self.p0 + self.p1)
        self.half = 0.5 * d.max_width
        self.lo = p.min(0) - self.half
        self.hi = p.max(0) + self.half


def pair_conflict(si: SegmentSet, sj: SegmentSet, wall_m: float,
                  nodes: dict[int, np.ndarray] | None = None) -> tuple[float, float, np.ndarray] | None:
    """(distance, needed, where) if drifts i and j come too close outside their shared junctions."""
    clear = si.half + sj.half + wall_m
    if np.any(si.lo - clear > sj.hi) or np.any(sj.lo - clear > si.hi):
        return None
    di, dj = si.drift, sj.drift
    ii, jj = np.meshgrid(np.arange(len(si.p0)), np.arange(len(sj.p0)), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    near = np.linalg.norm(si.mid[ii] - sj.mid[jj], axis=1) < clear + 2.5
    ii, jj = ii[near], jj[near]
    if len(ii) == 0:
        return None
    for v in {di.a, di.b} & {dj.a, dj.b}:
        pv = (nodes[v][:2] if nodes is not None else
              (di.polyline[0, :2] if di.a == v else di.polyline[-1, :2]))
        u1 = _end_dir(di.polyline, di.a == v)
        u2 = _end_dir(dj.polyline, dj.a == v)
        r = junction_radius(clear, float(np.arccos(np.clip(u1 @ u2, -1, 1))))
        # inside the junction the two tunnels share one free space
        inside = (np.linalg.norm(si.mid[ii] - pv, axis=1) < r) | (np.linalg.norm(sj.mid[jj] - pv, axis=1) < r)
        ii, jj = ii[~inside], jj[~inside]
    if len(ii) == 0:
        return None
    dist = segment_distance(si.p0[ii], si.p1[ii], sj.p0[jj], sj.p1[jj])
    k = int(np.argmin(dist))
    if dist[k] >= clear:
        return None
    return float(dist[k]), float(clear), si.mid[ii[k]]


def find_conflicts(drifts: list[Drift], wall_m: float, step: float = 2.0,
                   only: set[int] | None = None, sets: list[SegmentSet] | None = None) -> list[Conflict]:
    """Pairs of drifts whose centrelines come closer (in plan) than half widths + wall.

    Near a shared node the test starts only where two drifts leaving it at their
    angle have had room to separate. ``only`` restricts to pairs involving those drifts.
    """
    sets = sets or [SegmentSet(d, step) for d in drifts]
    out = []
    for i in range(len(drifts)):
        for j in range(i + 1, len(drifts)):
            if only is not None and i not in only and j not in only:
                continue
            c = pair_conflict(sets[i], sets[j], wall_m)
            if c is not None:
                out.append(Conflict(i, j, c[0], c[1], c[2]))
    return out


def crossings(drifts: list[Drift]) -> list[tuple[int, int]]:
    """Pairs of drifts whose plan-view centrelines touch or cross away from shared nodes."""
    out = []
    sets = [SegmentSet(d, 1.0) for d in drifts]
    for c in find_conflicts(drifts, wall_m=0.0, sets=sets):
        if c.distance < 1e-6:
            out.append((c.i, c.j))
    return out
