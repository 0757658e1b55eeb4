"""Global frontier memory: the tunnels a robot has seen and not taken, kept in the map frame.

The paper's robot forgets a branch once it has walked past it and goes home at the first dead end;
the teams that explored the most at SubT kept a global picture of what was left (CMU's TARE global
tour, CERBERUS's GBPlanner global graph). Here every persisting frontier track that the exploration
behaviour does not follow becomes a :class:`Frontier`: the point ``lookahead_m`` into the tunnel from
where the robot last saw it, its bearing, and the evidence (sightings, the far returns' depth and
width). A frontier is

- *covered* when a trail point (the robot's own, or a teammate's from the database) comes within
  ``cover_m`` of it: someone has walked there;
- *untraversable* or *unreachable* when the robot went for it and the planner refused the way, or it
  made no progress.

:func:`choose` picks the open frontier nearest over the keyframe graph that still leaves time to get
home; :func:`graph_lengths` and :func:`time_home` are the distances and the return-time estimate the
exploration node uses for both. Algorithms only: the node moves the data.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

from minequad.exploration.config import FrontierConfig
from minequad.geometry import wrap_angle

OPEN, COVERED, UNTRAVERSABLE, UNREACHABLE = "open", "covered", "untraversable", "unreachable"


@dataclass
class Frontier:
    id: int
    xy: np.ndarray  # map frame: lookahead_m into the tunnel from where it was last seen
    bearing: float  # map frame, into the tunnel [rad]
    seen_from: np.ndarray  # map frame
    first_s: float
    last_s: float
    sightings: int = 1
    depth_m: float = 0.0  # mean range of the far returns when last seen
    width: float = 0.0  # angular width of the opening [rad]
    status: str = OPEN
    closed_by: str = ""  # who covered it ("robot2"), or why it was given up

    def as_dict(self) -> dict:
        return {"id": self.id, "xy": [round(float(v), 2) for v in self.xy],
                "bearing_deg": round(float(np.degrees(self.bearing)), 1),
                "seen_from": [round(float(v), 2) for v in self.seen_from], "first_s": round(self.first_s, 2),
                "last_s": round(self.last_s, 2), "sightings": self.sightings,
                "depth_m": round(self.depth_m, 1), "status": self.status, "closed_by": self.closed_by}


class Coverage:
    """Trail stretches (map frame) from any number of sources (robots); which points lie near them."""

    def __init__(self) -> None:
        self._parts: dict[str, dict[int, np.ndarray]] = {}
        self._tree: cKDTree | None = None

    def set(self, source: str, index: int, points: np.ndarray) -> None:
        """Stretch ``index`` of ``source``'s trail (a newer version replaces the older)."""
        self._parts.setdefault(source, {})[index] = np.asarray(points, float).reshape(-1, 2)
        self._tree = None

    def points(self, source: str | None = None) -> np.ndarray:
        ps = [p for s, parts in self._parts.items() if source in (None, s) for p in parts.values()]
        return np.concatenate(ps) if ps else np.zeros((0, 2))

    def __len__(self) -> int:
        return len(self.points())

    def _index(self) -> cKDTree | None:
        if self._tree is None:
            p = self.points()
            self._tree = cKDTree(p) if len(p) else None
        return self._tree

    def near(self, points: np.ndarray, radius_m: float) -> np.ndarray:
        """(N,) bool: which ``points`` lie within ``radius_m`` of a trail point."""
        p = np.asarray(points, float).reshape(-1, 2)
        tree = self._index()
        if tree is None or not len(p):
            return np.zeros(len(p), bool)
        d, _ = tree.query(p, k=1, distance_upper_bound=radius_m)
        return np.isfinite(d)

    def who(self, point: np.ndarray, radius_m: float) -> str:
        """The source whose trail passes within ``radius_m`` of ``point`` ("" if none)."""
        for s in sorted(self._parts):
            p = self.points(s)
            if len(p) and np.min(np.hypot(*(p - point).T)) < radius_m:
                return s
        return ""


@dataclass
class FrontierMemory:
    params: FrontierConfig = field(default_factory=FrontierConfig)

    def __post_init__(self) -> None:
        self.items: dict[int, Frontier] = {}
        self._by_track: dict[int, int] = {}  # live track id -> frontier id
        self._next = 0
        self.version = 0  # bumped on every change that matters to a teammate (new, moved, closed)

    def open(self) -> list[Frontier]:
        return [f for f in self.items.values() if f.status == OPEN]

    def observe(self, now: float, here: np.ndarray, tracks: Iterable[tuple[int, float, float, float]],
                coverage: Coverage) -> list[Frontier]:
        """``tracks``: (track id, bearing in the map frame, depth, width) of the persisting frontier
        tracks not being followed, seen from ``here`` (map frame). Returns the frontiers made new."""
        p = self.params
        here = np.asarray(here, float)[:2]
        new = []
        for tid, bearing, depth, width in tracks:
            xy = here + p.lookahead_m * np.array([np.cos(bearing), np.sin(bearing)])
            f = self.items.get(self._by_track.get(tid, -1))
            if f is None or f.status != OPEN:
                f = self._near_open(xy, bearing)
                if f is None:
                    if coverage.near(xy, p.cover_m)[0]:
                        continue  # a tunnel into walked ground: a loop, not a frontier
                    f = Frontier(self._next, xy, float(bearing), here.copy(), now, now, 0, float(depth),
                                 float(width))
                    self.items[f.id] = f
                    self._next += 1
                    new.append(f)
                self._by_track[tid] = f.id
            f.sightings += 1
            f.last_s = now
            # Keep the view from nearest the opening: walking up to a branch sharpens it, walking away
            # (or on past it) would only move it to where the robot can no longer see into it.
            if f in new or np.hypot(*(here - f.xy)) < np.hypot(*(f.seen_from - f.xy)):
                moved = np.hypot(*(f.xy - xy)) > 1.0
                f.xy, f.bearing, f.seen_from = xy, float(bearing), here.copy()
                f.depth_m, f.width = float(depth), float(width)
                if moved or f in new:
                    self.version += 1
        return new

    def _near_open(self, xy: np.ndarray, bearing: float) -> Frontier | None:
        p = self.params
        best, dbest = None, p.merge_m
        for f in self.items.values():
            if f.status != OPEN or abs(float(wrap_angle(f.bearing - bearing))) > np.radians(p.merge_deg):
                continue
            d = float(np.hypot(*(f.xy - xy)))
            if d < dbest:
                best, dbest = f, d
        return best

    def forget_tracks(self, alive: set[int]) -> None:
        """Tracks deleted by the tracker no longer update their frontier (it stays where last seen)."""
        self._by_track = {t: f for t, f in self._by_track.items() if t in alive}

    def close_covered(self, coverage: Coverage) -> list[Frontier]:
        """Open frontiers a trail point has come near: covered (by whom, in ``closed_by``)."""
        fs = self.open()
        if not fs:
            return []
        hit = coverage.near(np.array([f.xy for f in fs]), self.params.cover_m)
        out = []
        for f, h in zip(fs, hit, strict=True):
            if h:
                self.close(f.id, COVERED, coverage.who(f.xy, self.params.cover_m))
                out.append(f)
        return out

    def close(self, fid: int, status: str, by: str = "") -> None:
        f = self.items[fid]
        if f.status == OPEN:
            f.status, f.closed_by = status, by
            self.version += 1


def edge_lengths(graph: nx.Graph) -> None:
    """Each edge's ``length_m``: the distance between its vertices' positions (in place)."""
    for a, b, e in graph.edges(data=True):
        e["length_m"] = float(np.linalg.norm(np.asarray(graph.nodes[a]["position"][:2], float)
                                             - np.asarray(graph.nodes[b]["position"][:2], float)))


def graph_lengths(graph: nx.Graph, source: int) -> dict[int, float]:
    """Shortest distance over ``graph`` (edge ``length_m``) from ``source`` to every vertex it reaches."""
    if source not in graph:
        return {}
    return dict(nx.single_source_dijkstra_path_length(graph, source, weight="length_m"))


@dataclass(frozen=True)
class GraphPoint:
    """Where a point sits on the keyframe graph: its nearest vertex and how far off it is."""

    vertex: int
    off_m: float


def locate(ids: np.ndarray, pos: np.ndarray, xy: np.ndarray) -> GraphPoint | None:
    """``ids``/``pos``: the graph's vertices and their (N, 2) positions."""
    if not len(ids):
        return None
    d = np.hypot(*(pos - np.asarray(xy, float)[:2]).T)
    k = int(np.argmin(d))
    return GraphPoint(int(ids[k]), float(d[k]))


def time_home(dist_m: float, speed_mps: float, p: FrontierConfig) -> float:
    """Seconds to walk ``dist_m`` home at the measured speed, with the margin."""
    return dist_m / max(speed_mps, p.min_speed_mps) * p.return_factor + p.return_margin_s


@dataclass(frozen=True)
class Choice:
    frontier: Frontier
    vertex: int  # the keyframe to walk to: the walked place nearest the frontier
    distance_m: float  # from here over the graph, to the frontier
    home_m: float  # from the frontier home over the graph


def choose(frontiers: list[Frontier], ids: np.ndarray, pos: np.ndarray, from_here: dict[int, float],
           from_home: dict[int, float], here_off_m: float, speed_mps: float, time_left_s: float | None,
           p: FrontierConfig, why: dict[int, str] | None = None) -> Choice | None:
    """The nearest of ``frontiers`` over the graph that the robot can reach and still be home within
    ``time_left_s`` (None: no time limit to respect), with ``explore_min_s`` of exploring there.
    ``from_here``/``from_home``: graph distances from the robot's and the start's vertices. ``why``
    gets, per frontier passed over, the reason."""
    best: Choice | None = None
    why = {} if why is None else why
    for f in frontiers:
        gp = locate(ids, pos, f.xy)
        if gp is None or gp.vertex not in from_here or gp.vertex not in from_home:
            why[f.id] = "off the keyframe graph"
            continue
        tail = gp.off_m
        d = here_off_m + from_here[gp.vertex] + tail
        home = from_home[gp.vertex] + tail
        if time_left_s is not None:
            # the margin is for the way home only: on the way there the return check keeps watching
            need = d / max(speed_mps, p.min_speed_mps) + p.explore_min_s + time_home(home, speed_mps, p)
            if need > time_left_s:
                why[f.id] = f"{d:.0f} m there, {home:.0f} m home: {need:.0f} s needed"
                continue
        if best is None or d < best.distance_m:
            best = Choice(f, gp.vertex, d, home)
    return best
