"""Writers: thin nodes putting one robot's Bus messages into its own database table (paper Fig. 9).

- finished keyframes (``{robot}/map/keyframe``, a :class:`Keyframe`) -> ``keyframe`` rows with
  the 16-bit depth PNG, one identity per keyframe index;
- the mapper's optimised pose graph (``{robot}/map/pose_graph``, a :class:`PoseGraph`) -> a ``pose_graph``
  row stamped when written, when it changed, at most every ``pose_graph_period_s`` (it is re-optimised
  on every keyframe);
- the robot's status at ``status_rate_hz``: a ``status`` row (:class:`RobotState` with the robot's own
  map-frame pose estimate) and a ``mission`` row (:class:`MissionStatus`: state machine state, elapsed,
  time limit, turns);
- the exploration node's frontier memory and claim (``{robot}/exploration/frontiers``) -> a ``frontier``
  row when it changed, and its walked trail (``{robot}/exploration/trail``) -> ``trail`` rows, one
  identity per stretch, at most every ``period_s`` (teammates read them to split the mine);
- artifact and Bluetooth reports (``{robot}/artifacts/report`` / ``{robot}/artifacts/bluetooth``)
  -> ``artifact`` / ``bluetooth`` rows, written the moment they arrive (they matter most).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from minequad import topics
from minequad.db.store import Database
from minequad.db.translators import Translators
from minequad.messages import (
    ArtifactReport,
    BluetoothReport,
    FrontierSet,
    Keyframe,
    PoseGraph,
    Trail,
)
from minequad.runtime import Bus, Node

__all__ = ["ExplorationWriter", "MapWriter", "ReportWriter", "StatusWriter"]


# ---------------------------------------------------------------- thin nodes
class MapWriter(Node):
    """Keyframes as they finish; the pose graph when it changed, at most every ``period_s``."""

    name = "map_writer"
    start_offset_s = 0.51

    def __init__(self, bus: Bus, robot: str, db: Database, tr: Translators, period_s: float = 5.0) -> None:
        self.db, self.tr, self.robot = db, tr, robot
        self.rate_hz = 1.0 / period_s
        self._graph: PoseGraph | None = None
        self._written: PoseGraph | None = None
        self.keyframes = 0
        self.pose_graphs = 0
        self.bytes = 0
        bus.subscribe(topics.MAP_KEYFRAME.of(robot), self._on_keyframe)
        bus.subscribe(topics.MAP_POSE_GRAPH.of(robot), self._on_graph)

    def _on_keyframe(self, msg: Keyframe) -> None:
        row = self.tr.write(self.db, msg, "keyframe")
        self.keyframes += 1
        self.bytes += len(row.data)

    def _on_graph(self, msg: PoseGraph) -> None:
        self._graph = msg

    def tick(self, now: float) -> None:
        self.flush(now)

    def flush(self, now: float) -> None:
        if self._graph is None or self._graph is self._written:  # the mapper publishes a new one per change
            return
        row = self.tr.write(self.db, dataclasses.replace(self._graph, stamp=float(now)), "pose_graph")
        self._written = self._graph
        self.pose_graphs += 1
        self.bytes += len(row.data)


class StatusWriter(Node):
    """The robot's status rows at ``rate_hz``: each (message, feature) that ``status(now)`` returns (the
    composition root's :meth:`minequad.stack.robot.RobotNodes.status`: a ``status`` and a ``mission``
    row on a robot that moves, a ``mission`` row alone on a perception-only one)."""

    name = "status_writer"
    start_offset_s = 0.5

    def __init__(self, status: Callable[[float], list[tuple[Any, str]]], db: Database, tr: Translators,
                 rate_hz: float = 1.0) -> None:
        self.status, self.db, self.tr = status, db, tr
        self.rate_hz = rate_hz
        self.rows = 0
        self.bytes = 0

    def tick(self, now: float) -> None:
        for msg, feature in self.status(now):
            row = self.tr.write(self.db, msg, feature, stamp=now)
            self.rows += 1
            self.bytes += len(row.data)


class ExplorationWriter(Node):
    """The newest frontier set and every trail stretch that grew, at most every ``period_s``."""

    name = "exploration_writer"
    start_offset_s = 0.53

    def __init__(self, bus: Bus, robot: str, db: Database, tr: Translators, period_s: float = 2.0) -> None:
        self.db, self.tr = db, tr
        self.rate_hz = 1.0 / period_s
        self._frontiers: FrontierSet | None = None
        self._trail: dict[int, Trail] = {}
        self.rows = 0
        self.bytes = 0
        bus.subscribe(topics.EXPLORATION_FRONTIERS.of(robot), lambda m: setattr(self, "_frontiers", m))
        bus.subscribe(topics.EXPLORATION_TRAIL.of(robot), lambda m: self._trail.__setitem__(m.index, m))

    def tick(self, now: float) -> None:
        self.flush(now)

    def flush(self, now: float) -> None:
        msgs: list[tuple[object, str]] = [(t, "trail") for _, t in sorted(self._trail.items())]
        if self._frontiers is not None:
            msgs.append((self._frontiers, "frontier"))
        self._frontiers, self._trail = None, {}
        for msg, feature in msgs:
            row = self.tr.write(self.db, msg, feature)
            self.rows += 1
            self.bytes += len(row.data)


class ReportWriter:
    """Artifact and Bluetooth reports, written as they arrive on the Bus (a new version per update)."""

    def __init__(self, bus: Bus, robot: str, db: Database, tr: Translators) -> None:
        self.db, self.tr = db, tr
        self.artifacts = 0
        self.bluetooth = 0
        self.bytes = 0
        bus.subscribe(topics.ARTIFACT_REPORT.of(robot), self._on_artifact)
        bus.subscribe(topics.ARTIFACT_BLUETOOTH.of(robot), self._on_bluetooth)

    def _on_artifact(self, msg: ArtifactReport) -> None:
        row = self.tr.write(self.db, msg, "artifact")
        self.artifacts += 1
        self.bytes += len(row.data)

    def _on_bluetooth(self, msg: BluetoothReport) -> None:
        row = self.tr.write(self.db, msg, "bluetooth")
        self.bluetooth += 1
        self.bytes += len(row.data)
