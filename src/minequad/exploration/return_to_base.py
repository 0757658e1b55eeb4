"""Return to base (paper Sec. IV-C): 'go to node' over a topological graph.

Breadth-first search over the mapper's topological keyframe graph from the current keyframe to the
start keyframe (keyframes are about evenly spaced, so hops are a fair distance). The robot steers by
the vector from its position to the next vertex of the path, moving on to the following vertex as it
gets near. That vector goes to the tunnel-following planner: when a detected tunnel lies within an
angle threshold of it, the robot follows that tunnel; otherwise it ignores the tunnels and plans
straight toward the vertex (turning round at the start of the way back). The same works for any
target vertex.

When the mapper has failed, the same search runs over a dead-reckoned breadcrumb trail: odometry
positions dropped every few metres, each linked to the previous one, so the robot retraces its own
tunnel choices in reverse.
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np

from minequad.geometry import polyline_length, wrap_angle


def bfs_path(graph: nx.Graph, source: int, target: int) -> list[int]:
    """Vertices from ``source`` to ``target`` with the fewest hops; [] when they are not connected."""
    if source not in graph or target not in graph:
        return []
    try:
        return list(nx.bidirectional_shortest_path(graph, source, target))  # unweighted: BFS
    except nx.NetworkXNoPath:
        return []


def nearest_vertex(graph: nx.Graph, xy: np.ndarray) -> int | None:
    if graph.number_of_nodes() == 0:
        return None
    ids = list(graph.nodes)
    pos = np.array([graph.nodes[i]["position"][:2] for i in ids], float)
    return ids[int(np.argmin(np.hypot(*(pos - np.asarray(xy, float)[:2]).T)))]


@dataclass
class Steer:
    bearing: float  # desired direction, frame of the graph's positions [rad]
    vertex: int  # the vertex steered to
    follow_tunnel: bool  # a detected tunnel was close enough to the vector to follow it
    arrived: bool


class GoToNode:
    """Follow a BFS path of a graph to ``target``: move on past a vertex within ``reach_m``, arrived
    within ``arrive_m`` of the target (``ReturnConfig.reach_m`` / ``base_radius_m``)."""

    def __init__(self, graph: nx.Graph, source: int, target: int, reach_m: float, arrive_m: float) -> None:
        self.graph, self.target = graph, target
        self.path = bfs_path(graph, source, target)
        if not self.path:
            raise ValueError(f"no path from vertex {source} to {target}")
        self.pos = np.array([graph.nodes[i]["position"][:2] for i in self.path], float)
        self.reach, self.arrive = reach_m, arrive_m
        self.i = 0

    def remaining(self, xy: np.ndarray) -> float:
        """Metres left along the path from ``xy``."""
        to_next = float(np.hypot(*(self.pos[self.i] - np.asarray(xy, float)[:2])))
        return to_next + polyline_length(self.pos[self.i :])

    def step(self, xy: np.ndarray, tunnels: np.ndarray, angle_threshold: float) -> Steer:
        """``tunnels``: bearings of detected tunnels in the graph's frame."""
        xy = np.asarray(xy, float)[:2]
        d = np.hypot(*(self.pos - xy).T)
        # Move on past every vertex already reached (the nearest one ahead within reach).
        close = np.nonzero(d[self.i :] < self.reach)[0]
        if len(close):
            self.i = min(self.i + int(close[-1]) + 1, len(self.path) - 1)
        last = len(self.path) - 1
        arrived = d[last] < self.arrive
        v = self.pos[self.i] - xy
        bearing = float(np.arctan2(v[1], v[0]))
        t = np.asarray(tunnels, float).reshape(-1)
        follow = False
        if len(t):
            diff = np.abs(wrap_angle(t - bearing))
            k = int(np.argmin(diff))
            if diff[k] <= angle_threshold:
                bearing, follow = float(t[k]), True
        return Steer(bearing, self.path[self.i], follow, bool(arrived))


class Breadcrumbs:
    """Dead-reckoned trail (odometry frame) as a chain graph, for when the mapper has failed."""

    def __init__(self, spacing_m: float) -> None:
        self.spacing = spacing_m
        self.points: list[np.ndarray] = []

    def add(self, xy: np.ndarray) -> bool:
        xy = np.asarray(xy, float)[:2].copy()
        if self.points and np.hypot(*(xy - self.points[-1])) < self.spacing:
            return False
        self.points.append(xy)
        return True

    def length_home(self, xy: np.ndarray) -> float | None:
        """How far retracing the trail home is from ``xy``: to its nearest crumb, then along the chain
        (what the fallback return walks); None before the first crumb."""
        if not self.points:
            return None
        pts = np.asarray(self.points)
        i = int(np.argmin(np.hypot(*(pts - np.asarray(xy, float)[:2]).T)))
        return polyline_length(pts[:i + 1]) + float(np.hypot(*(pts[i] - np.asarray(xy, float)[:2])))

    def graph(self) -> nx.Graph:
        g = nx.Graph()
        for i, p in enumerate(self.points):
            g.add_node(i, position=p)
            if i:
                g.add_edge(i - 1, i, length_m=float(np.hypot(*(p - self.points[i - 1]))))
        return g
