"""Configuration of the launch manager (``configs/launch.yaml``): the robot's subsystems."""

from __future__ import annotations

from typing import Literal

import pydantic

from minequad.config import BaseConfig
from minequad.operator.config import OperatorConfig


class Backoff(BaseConfig):
    initial_s: float = pydantic.Field(1.0, ge=0, description="delay before the first restart")
    factor: float = pydantic.Field(2.0, ge=1, description="each consecutive restart waits this much longer")
    max_s: float = pydantic.Field(30.0, ge=0, description="longest delay between restarts")
    reset_after_s: float = pydantic.Field(30.0, gt=0, description="up this long: the next failure is a first")


class Check(BaseConfig):
    """Readiness and health beyond "the process is alive"."""

    tcp_port: int | None = pydantic.Field(None, ge=1, le=65535, description="ready once this port accepts")
    tcp_host: str = "127.0.0.1"
    heartbeat_file: str | None = pydantic.Field(None, description="healthy while its mtime is fresh")
    heartbeat_max_age_s: float = pydantic.Field(5.0, gt=0)
    ready_timeout_s: float = pydantic.Field(30.0, gt=0, description="not ready by then: unhealthy")
    restart_after_s: float | None = pydantic.Field(
        None, gt=0, description="restart a subsystem unhealthy this long (None: only report it)"
    )


class Subsystem(BaseConfig):
    name: str = pydantic.Field(pattern=r"^[A-Za-z0-9_.-]+$", description="also the log file's name")
    command: list[str] = pydantic.Field(
        min_length=1, description="argv; '{python}' is this interpreter, '{robot}' the robot's name"
    )
    env: dict[str, str] = {}
    cwd: str | None = None
    restart: Literal["always", "on-failure", "never"] = "on-failure"
    backoff: Backoff = Backoff()
    max_restarts: int | None = pydantic.Field(
        None, ge=0, description="consecutive restarts before giving up (None: never give up)"
    )
    check: Check = Check()
    stop_timeout_s: float = pydantic.Field(5.0, gt=0, description="SIGTERM, then SIGKILL after this")
    autostart: bool = True

    @pydantic.field_validator("command")
    @classmethod
    def _argv(cls, v: list[str]) -> list[str]:
        if not v[0].strip():
            raise ValueError("command[0] must name a program")
        return v


class LaunchConfig(BaseConfig):
    robot: str = "robot1"
    log_dir: str = pydantic.Field("out/launch/{robot}", description="one <name>.log per subsystem")
    log_lines: int = pydantic.Field(200, ge=1, description="last lines kept in memory per subsystem")
    log_max_bytes: int = pydantic.Field(8 << 20, ge=4096, description="a log rotates to .1 past this")
    poll_hz: float = pydantic.Field(10.0, gt=0, description="health checks and backoff timers")
    operator: OperatorConfig = OperatorConfig()
    subsystems: list[Subsystem] = []

    @pydantic.field_validator("subsystems")
    @classmethod
    def _unique(cls, v: list[Subsystem]) -> list[Subsystem]:
        seen: set[str] = set()
        for s in v:
            if s.name in seen:
                raise ValueError(f"duplicate subsystem name {s.name!r}")
            seen.add(s.name)
        return v
