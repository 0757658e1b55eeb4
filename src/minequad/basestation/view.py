"""The operator's view, read from the basestation's own database (paper Sec. VI, VIII, Fig. 4).

After sync the basestation's SQLite holds every robot's table. Per robot the view takes the newest
pose graph and every keyframe's newest version, and places the keyframe depths at the newest poses
(a pose update needs no depth retransmission): the global point cloud. Artifact reports are placed
the same way: an ``ArtifactReport`` is relative to its keyframe (``keyframe = -1``: the map frame), so
a report moves with its keyframe when the robot's map is re-optimised. Each robot's mapper starts at
the backend's initial pose (the staging-area pose: what DARPA's gate calibration gives a real team),
so its map frame is the mine frame and reports score directly against ``mine.json``. Depths become
points with the beam angles each keyframe row carries (the robot's own LiDAR's). Each robot's newest
global frontier set (with its claim) and its walked trail are 2-D map-frame rows, shown as they came.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from minequad.basestation.config import BasestationConfig
from minequad.basestation.scoring import Match, score, truth_from_mine
from minequad.db.config import DatabaseConfig
from minequad.db.store import Database
from minequad.db.translators import DecodeError, Translators
from minequad.geometry import polyline_length, pose_to_matrix
from minequad.messages import (
    ArtifactReport,
    BluetoothReport,
    FrontierSet,
    Keyframe,
    MissionStatus,
    PoseGraph,
    RobotState,
    Trail,
)

log = logging.getLogger(__name__)


# ---------------------------------------------------------------- plain functions
def keyframe_poses(keyframes: dict[int, Keyframe], graph: PoseGraph | None) -> dict[int, np.ndarray]:
    """Keyframe id -> 4x4 map pose: the newest pose graph's where it has the keyframe, else the pose the
    keyframe was sent with."""
    poses = {i: k.pose.matrix() for i, k in keyframes.items()}
    if graph is not None:
        for i, p in zip(graph.node_ids, graph.poses, strict=True):
            poses[int(i)] = pose_to_matrix(p[:3], p[3:])
    return poses


def place(report: ArtifactReport, poses: dict[int, np.ndarray]) -> np.ndarray | None:
    """Map-frame position of a report: keyframe pose * relative position; None while its keyframe's
    pose has not arrived."""
    p = np.asarray(report.position, float)
    if report.keyframe < 0:
        return p.copy()
    T = poses.get(int(report.keyframe))
    return None if T is None else T[:3, :3] @ p + T[:3, 3]


def downsample_steps(full: tuple[int, int], shape: tuple[int, int]) -> tuple[int, int]:
    """Row and column steps that turn the LiDAR's full image into a keyframe PNG of ``shape``
    (``depth[::row_step, ::col_step]``)."""
    out = []
    for n, m in zip(full, shape, strict=True):
        s = next((s for s in range(1, n + 1) if -(-n // s) == m), None)
        if s is None:
            raise ValueError(f"keyframe PNG of shape {shape} is no downsampling of the {full} LiDAR image")
        out.append(s)
    return out[0], out[1]


def voxel_thin(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point per occupied voxel (the first), for display."""
    if len(points) == 0:
        return points
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, idx = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(idx)]


def topological_graph(graph: PoseGraph | None, poses: dict[int, np.ndarray]) -> nx.Graph:
    """Keyframes at their poses, joined by the pose graph's edges; an edge keeps its kind (icp, odom,
    loop; None for rows written before kinds were kept), a loop closure or ICP edge over an odometry
    one between the same two keyframes."""
    g = nx.Graph()
    for i, T in poses.items():
        g.add_node(i, position=T[:3, 3].copy())
    if graph is not None:
        kinds = graph.kinds or (None,) * len(graph.edges)
        for (i, j), kind in zip(graph.edges, kinds, strict=True):
            i, j = int(i), int(j)
            if i in g and j in g and not (kind == "odom" and g.has_edge(i, j)):
                g.add_edge(i, j, kind=kind)
    return g


def join_trail(stretches: list[Trail]) -> np.ndarray:
    """The walked trail (N,2): the stretches' points in index order (each the newest version)."""
    parts = [t.points for t in sorted(stretches, key=lambda t: t.index)]
    return np.concatenate(parts).reshape(-1, 2) if parts else np.zeros((0, 2))


def keyframe_steps(kf: Keyframe, full: tuple[int, int], shape: tuple[int, int]) -> tuple[int, int]:
    """The keyframe's row and column steps: as recorded in its row, else inferred from the PNG shape."""
    if kf.row_step > 0 and kf.col_step > 0:
        return kf.row_step, kf.col_step
    return downsample_steps(full, shape)


# ---------------------------------------------------------------- the view
@dataclass
class PlacedArtifact:
    robot: str
    report: ArtifactReport
    position: np.ndarray | None  # map frame; None until its keyframe is known
    hash: bytes
    acked: bool = False
    match: Match | None = None


@dataclass
class RobotView:
    name: str
    keyframes: dict[int, Keyframe] = field(default_factory=dict)
    keyframe_rows: dict[int, bytes] = field(default_factory=dict)  # id -> hash of the row it came in
    graph: PoseGraph | None = None
    poses: dict[int, np.ndarray] = field(default_factory=dict)
    artifacts: list[PlacedArtifact] = field(default_factory=list)
    bluetooth: list[tuple[BluetoothReport, bytes]] = field(default_factory=list)
    status: RobotState | None = None
    mission: MissionStatus | None = None
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    frontiers: FrontierSet | None = None  # the newest global frontier set and its claim
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # map frame, walked drifts
    rows: int = 0
    bytes: int = 0

    @property
    def topology(self) -> nx.Graph:
        return topological_graph(self.graph, self.poses)


@dataclass
class Snapshot:
    stamp: float
    robots: dict[str, RobotView]
    truth: list[tuple[str, np.ndarray]]
    radius_m: float

    @property
    def artifacts(self) -> list[PlacedArtifact]:
        return sorted((a for v in self.robots.values() for a in v.artifacts), key=lambda a: a.report.stamp)

    def summary(self) -> dict:
        arts = self.artifacts
        placed = [a for a in arts if a.position is not None]
        return {
            "stamp": round(self.stamp, 2),
            "robots": {
                n: {
                    "keyframes": len(v.keyframes),
                    "pose_graph_nodes": 0 if v.graph is None else len(v.graph.node_ids),
                    "artifacts": len(v.artifacts),
                    "bluetooth": len(v.bluetooth),
                    "rows": v.rows,
                    "bytes": v.bytes,
                    "state": None if v.mission is None else v.mission.label,
                    "frontiers_open": 0 if v.frontiers is None else len(v.frontiers.open_xy()),
                    "claim": None if v.frontiers is None or v.frontiers.claim < 0 else v.frontiers.claim,
                    "trail_m": round(polyline_length(v.trail), 1),
                }
                for n, v in self.robots.items()
            },
            "reports": len(arts),
            "placed": len(placed),
            "acked": sum(a.acked for a in arts),
            # ground truth, for evaluation: the clusters that would score if each were reported in turn
            # (what the report manager could reach; its own score is the command post's)
            "clusters_scoring": sum(a.match is not None and a.match.artifact is not None for a in arts),
            "artifacts_in_mine": len(self.truth),
            "scoring": [
                {
                    "robot": a.robot,
                    "id": a.report.id,
                    "type": a.report.type,
                    "error_m": round(a.match.distance_m, 2),
                }
                for a in arts
                if a.match is not None and a.match.artifact is not None
            ],
        }


class Basestation:
    """Reads the basestation's database into :class:`Snapshot` s; caches decoded keyframe depths."""

    def __init__(
        self, db: Database, mine_meta: dict | None = None, cfg: BasestationConfig | None = None
    ) -> None:
        self.db, self.cfg = db, cfg or BasestationConfig()
        self.tr = Translators(DatabaseConfig().features)
        self.truth = truth_from_mine(mine_meta) if mine_meta else []
        self._depth: dict[bytes, np.ndarray] = {}
        self._projections: dict[bytes, Any] = {}
        # (table, report id) -> (the newest version looked at, the newest JPEG up to it)
        self._thumbs: dict[tuple[str, str], tuple[bytes | None, bytes]] = {}

    def projection(self, kf: Keyframe) -> Any:
        """The projection of the LiDAR image ``kf`` was cut from: its own beam angles, as the robot
        measured them (a real OS-1's differ from the simulator's); rows written before keyframes carried
        them get the OS-1 64 x 1024 geometry the robots had then."""
        from minequad.mapping.geometry import Projection

        if kf.elevations is None or kf.azimuths is None:
            key = b"legacy"
            if key not in self._projections:
                from minequad.sensors.lidar import LidarConfig, beam_angles

                log.warning("keyframe rows without beam angles: placing them with the OS-1 64x1024 geometry")
                self._projections[key] = Projection(*beam_angles(LidarConfig()))
            return self._projections[key]
        key = np.asarray(kf.elevations, np.float64).tobytes() + np.asarray(kf.azimuths, np.float64).tobytes()
        if key not in self._projections:
            self._projections[key] = Projection(kf.elevations, kf.azimuths)
        return self._projections[key]

    def _decode(self, row):
        try:
            return self.tr.read(row)
        except (DecodeError, KeyError) as e:
            log.warning("row %s (%s/%s) does not decode: %s", row.hex, row.table, row.feature, e)
            return None

    def read_robot(self, name: str) -> RobotView:
        db = self.db
        v = RobotView(name)
        for row in db.list(table=name, feature="keyframe", latest_only=True):
            kf = self._decode(row)
            if kf is not None:
                v.keyframes[kf.id] = kf
                v.keyframe_rows[kf.id] = row.hash
        row = db.latest(name, "pose_graph")
        v.graph = self._decode(row) if row is not None else None
        v.poses = keyframe_poses(v.keyframes, v.graph)
        for row in db.list(table=name, feature="artifact", latest_only=True):
            rep = self._decode(row)
            if rep is not None:
                rep = self._with_thumbnail(name, row, rep)
                v.artifacts.append(
                    PlacedArtifact(name, rep, place(rep, v.poses), row.hash, db.is_acked(row.hash))
                )
        for row in db.list(table=name, feature="bluetooth", latest_only=True):
            rep = self._decode(row)
            if rep is not None:
                v.bluetooth.append((rep, row.hash))
        states = [s for s in (self._decode(r) for r in db.versions(name, "status")) if s is not None]
        if states:
            v.status = states[-1]
            v.trajectory = np.array([s.pose.position for s in states], float)
        row = db.latest(name, "mission")
        v.mission = self._decode(row) if row is not None else None
        row = db.latest(name, "frontier")
        v.frontiers = self._decode(row) if row is not None else None
        stretches = (self._decode(r) for r in db.list(table=name, feature="trail", latest_only=True))
        v.trail = join_trail([t for t in stretches if t is not None])
        rows = db.list(table=name)
        v.rows, v.bytes = len(rows), sum(len(r.data) for r in rows)
        return v

    def _with_thumbnail(self, table: str, row: Any, rep: ArtifactReport) -> ArtifactReport:
        """``rep`` (the newest version, ``row``) with the newest thumbnail of its report: a robot sends
        one only when its view improves, so newer versions may carry none. Versions are read back
        only as far as the last one looked at."""
        key = (table, rep.id)
        seen, jpeg = self._thumbs.get(key, (None, b""))
        if rep.thumbnail:
            jpeg = rep.thumbnail
        elif seen != row.hash:
            for r in reversed(self.db.versions(table, "artifact", rep.id)):
                if r.hash == seen:
                    break
                o = self._decode(r)
                if o is not None and o.thumbnail:
                    jpeg = o.thumbnail
                    break
        self._thumbs[key] = (row.hash, jpeg)
        return dataclasses.replace(rep, thumbnail=jpeg) if jpeg and not rep.thumbnail else rep

    def snapshot(self, stamp: float = 0.0) -> Snapshot:
        robots = {t: self.read_robot(t) for t in self.db.tables() if t != self.db.basestation}
        snap = Snapshot(stamp, robots, self.truth, self.cfg.score_radius_m)
        placed = [a for a in snap.artifacts if a.position is not None]
        for a, m in zip(
            placed,
            score([(a.report.type, a.position) for a in placed], self.truth, self.cfg.score_radius_m),
            strict=True,
        ):
            a.match = m
        return snap

    def ack_shown(self, snap: Snapshot) -> int:
        """Ack (paper Sec. VIII: the basestation's Ack field) every report row the operator was shown:
        placed artifacts and Bluetooth reports. Acks travel back to the robots on the next syncs."""
        n = 0
        hashes = [a.hash for a in snap.artifacts if a.position is not None]
        hashes += [h for v in snap.robots.values() for _, h in v.bluetooth]
        for h in hashes:
            if not self.db.is_acked(h):
                self.db.ack(h, stamp=snap.stamp)
                n += 1
        for a in snap.artifacts:
            a.acked = self.db.is_acked(a.hash)
        return n

    def depth(self, view: RobotView, i: int) -> np.ndarray:
        from minequad.mapping.export import png_to_depth

        key = view.keyframe_rows[i]
        d = self._depth.get(key)
        if d is None:
            d = self._depth[key] = png_to_depth(view.keyframes[i].png)
        return d

    def cloud(self, view: RobotView, thin: bool = True) -> np.ndarray:
        """The robot's part of the global cloud: every keyframe depth at its newest pose (thinned to
        ``cloud_voxel_m`` for display unless ``thin`` is False)."""
        from minequad.mapping.export import keyframe_cloud

        parts = []
        for i in sorted(view.keyframes):
            d = self.depth(view, i)
            try:
                proj = self.projection(view.keyframes[i])
                rs, cs = keyframe_steps(view.keyframes[i], proj.shape, d.shape)
            except ValueError as e:
                log.warning("%s keyframe %d: %s", view.name, i, e)
                continue
            pts = keyframe_cloud(d, proj, view.poses[i], rs, cs)
            parts.append(voxel_thin(pts, self.cfg.cloud_voxel_m) if thin else pts)
        if not parts:
            return np.zeros((0, 3))
        pts = np.concatenate(parts)
        return voxel_thin(pts, self.cfg.cloud_voxel_m) if thin else pts
