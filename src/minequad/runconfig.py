"""One config tree for a run: a section per subsystem, each section's pydantic model the home of its
defaults.

``explore``, ``team`` and ``stack run`` all load a :class:`RunConfig` and write it, every section, next
to their outputs (:func:`minequad.config.save_config`). Layers, each over the one before:

1. the models' defaults;
2. the shipped per-subsystem files (``configs/sensors.yaml`` -> ``sim``, ``robot.yaml`` -> ``robot``,
   ``planner.yaml`` -> ``mission.planner``, ``mapper.yaml`` -> ``mission.mapper``, ``exploration.yaml``
   -> ``mission``, ``artifacts.yaml`` -> ``artifacts``), so what a single-subsystem command reads is what
   a mission runs with;
3. the command's profile (``configs/team.yaml`` for ``team``, ``configs/stack.yaml`` for ``stack run``),
   a run tree with the settings that differ for that job;
4. the user's ``--config`` file (a run tree: any subset of sections);
5. ``--set section.key=value`` items.

An error names the file and line (or the ``--set`` item) and the field.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import pydantic

from minequad.artifacts.config import ArtifactsConfig
from minequad.backends.simconfig import SimBackendConfig
from minequad.basestation.config import BasestationConfig
from minequad.config import BaseConfig, load_layers
from minequad.db.config import NetworkConfig, StoreConfig, WriterConfig
from minequad.errors import UserError
from minequad.exploration.config import ExplorationConfig
from minequad.mapping.config import MapperConfig
from minequad.operator.config import OperatorConfig
from minequad.planning.config import PlannerConfig
from minequad.resources import config_path
from minequad.robot.config import RobotConfig

Fidelity = Literal["kinematic", "dynamic"]


class MissionConfig(BaseConfig):
    """One robot's mission: exploration, terrain planner, atlas mapper, and the run's bookkeeping."""

    exploration: ExplorationConfig = ExplorationConfig()
    planner: PlannerConfig = PlannerConfig()
    mapper: MapperConfig = MapperConfig()
    mapping: bool = pydantic.Field(True, description="run the atlas mapper every sweep")
    go_at_s: float = pydantic.Field(1.0, ge=0, description="the operator's go, after standing up")
    linger_s: float = pydantic.Field(1.0, ge=0, description="simulated on after arriving at base")
    sample_s: float = pydantic.Field(0.5, gt=0, description="trace and progress interval")
    record_scan_s: float = pydantic.Field(1.0, gt=0, description="scans, panorama, costmap into the .rrd")
    explored_range_m: float = pydantic.Field(
        30.0, gt=0, description="'explored': centreline this near, in sight"
    )
    success_radius_m: float = pydantic.Field(3.0, gt=0, description="returned to base: this near the start")


class _Switched(BaseConfig):
    """A section switched on or off as a whole: ``artifacts: true`` (``--set artifacts=true``) is
    ``artifacts: {enabled: true}`` with the section's other defaults."""

    enabled: bool = pydantic.Field(False, description="run this subsystem on each robot")

    @pydantic.model_validator(mode="before")
    @classmethod
    def _bool(cls, v: Any) -> Any:
        return {"enabled": v} if isinstance(v, bool) else v


class SimConfig(SimBackendConfig):
    """The simulator: every simulated sensor (``configs/sensors.yaml``) and the robots' fidelity."""

    fidelity: Fidelity = "kinematic"


class ArtifactsSection(_Switched, ArtifactsConfig):
    """Artifact detection on each robot (``configs/artifacts.yaml``; it needs the checkpoint)."""


class OperatorSection(_Switched, OperatorConfig):
    """The operator link of each robot (TCP commands and telemetry; loopback in simulated runs)."""


class DatabaseSection(BaseConfig):
    """What each robot writes into its table, the team's network, and the on-robot stack's store."""

    writers: WriterConfig = WriterConfig()
    network: NetworkConfig = NetworkConfig()
    store: StoreConfig = StoreConfig()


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


class TeamSection(BaseConfig):
    """The paper's deployment (Sec. III): robots leave one by one, each with a shorter time limit than
    the one before and its own turn specification."""

    robots: list[RobotDeployment] = pydantic.Field(default_factory=_default_robots, min_length=1)
    step_s: float = pydantic.Field(
        0.02, gt=0, le=0.1,
        description="lockstep: the world and the robots exchange frames and commands this often (a command "
                    "acts at most this late; one control period)",
    )


class StackSection(BaseConfig):
    """One robot's stack as one process (``minequad stack run``)."""

    robot: str = pydantic.Field("robot1", description="the robot's name: its database table, topics")
    time_limit_s: float = pydantic.Field(600.0, gt=0, description="exploration time before returning")
    turns: list[Literal["L", "R"]] = []
    auto_go_s: float | None = pydantic.Field(
        None, ge=0, description="go by itself at this time (None: wait for the operator's go)"
    )
    step_s: float = pydantic.Field(0.1, gt=0, description="the run loop checks for a stop this often")


class RunConfig(BaseConfig):
    """Everything a run uses; see the module docstring for how it is layered."""

    sim: SimConfig = SimConfig()
    robot: RobotConfig = RobotConfig()
    mission: MissionConfig = MissionConfig()
    artifacts: ArtifactsSection = ArtifactsSection()
    database: DatabaseSection = DatabaseSection()
    basestation: BasestationConfig = BasestationConfig()
    operator: OperatorSection = OperatorSection()
    team: TeamSection = TeamSection()
    stack: StackSection = StackSection()


SECTION_FILES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("sensors.yaml", ("sim",)),
    ("robot.yaml", ("robot",)),
    ("planner.yaml", ("mission", "planner")),
    ("mapper.yaml", ("mission", "mapper")),
    ("exploration.yaml", ("mission",)),
    ("artifacts.yaml", ("artifacts",)),
)
PROFILES = {"explore": None, "team": "team.yaml", "stack": "stack.yaml"}


def run_layers(profile: str | None, path: Path | None) -> list[tuple[Path, tuple[str, ...]]]:
    """The YAML layers of a run of ``profile`` (a key of PROFILES) with the user's file ``path``."""
    if profile is not None and profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}")
    layers = [(config_path(name), sec) for name, sec in SECTION_FILES]
    prof = PROFILES.get(profile) if profile else None
    if prof is not None:
        layers.append((config_path(prof), ()))
    if path is not None:
        if not Path(path).is_file():
            raise UserError(f"--config: {path}: no such file")
        layers.append((Path(path), ()))
    return layers


def load_run_config(profile: str | None = None, path: Path | None = None,
                    overrides: list[str] | None = None) -> RunConfig:
    """The run config of ``profile`` (explore, team, stack), a user file and ``--set`` items."""
    return load_layers(RunConfig, run_layers(profile, path), overrides)

