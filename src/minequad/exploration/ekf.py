"""Tunnel bearing tracks: one 1-D EKF per tunnel (paper Sec. IV-A).

The state of a track is the bearing of a tunnel axis in the odometry frame (so the robot's own
rotation does not move it) and its variance. The bearing is an angle: innovations are wrapped into
[-pi, pi). A centroid is associated with a track when it lies within the track's bearing uncertainty
(``gate_sigmas`` standard deviations of the innovation); unassociated centroids start tracks. A
track whose standard deviation first drops below ``frontier_sigma_deg`` is published as a "new
frontier"; a track not observed for ``max_age_s`` is deleted (:class:`TrackingConfig`).

Prediction: a tunnel is modelled as a point down its axis at the range its component was seen at (the
mean range of its far returns). When the robot moves by (dx, dy) the bearing to that point becomes
atan2(r sin b - dy, r cos b - dx): a side branch sweeps round as the robot walks past it. The variance
is propagated through the Jacobian of that map, plus random-walk process noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from minequad.exploration.config import TrackingConfig
from minequad.geometry import wrap_angle


@dataclass
class Track:
    id: int
    bearing: float  # odometry frame [rad]
    var: float  # [rad^2]
    born: float
    last_seen: float
    hits: int = 1
    frontier: bool = False  # variance went below the frontier threshold at least once
    width: float = 0.0
    depth: float = 0.0


@dataclass
class Update:
    """What one update did: ``new_frontiers`` are the tracks that just became frontiers."""

    new_frontiers: list[Track] = field(default_factory=list)
    deleted: list[Track] = field(default_factory=list)
    associated: dict[int, int] = field(default_factory=dict)  # measurement index -> track id


class BearingTracker:
    """Every tunnel bearing being tracked; ``cfg`` speaks degrees, the filter runs in rad^2."""

    def __init__(self, cfg: TrackingConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else TrackingConfig()
        self.tracks: dict[int, Track] = {}
        self._next = 0
        self._t: float | None = None

    @property
    def init_var(self) -> float:
        return math.radians(self.cfg.init_sigma_deg) ** 2

    @property
    def meas_var(self) -> float:
        return math.radians(self.cfg.meas_sigma_deg) ** 2

    @property
    def process_var_per_s(self) -> float:
        return math.radians(self.cfg.process_sigma_deg_per_sqrt_s) ** 2

    @property
    def frontier_var(self) -> float:
        return math.radians(self.cfg.frontier_sigma_deg) ** 2

    def predict(self, now: float, motion: np.ndarray | None = None) -> None:
        """To ``now``, the robot having moved by ``motion`` (dx, dy, odometry frame) since the last call."""
        dt = 0.0 if self._t is None else max(0.0, now - self._t)
        self._t = now
        for tr in self.tracks.values():
            if motion is not None and tr.depth > 0:
                dx, dy = float(motion[0]), float(motion[1])
                r, c, s = tr.depth, np.cos(tr.bearing), np.sin(tr.bearing)
                px, py = r * c - dx, r * s - dy
                n2 = px * px + py * py
                if n2 > 1e-6:
                    jac = (r * r - r * (c * dx + s * dy)) / n2
                    tr.bearing = float(np.arctan2(py, px))
                    tr.depth = float(np.sqrt(n2))
                    tr.var *= jac * jac
            tr.var += self.process_var_per_s * dt

    def update(
        self,
        now: float,
        bearings: np.ndarray,
        widths: np.ndarray | None = None,
        depths: np.ndarray | None = None,
        motion: np.ndarray | None = None,
    ) -> Update:
        """Predict to ``now`` (the robot moved by ``motion`` since the last update), associate
        ``bearings`` (odometry frame), correct, spawn, delete."""
        c = self.cfg
        meas_var, frontier_var = self.meas_var, self.frontier_var
        self.predict(now, motion)
        z = np.asarray(bearings, float).reshape(-1)
        out = Update()
        # Greedy nearest-neighbour association in normalised innovation, each side used once.
        pairs = []
        for i, zi in enumerate(z):
            for tr in self.tracks.values():
                nu = float(wrap_angle(zi - tr.bearing))
                s = tr.var + meas_var
                if abs(nu) <= c.gate_sigmas * np.sqrt(s):  # |innovation| <= gate * sqrt(P + R)
                    pairs.append((nu * nu / s, i, tr.id))
        used_z, used_t = set(), set()
        for _, i, tid in sorted(pairs):
            if i in used_z or tid in used_t:
                continue
            used_z.add(i)
            used_t.add(tid)
            tr = self.tracks[tid]
            nu = float(wrap_angle(z[i] - tr.bearing))
            k = tr.var / (tr.var + meas_var)
            tr.bearing = float(wrap_angle(tr.bearing + k * nu))
            tr.var = (1.0 - k) * tr.var
            tr.last_seen, tr.hits = now, tr.hits + 1
            if widths is not None:
                tr.width = float(widths[i])
            if depths is not None:
                tr.depth = float(depths[i])
            out.associated[i] = tid
            if not tr.frontier and tr.var < frontier_var:
                tr.frontier = True
                out.new_frontiers.append(tr)
        for i, zi in enumerate(z):
            if i in used_z:
                continue
            tr = Track(
                self._next,
                float(wrap_angle(zi)),
                self.init_var,
                now,
                now,
                width=float(widths[i]) if widths is not None else 0.0,
                depth=float(depths[i]) if depths is not None else 0.0,
            )
            self.tracks[tr.id] = tr
            out.associated[i] = tr.id
            self._next += 1
        for tid in [t for t, tr in self.tracks.items() if now - tr.last_seen > c.max_age_s]:
            out.deleted.append(self.tracks.pop(tid))
        return out

    def frontiers(self) -> list[Track]:
        """Tracks confirmed as frontiers and still alive."""
        return [t for t in self.tracks.values() if t.frontier]
