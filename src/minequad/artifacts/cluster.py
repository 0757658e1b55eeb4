"""The detection filter (paper Sec. VII-A): many detections of one artifact become one report.

Detections of the same class within ``distance_m`` of a cluster's position join it (the nearest
such cluster); others start a new cluster. Positions are kept relative to their keyframes and
re-placed with the keyframes' newest poses, so a pose-graph update moves clusters consistently.
A cluster's confidence is the paper's ratio: its detections (those in agreement with the
threshold) over all detections of its class in the time window around it. Outliers (false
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


@dataclass
class Cluster:
    index: int
    class_id: int
    members: list[Detection] = field(default_factory=list)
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

    def map_position(self, d: Detection, keyframes: dict[int, np.ndarray]) -> np.ndarray:
        if d.keyframe < 0 or d.keyframe not in keyframes:
            return d.position
        k = keyframes[d.keyframe]
        return k[:3, :3] @ d.position + k[:3, 3]

    def add(self, d: Detection, keyframes: dict[int, np.ndarray]) -> Cluster:
        """Put ``d`` in a cluster; returns that cluster (positions and confidences refreshed)."""
        self.detections.append(d)
        p = self.map_position(d, keyframes)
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
        self.refresh(keyframes)
        return best

    def refresh(self, keyframes: dict[int, np.ndarray]) -> None:
        """Re-place every cluster with the current keyframe poses and recompute confidences."""
        stamps = np.array([d.stamp for d in self.detections])
        classes = np.array([d.class_id for d in self.detections])
        half = 0.5 * self.cfg.window_s
        for c in self.clusters:
            pts = np.array([self.map_position(m, keyframes) for m in c.members])
            c.position = np.median(pts, axis=0)
            agree = int(np.sum(np.linalg.norm(pts - c.position, axis=1) <= self.cfg.distance_m))
            in_window = (classes == c.class_id) & (stamps >= c.first - half) & (stamps <= c.last + half)
            c.confidence = agree / max(int(in_window.sum()), 1)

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
