"""Every Bus topic, declared once with the type of its messages.

Topics are namespaced by robot as in rclpy (``robot1/map/pose``): a :class:`Topic` holds the part
after the robot's name and :meth:`Topic.of` gives the full name. :func:`check` is what
:meth:`minequad.runtime.Bus.publish` calls to refuse a message of the wrong type on a declared
topic, at the publisher, instead of in some subscriber later.
"""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from minequad.messages import ArtifactReport, BluetoothReport, FrontierSet, Keyframe, Pose, PoseGraph, Trail


@dataclass(frozen=True)
class Topic:
    """A robot-relative topic ``name`` and its message type: a class, or ``"module:Class"`` for a
    subsystem's own message (resolved on first use, so this module imports no subsystem)."""

    name: str
    type: type | str

    def of(self, robot: str) -> str:
        """The full topic name on ``robot``."""
        return f"{robot}/{self.name}"

    @functools.cached_property
    def message_type(self) -> type:
        if isinstance(self.type, type):
            return self.type
        module, _, name = self.type.partition(":")
        return getattr(importlib.import_module(module), name)


MAP_POSE = Topic("map/pose", Pose)
"""The mapper's pose (world from LiDAR at the sweep start), every sweep."""
MAP_KEYFRAME = Topic("map/keyframe", Keyframe)
"""A finished keyframe: index, stamp, pose, 16-bit PNG depth, beam angles (the database row)."""
MAP_POSE_GRAPH = Topic("map/pose_graph", PoseGraph)
"""The mapper's optimised pose graph, after every new keyframe."""
PLANNER_D_DES = Topic("planner/d_des", np.ndarray)
"""The desired direction, a unit 2-vector in the odometry frame."""
PLANNER_STATUS = Topic("planner/status", "minequad.planning.node:PlannerStatus")
"""The terrain planner's status after each planning cycle."""
OPERATOR_COMMAND = Topic("operator/command", dict)
"""An operator command the robot applied: ``{"t", "cmd", "args"}``."""
ARTIFACT_REPORT = Topic("artifacts/report", ArtifactReport)
"""An artifact detection (re-published with the same id when it changes)."""
ARTIFACT_BLUETOOTH = Topic("artifacts/bluetooth", BluetoothReport)
"""The strongest signal heard so far from one phone."""
EXPLORATION_FRONTIERS = Topic("exploration/frontiers", FrontierSet)
"""The global frontier memory and the robot's claim, when they change."""
EXPLORATION_TRAIL = Topic("exploration/trail", Trail)
"""The stretch of the walked trail that grew (map frame)."""

TOPICS: dict[str, Topic] = {t.name: t for t in (
    MAP_POSE, MAP_KEYFRAME, MAP_POSE_GRAPH, PLANNER_D_DES, PLANNER_STATUS, OPERATOR_COMMAND,
    ARTIFACT_REPORT, ARTIFACT_BLUETOOTH, EXPLORATION_FRONTIERS, EXPLORATION_TRAIL)}


def check(topic: str, message: Any) -> None:
    """Raise TypeError when ``message`` is not of the type declared for ``topic`` (a full name);
    topics not declared here carry anything."""
    t = TOPICS.get(topic.partition("/")[2])
    if t is not None and not isinstance(message, t.message_type):
        raise TypeError(f"topic {topic}: expected {t.message_type.__name__}, got {type(message).__name__}")
