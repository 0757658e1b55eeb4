"""Thin mapping node: Backend streams in, mapper out, results on the Bus.

Subscribes to the robot's ``imu``, ``odom`` and ``lidar`` streams (not ``odom``
with ``odometry: none``: the real robot has no T265 driver); each sweep runs the
mapper at once (the LiDAR sets the rate). A sweep the mapper cannot use or a
pose-graph update GTSAM fails on is dropped, logged and counted in ``stats()``:
the mapper keeps its last good state and the robot carries on. Publishes on the Bus:
``<robot>/map/pose`` (:class:`minequad.messages.Pose`, world from LiDAR at the
sweep start, every sweep), ``<robot>/map/keyframe`` (a finished keyframe, a
:class:`minequad.messages.Keyframe`: index, stamp, pose, 16-bit PNG depth, beam angles, the row the
database stores) and ``<robot>/map/pose_graph`` (the
optimised graph, a :class:`minequad.messages.PoseGraph`, after every new keyframe); the topics
are declared in :mod:`minequad.topics`.

The sensor mounts come from the backend (``extrinsics``), and so does the start: world from
LiDAR is the backend's ``initial_pose`` (body) times the LiDAR mount, or the mount alone (the world
is the body frame at the start) where the platform knows no start pose.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from minequad import topics
from minequad.backend import Backend
from minequad.mapping import export
from minequad.mapping.config import MapperConfig
from minequad.mapping.mapper import Mapper, SweepResult
from minequad.mapping.posegraph import GraphError
from minequad.messages import Imu, Keyframe, LidarScan, OdomPose, Pose
from minequad.runtime import Bus, Node

log = logging.getLogger(__name__)


class MappingNode(Node):
    name = "mapping"
    streams = ("imu", "odom", "lidar")  # not odom with odometry: none
    rate_hz = 10.0  # bookkeeping only: the work happens on each sweep's arrival

    def __init__(
        self,
        backend: Backend,
        robot: str,
        bus: Bus,
        config: MapperConfig | None = None,
        initial_pose: np.ndarray | None = None,
    ) -> None:
        """``initial_pose``: world from LiDAR (4x4) at the first sweep; None: from the backend."""
        self.robot, self.bus = robot, bus
        ext = backend.extrinsics(robot)
        if initial_pose is None:
            start = backend.initial_pose(robot)
            initial_pose = ext["lidar"].matrix() if start is None else start.matrix() @ ext["lidar"].matrix()
        self.mapper = Mapper(config, initial_pose, ext)
        self.last: SweepResult | None = None
        self.errors = 0  # sweeps dropped for bad input
        self.graph_errors = 0  # sweeps dropped because the pose-graph update failed
        self.odom_messages = 0
        self._warned_no_odom = False
        backend.subscribe(robot, "imu", self._on_imu)
        if self.mapper.cfg.odometry != "none":
            backend.subscribe(robot, "odom", self._on_odom)
        backend.subscribe(robot, "lidar", self._on_lidar)

    def _on_imu(self, msg: Imu) -> None:
        self.mapper.add_imu(msg)

    def _on_odom(self, msg: OdomPose) -> None:
        self.odom_messages += 1
        self.mapper.add_odom(msg)

    def _on_lidar(self, scan: LidarScan) -> None:
        if self.mapper.cfg.odometry == "t265" and not self.odom_messages and not self._warned_no_odom:
            self._warned_no_odom = True
            log.warning("%s: odometry: t265 but no odom message has arrived; mapping without it", self.robot)
        try:
            res = self.mapper.process(scan)
        except ValueError as e:  # a bad sweep is dropped, not fatal to the robot
            self.errors += 1
            log.warning("%s: sweep at %.3f dropped: %s", self.robot, scan.stamp, e)
            return
        except GraphError as e:  # GTSAM failed; the mapper rolled back to its last good graph
            self.graph_errors += 1
            log.error("%s: sweep at %.3f dropped: %s", self.robot, scan.stamp, e)
            return
        self.last = res
        self.bus.publish(topics.MAP_POSE.of(self.robot), Pose.from_matrix(res.pose))
        if res.new_keyframe and res.keyframe > 0:
            self._publish_finished(res.keyframe - 1, scan.stamp)

    def _publish_finished(self, index: int, stamp: float) -> None:
        kf = self.mapper.keyframes[index]
        cfg = self.mapper.cfg
        pose = Pose.from_matrix(kf.pose)
        png = export.depth_to_png(kf.depth, cfg.png_row_step, cfg.png_col_step)
        self.bus.publish(
            topics.MAP_KEYFRAME.of(self.robot),
            Keyframe(index, kf.stamp, pose, png, cfg.png_row_step, cfg.png_col_step,
                     self.mapper.projection.elevations, self.mapper.projection.azimuths),
        )
        graph = export.pose_graph_message(self.mapper.graph, self.robot, stamp)
        self.bus.publish(topics.MAP_POSE_GRAPH.of(self.robot), graph)

    def tick(self, now: float) -> None:
        return None

    def stats(self) -> dict[str, Any]:
        return {
            **self.mapper.summary(),
            "dropped_sweeps": self.errors + self.graph_errors,
            "graph_errors": self.graph_errors,
            "odom_messages": self.odom_messages,
        }
