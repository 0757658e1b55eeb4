"""Paths through the tunnel network between two points: length and bends.

Radio and Bluetooth in a mine travel along the tunnels (a lossy waveguide) and
lose extra power at every bend; through rock they do not get far at all. This
module projects points onto the tunnel graph of ``mine.json`` (edge polylines),
finds the shortest tunnel path between them and counts its bends (total
heading change / 90 degrees, on a path resampled at tunnel-width spacing, so a
smooth curve and a sharp corner of the same angle count about the same).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np

from minequad.geometry import polyline_length, wrap_angle
from minequad.sensors.raycast import MeshScene


def rssi_dbm(distance_m: float, bends: float, cfg: Any, rng: np.random.Generator | None) -> float:
    """Received power along a tunnel path: log-distance path loss from 1 m, a loss per bend, and
    Gaussian shadowing when ``rng`` is given. ``cfg``: a radio's or Bluetooth's config (transmit
    power, reference loss, exponent, bend loss, shadowing). -inf for no path."""
    if not np.isfinite(distance_m):
        return -np.inf
    d = max(float(distance_m), 1.0)
    rssi = cfg.tx_power_dbm - cfg.reference_loss_db - 10 * cfg.path_loss_exponent * np.log10(d)
    rssi -= cfg.bend_loss_db * bends
    if rng is not None:
        rssi += rng.normal() * cfg.shadowing_std_db
    return float(rssi)


@dataclass(frozen=True)
class TunnelPath:
    length_m: float
    bends: float  # total heading change / 90 degrees
    polyline: np.ndarray  # (K, 3)


def count_bends(polyline: np.ndarray, spacing_m: float = 4.0, bend_rad: float = np.pi / 2) -> float:
    """Total absolute change of horizontal heading along ``polyline``, in units of ``bend_rad``."""
    p = np.asarray(polyline, float)
    if len(p) < 3:
        return 0.0
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return 0.0
    n = max(int(np.ceil(s[-1] / spacing_m)), 1) + 1
    ss = np.linspace(0.0, s[-1], n)
    q = np.stack([np.interp(ss, s, p[:, k]) for k in range(2)], axis=1)
    d = np.diff(q, axis=0)
    keep = np.linalg.norm(d, axis=1) > 1e-9
    heading = np.arctan2(d[keep, 1], d[keep, 0])
    if len(heading) < 2:
        return 0.0
    turn = wrap_angle(np.diff(heading))
    return float(np.abs(turn).sum() / bend_rad)


class TunnelNetwork:
    """The mine's tunnel graph for propagation: nodes with positions, edges with polylines."""

    def __init__(self, meta: dict[str, Any]) -> None:
        self.nodes = {n["id"]: np.asarray(n["position"], float) for n in meta["nodes"]}
        self.graph = nx.Graph()
        segs, owner, offs = [], [], []
        self.edges: list[tuple[Any, Any, np.ndarray, np.ndarray]] = []  # (u, v, polyline, cum length)
        for e in meta["edges"]:
            u, v = e["from"], e["to"]
            poly = np.asarray(e.get("polyline") or [self.nodes[u], self.nodes[v]], float)
            if np.linalg.norm(poly[0] - self.nodes[u]) > np.linalg.norm(poly[-1] - self.nodes[u]):
                poly = poly[::-1]  # polyline runs from u to v
            cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
            k = len(self.edges)
            self.edges.append((u, v, poly, cum))
            length = float(cum[-1])
            if not self.graph.has_edge(u, v) or self.graph[u][v]["length"] > length:
                self.graph.add_edge(u, v, length=length, edge=k)
            segs.append(np.stack([poly[:-1], poly[1:]], axis=1))
            owner.append(np.full(len(poly) - 1, k))
            offs.append(np.arange(len(poly) - 1))
        self._seg = np.concatenate(segs)  # (S, 2, 3)
        self._seg_edge = np.concatenate(owner)
        self._seg_index = np.concatenate(offs)
        self._dist = dict(nx.all_pairs_dijkstra_path_length(self.graph, weight="length"))
        self._paths = dict(nx.all_pairs_dijkstra_path(self.graph, weight="length"))

    def project(self, point: np.ndarray) -> tuple[int, float, np.ndarray]:
        """Nearest point on the network: (edge index, arc length from the edge's start, point)."""
        p = np.asarray(point, float)
        a, b = self._seg[:, 0], self._seg[:, 1]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
        q = a + t[:, None] * ab
        i = int(np.argmin(np.linalg.norm(q - p, axis=1)))
        k = int(self._seg_edge[i])
        cum = self.edges[k][3]
        j = int(self._seg_index[i])
        return k, float(cum[j] + t[i] * (cum[j + 1] - cum[j])), q[i]

    def _sub(self, k: int, s0: float, s1: float) -> np.ndarray:
        """Polyline of edge ``k`` from arc length s0 to s1 (either order)."""
        _, _, poly, cum = self.edges[k]
        lo, hi = min(s0, s1), max(s0, s1)
        inner = poly[(cum > lo) & (cum < hi)]
        pts = np.vstack([[np.interp(lo, cum, poly[:, d]) for d in range(3)], inner,
                         [np.interp(hi, cum, poly[:, d]) for d in range(3)]])
        return pts if s0 <= s1 else pts[::-1]

    def path(self, a: np.ndarray, b: np.ndarray) -> TunnelPath:
        """Shortest path along the tunnels from point ``a`` to point ``b`` (both projected first)."""
        ka, sa, pa = self.project(a)
        kb, sb, pb = self.project(b)
        best: tuple[float, np.ndarray] | None = None
        if ka == kb:
            sub = self._sub(ka, sa, sb)
            best = (polyline_length(sub), sub)
        ua, va, _, ca = self.edges[ka]
        ub, vb, _, cb = self.edges[kb]
        for na, sna in ((ua, 0.0), (va, ca[-1])):
            for nb, snb in ((ub, 0.0), (vb, cb[-1])):
                if nb not in self._dist.get(na, {}):
                    continue
                total = abs(sa - sna) + self._dist[na][nb] + abs(sb - snb)
                if best is not None and total >= best[0]:
                    continue
                parts = [self._sub(ka, sa, sna)]
                nodes = self._paths[na][nb]
                for x, y in zip(nodes[:-1], nodes[1:], strict=True):
                    k = self.graph[x][y]["edge"]
                    u, _, _, c = self.edges[k]
                    parts.append(self._sub(k, 0.0, c[-1]) if u == x else self._sub(k, c[-1], 0.0))
                parts.append(self._sub(kb, snb, sb))
                best = (total, np.vstack(parts))
        if best is None:
            return TunnelPath(np.inf, np.inf, np.vstack([pa, pb]))
        # Bends along the tunnel itself: the short hops from a and b onto the centreline are not turns.
        return TunnelPath(float(best[0]), count_bends(best[1]), best[1])


def line_of_sight(scene: MeshScene, a: np.ndarray, b: np.ndarray, margin_m: float = 0.0) -> bool:
    """True when no rock (or artifact) surface lies on the straight segment from ``a`` to ``b``,
    ignoring its last ``margin_m`` (the surface of the object at ``b`` itself, e.g. a phone)."""
    a = np.asarray(a, float)
    d = np.asarray(b, float) - a
    n = float(np.linalg.norm(d))
    if n - margin_m < 1e-6:
        return True
    dist, _ = scene.cast(a[None], (d / n)[None], n - margin_m)
    return not bool(np.isfinite(dist[0]))


def propagation_path(network: TunnelNetwork | None, scene: MeshScene | None, a: np.ndarray,
                     b: np.ndarray, margin_m: float = 0.0) -> tuple[float, float, bool]:
    """(distance, bends, line of sight): straight if nothing is in the way, else along the tunnels.

    Without a tunnel network (a test terrain) a blocked path is no path (infinite distance).
    """
    straight = float(np.linalg.norm(np.asarray(b, float) - np.asarray(a, float)))
    if scene is None or line_of_sight(scene, a, b, margin_m):
        return straight, 0.0, True
    if network is None:
        return np.inf, 0.0, False
    p = network.path(a, b)
    return p.length_m, p.bends, False
