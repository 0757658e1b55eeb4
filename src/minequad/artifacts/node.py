"""Thin artifact node: stereo + thermal (+ Bluetooth) in, artifact and phone reports on the Bus.

Subscribes to the robot's ``stereo``, ``thermal``, ``bluetooth`` and ``lidar`` streams (the
LiDAR only for its sweep stamps: the mapper's ``{robot}/map/pose`` is that sweep's pose) and
the mapper's ``{robot}/map/pose``, ``{robot}/map/keyframe`` and ``{robot}/map/pose_graph``.
Each tick (the stereo rate) it segments the newest stereo frame with the thermal image nearest
in time, localises the components, clusters them and publishes
:class:`~minequad.messages.ArtifactReport` on ``{robot}/artifacts/report`` (position
relative to ``.keyframe``; id ``{robot}/a<k>``, re-published with the same id when it changes)
and :class:`~minequad.messages.BluetoothReport` on ``{robot}/artifacts/bluetooth``.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from minequad import topics
from minequad.artifacts import localize
from minequad.artifacts.bluetooth import StrongestSignal
from minequad.artifacts.cluster import ClusterFilter, Detection
from minequad.artifacts.config import ArtifactsConfig
from minequad.artifacts.dataset import network_inputs
from minequad.artifacts.geometry import Rig
from minequad.artifacts.segment import Segmenter
from minequad.backend import Backend
from minequad.messages import (
    ARTIFACT_CLASSES,
    ArtifactReport,
    BluetoothReport,
    BluetoothScan,
    LidarScan,
    Pose,
    PoseGraph,
    StereoFrame,
    ThermalImage,
)
from minequad.runtime import Bus, Node

log = logging.getLogger(__name__)


class ArtifactNode(Node):
    name = "artifacts"
    streams = ("stereo", "thermal", "bluetooth", "lidar")
    start_offset_s = 0.13

    def __init__(self, backend: Backend, robot: str, bus: Bus, config: ArtifactsConfig | None = None,
                 segmenter: Segmenter | None = None) -> None:
        self.robot, self.bus = robot, bus
        self.cfg = cfg = config or ArtifactsConfig()
        self.rate_hz = cfg.rate_hz
        self.segmenter = segmenter or Segmenter(cfg.segmenter.checkpoint, threads=cfg.segmenter.threads)
        self.rig = Rig.from_extrinsics(backend.extrinsics(robot))  # the sim's sites or the robot's mounts
        self.poses = localize.PoseBuffer()
        self.keyframes: dict[int, np.ndarray] = {}
        self.clusters = ClusterFilter(cfg.cluster)
        self.phones = StrongestSignal()
        self.reports: dict[str, ArtifactReport] = {}
        self.detections: list[tuple[float, int, np.ndarray]] = []  # (stamp, class, map position) for scoring
        self.frames = 0
        self.infer_s: list[float] = []
        self._stereo: StereoFrame | None = None
        self._thermal: list[ThermalImage] = []
        self._done = -1.0
        backend.subscribe(robot, "stereo", self._on_stereo)
        backend.subscribe(robot, "thermal", self._on_thermal)
        backend.subscribe(robot, "bluetooth", self._on_bluetooth)
        backend.subscribe(robot, "lidar", self._on_lidar)
        bus.subscribe(topics.MAP_POSE.of(robot), self.poses.add_pose)
        bus.subscribe(topics.MAP_KEYFRAME.of(robot), self._on_keyframe)
        bus.subscribe(topics.MAP_POSE_GRAPH.of(robot), self._on_pose_graph)

    # ------------------------------------------------------------------ inputs
    def _on_stereo(self, msg: StereoFrame) -> None:
        self._stereo = msg

    def _on_thermal(self, msg: ThermalImage) -> None:
        self._thermal = [*self._thermal[-4:], msg]

    def _on_lidar(self, scan: LidarScan) -> None:
        self.poses.add_sweep_stamp(scan.stamp)

    def _on_keyframe(self, msg: Any) -> None:
        self.keyframes.setdefault(int(msg.id), msg.pose.matrix())

    def _on_pose_graph(self, msg: PoseGraph) -> None:
        self.keyframes.update(msg.matrices())
        self.clusters.refresh(self.keyframes)

    def _pose(self, stamp: float) -> np.ndarray | None:
        return self.poses.at(stamp, self.cfg.localize.max_pose_age_s)

    def _on_bluetooth(self, scan: BluetoothScan) -> None:
        m = self._pose(scan.stamp)
        for rep in self.phones.update(scan, None if m is None else Pose.from_matrix(m)):
            self.bus.publish(topics.ARTIFACT_BLUETOOTH.of(self.robot), rep)

    # ------------------------------------------------------------------ work
    def tick(self, now: float) -> None:
        st = self._stereo
        if st is None or st.stamp <= self._done or not self._thermal:
            return
        self._done = st.stamp
        th = min(self._thermal, key=lambda m: abs(m.stamp - st.stamp))
        self.process(st, th)

    def process(self, stereo: StereoFrame, thermal: ThermalImage) -> list[ArtifactReport]:
        """Segment, localise and cluster one frame; returns the reports published for it."""
        size = self.cfg.segmenter.size
        t0 = time.perf_counter()
        rgb, ir, depth = network_inputs(stereo, thermal, size, self.cfg.segmenter.fallback_m,
                                        self.rig.boson_from_zed)
        mask = self.segmenter.predict(rgb, ir)
        self.infer_s.append(time.perf_counter() - t0)
        self.frames += 1
        self.last_mask = mask
        dets = localize.components(mask, depth, stereo.intrinsics.scaled(*size), self.cfg.localize)
        pose = self._pose(stereo.stamp)
        if not dets or pose is None:
            return []
        for d in dets:
            p_map = localize.camera_to_map(d.point, pose, self.rig.lidar_from_zed)
            self.detections.append((stereo.stamp, d.class_id, p_map))
            kf = localize.nearest_keyframe(self.keyframes, p_map)
            rel = localize.relative_to(self.keyframes[kf], p_map) if kf >= 0 else p_map
            self.clusters.add(Detection(stereo.stamp, d.class_id, kf, rel), self.keyframes)
        out = []
        for c in self.clusters.changed():
            kf = localize.nearest_keyframe(self.keyframes, c.position)
            rel = localize.relative_to(self.keyframes[kf], c.position) if kf >= 0 else c.position
            rep = ArtifactReport(id=f"{self.robot}/a{c.index}", type=ARTIFACT_CLASSES[c.class_id],
                                 position=np.asarray(rel, float), stamp=float(stereo.stamp),
                                 confidence=float(c.confidence), keyframe=int(kf))
            self.reports[rep.id] = rep
            self.bus.publish(topics.ARTIFACT_REPORT.of(self.robot), rep)
            out.append(rep)
        return out

    def map_position(self, rep: ArtifactReport) -> np.ndarray:
        """A report's map-frame position with the keyframe poses this node knows."""
        if rep.keyframe < 0:
            return np.asarray(rep.position, float)
        k = self.keyframes[rep.keyframe]
        return k[:3, :3] @ rep.position + k[:3, 3]


__all__ = ["ArtifactNode", "BluetoothReport"]
