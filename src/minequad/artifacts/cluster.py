"""The detection filter (paper Sec. VII-A): many detections of one artifact become one report.

Detections of the same class within ``distance_m`` of a cluster's position join it (the nearest
such cluster); others start a new cluster. Positions are kept relative to their keyframes and
re-placed with the keyframes' newest poses, so a pose-graph update moves clusters consistently.
A cluster's confidence is the paper's ratio: its detections (those in agreement with the
threshold) over all detections of its class in the time window around it.

Each detection's map position is computed once and kept until the pose of its keyframe changes (a
new pose graph), so a frame costs a few array operations per cluster, not one re-placement per
detection ever made. Outliers (false
positives, badly ranged detections) stay clusters of their own with a low confidence: the operator
decides.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from minequad.artifacts.config import ClusterConfig


@dataclass
class Detection:
    stamp: float
    class_id: int
    keyframe: int  # -1: ``position`` is in the map frame
    position: np.ndarray  # relative to the keyframe
    pixels: int = 0  # the component's size in the mask
    range_m: float = 0.0  # from the camera
    ir_c: float = float("nan")  # its temperature (nan: no thermal camera)


@dataclass
class Cluster:
    index: int
    class_id: int
    members: list[Detection] = field(default_factory=list)
    member_index: list[int] = field(default_factory=list)  # the members' indices in the filter's detections
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))  # map frame, median of members
    confidence: float = 0.0
    reported: tuple[float, np.ndarray] | None = None  # (confidence, position) last published

    @property
    def first(self) -> float:
        return self.members[0].stamp

    @property
    def last(self) -> float:
        return self.members[-1].stamp


class ClusterFilter:
    def __init__(self, config: ClusterConfig | None = None) -> None:
        self.cfg = config or ClusterConfig()
        self.clusters: list[Cluster] = []
        self.detections: list[Detection] = []
        # per detection (the first len(detections) rows; grown by doubling): its map position as of
        # ``_placed_with`` (keyframe -> the pose it was placed with, None: absent then), stamp, class
        self._placed = np.zeros((16, 3))
        self._stamps = np.zeros(16)
        self._classes = np.zeros(16, np.int64)
        self._placed_with: dict[int, np.ndarray | None] = {}
        self._kf_clusters: dict[int, set[int]] = {}  # keyframe -> the clusters with members placed by it

    def map_position(self, d: Detection, keyframes: dict[int, np.ndarray]) -> np.ndarray:
        if d.keyframe < 0 or d.keyframe not in keyframes:
            return d.position
        k = keyframes[d.keyframe]
        return k[:3, :3] @ d.position + k[:3, 3]

    def add(self, d: Detection, keyframes: dict[int, np.ndarray]) -> Cluster:
        """Put ``d`` in a cluster; returns that cluster (positions and confidences refreshed)."""
        stale = self._replace_moved(keyframes)
        i = len(self.detections)
        self.detections.append(d)
        p = self.map_position(d, keyframes)
        if i == len(self._stamps):
            self._placed = np.vstack([self._placed, np.zeros_like(self._placed)])
            self._stamps = np.concatenate([self._stamps, np.zeros_like(self._stamps)])
            self._classes = np.concatenate([self._classes, np.zeros_like(self._classes)])
        self._placed[i], self._stamps[i], self._classes[i] = p, d.stamp, d.class_id
        if d.keyframe >= 0 and d.keyframe not in self._placed_with:
            k = keyframes.get(d.keyframe)
            self._placed_with[d.keyframe] = None if k is None else k.copy()
        best, best_d = None, self.cfg.distance_m
        for c in self.clusters:
            if c.class_id != d.class_id:
                continue
            dist = float(np.linalg.norm(c.position - p))
            if dist <= best_d:
                best, best_d = c, dist
        if best is None:
            best = Cluster(len(self.clusters), d.class_id)
            self.clusters.append(best)
        best.members.append(d)
        best.member_index.append(i)
        if d.keyframe >= 0:
            self._kf_clusters.setdefault(d.keyframe, set()).add(best.index)
        # what ``d`` changes: its cluster, and the confidence of every cluster of its class whose time
        # window it falls in (it counts in their denominator); plus those whose keyframes moved
        half = 0.5 * self.cfg.window_s
        stale |= {best.index} | {c.index for c in self.clusters if c.class_id == d.class_id
                                 and c.first - half <= d.stamp <= c.last + half}
        self._update_clusters(stale)
        return best

    def refresh(self, keyframes: dict[int, np.ndarray]) -> None:
        """Re-place every cluster with the current keyframe poses and recompute confidences."""
        self._update_clusters(self._replace_moved(keyframes))

    def _replace_moved(self, keyframes: dict[int, np.ndarray]) -> set[int]:
        """Re-place the detections whose keyframe's pose is not the one they were placed with; returns
        the indices of the clusters that have such members."""
        moved = set()
        for k, used in self._placed_with.items():
            now = keyframes.get(k)
            if (now is None) != (used is None) or (now is not None and not np.array_equal(now, used)):
                moved.add(k)
        if not moved:
            return set()
        for i, d in enumerate(self.detections):
            if d.keyframe in moved:
                self._placed[i] = self.map_position(d, keyframes)
        for k in moved:
            now = keyframes.get(k)
            self._placed_with[k] = None if now is None else now.copy()
        return set().union(*(self._kf_clusters.get(k, set()) for k in moved))

    def _update_clusters(self, which: set[int]) -> None:
        """Position (median of its members) and confidence of the clusters ``which``."""
        half = 0.5 * self.cfg.window_s
        n = len(self.detections)
        stamps, classes = self._stamps[:n], self._classes[:n]
        for c in (self.clusters[i] for i in sorted(which)):
            pts = self._placed[c.member_index]
            c.position = np.median(pts, axis=0)
            agree = int(np.sum(np.linalg.norm(pts - c.position, axis=1) <= self.cfg.distance_m))
            in_window = (classes == c.class_id) & (stamps >= c.first - half) & (stamps <= c.last + half)
            c.confidence = agree / max(int(in_window.sum()), 1)

    def evidence(self, c: Cluster) -> dict[str, float]:
        """What a cluster's report rests on (the features of :mod:`minequad.artifacts.confidence`):
        how many detections and frames over how long, how tightly they agree, the largest and nearest
        view, its temperature, and how many detections of other classes lie at the same place."""
        n = len(self.detections)
        pts = self._placed[c.member_index]
        spread = np.linalg.norm(pts - c.position, axis=1)
        near = np.linalg.norm(self._placed[:n] - c.position, axis=1) <= self.cfg.distance_m
        other = int(np.count_nonzero(near & (self._classes[:n] != c.class_id)))
        irs = [m.ir_c for m in c.members if np.isfinite(m.ir_c)]
        out = {
            "detections": float(len(c.members)),
            "frames": float(len({m.stamp for m in c.members})),
            "span_s": float(c.last - c.first),
            "ratio": float(c.confidence),
            "spread_m": float(np.median(spread)),
            "pixels_max": float(max(m.pixels for m in c.members)),
            "range_min_m": float(min(m.range_m for m in c.members)),
            "other_classes": other / float(other + len(c.members)),
        }
        if irs:  # absent without a thermal camera
            out["ir_max_c"] = float(max(irs))
        return out

    def changed(self, min_move_m: float = 0.2, min_confidence: float = 0.05) -> list[Cluster]:
        """Clusters to (re-)publish: new ones with enough detections, or ones whose position moved
        or confidence changed since they were last published. Marks them published."""
        out = []
        for c in self.clusters:
            if len(c.members) < self.cfg.min_detections:
                continue
            r = c.reported
            if (r is None or abs(c.confidence - r[0]) >= min_confidence
                    or np.linalg.norm(c.position - r[1]) >= min_move_m):
                c.reported = (c.confidence, c.position.copy())
                out.append(c)
        return out
