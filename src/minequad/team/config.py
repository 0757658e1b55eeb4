"""Configuration of a multi-robot mission (``configs/team.yaml``).

The deployment follows the paper (Sec. III): robots leave the staging area one by one, each with a
shorter time limit than the one before and its own turn specification, so that they do not meet at
the entrance, spread over different drifts and are back in radio range before the run ends.
"""

from __future__ import annotations

from typing import Literal

import pydantic

from minequad.basestation.config import BasestationConfig
from minequad.config import BaseConfig
from minequad.db.config import ChannelConfig, LinkConfig
from minequad.exploration.mission import MissionConfig


class RobotDeployment(BaseConfig):
    start_delay_s: float = pydantic.Field(0.0, ge=0, description="after the operator's first go")
    time_limit_s: float = pydantic.Field(240.0, gt=0, description="exploration time before returning")
    turns: list[Literal["L", "R"]] = []


def _default_robots() -> list[RobotDeployment]:
    # 30 s apart: at ~0.5 m/s the one ahead is ~15 m into the drift before the next one walks.
    return [
        RobotDeployment(start_delay_s=0.0, time_limit_s=240.0, turns=["L", "R"]),
        RobotDeployment(start_delay_s=30.0, time_limit_s=200.0, turns=["R", "L"]),
        RobotDeployment(start_delay_s=60.0, time_limit_s=160.0, turns=[]),
    ]


class WriterConfig(BaseConfig):
    status_rate_hz: float = pydantic.Field(1.0, gt=0, description="robot status rows")
    pose_graph_period_s: float = pydantic.Field(
        5.0, gt=0, description="a changed pose graph at most this often"
    )


class NetworkConfig(BaseConfig):
    """The distributed database of the team: one node per robot and the basestation."""

    sync_rate_hz: float = pydantic.Field(1.0, gt=0)
    synchronous: Literal["NORMAL", "FULL", "EXTRA"] = "NORMAL"  # WAL + NORMAL: durable across crashes
    link: LinkConfig = LinkConfig(kind="link_quality")
    # Every node is in this process on loopback: a reply is never lost, only late when the machine is
    # busy, so wait longer than the db default before a round counts as cut (the link monitor decides).
    channel: ChannelConfig = ChannelConfig(timeout_s=5.0)
    robot_to_robot: bool = pydantic.Field(True, description="robots sync with each other (relaying)")


class TeamConfig(BaseConfig):
    mission: MissionConfig = MissionConfig()
    robots: list[RobotDeployment] = pydantic.Field(default_factory=_default_robots, min_length=1)
    fidelity: Literal["kinematic", "dynamic"] = "kinematic"
    seed: int = 0
    writers: WriterConfig = WriterConfig()
    network: NetworkConfig = NetworkConfig()
    basestation: BasestationConfig = BasestationConfig()
    artifacts: bool = pydantic.Field(False, description="attach minequad.artifacts.ArtifactNode per robot")
    operator: bool = pydantic.Field(False, description="attach minequad.operator.OperatorNode per robot")
