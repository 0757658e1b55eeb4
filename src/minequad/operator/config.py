"""Configuration of the operator link (``configs/operator.yaml``): robot end and basestation end."""

from __future__ import annotations

import pydantic

from minequad.config import BaseConfig


class OperatorConfig(BaseConfig):
    """The robot's end: where it listens and how it authenticates."""

    bind: str = pydantic.Field("127.0.0.1:0", description="host:port; port 0 = ephemeral")
    token: str | None = pydantic.Field(None, description="shared secret (prefer token_file)")
    token_file: str | None = pydantic.Field(None, description="file holding the shared secret")
    rate_hz: float = pydantic.Field(20.0, gt=0, description="node tick: commands apply at this rate")
    telemetry_max_hz: float = pydantic.Field(20.0, gt=0, description="fastest rate a client may subscribe at")
    max_frame_bytes: int = pydantic.Field(65536, ge=1024, description="longer frames get an error")
    max_clients: int = pydantic.Field(16, ge=1)
    max_outbuf_bytes: int = pydantic.Field(1 << 20, ge=4096, description="telemetry skipped past this")
    auth_timeout_s: float = pydantic.Field(3.0, gt=0, description="unauthenticated clients dropped after")
    max_preauth_per_host: int = pydantic.Field(
        4, ge=1, description="unauthenticated connections per address; a new one replaces the oldest")
    link_peer: str = pydantic.Field("basestation", description="radio peer the link gate listens to")

    @pydantic.model_validator(mode="after")
    def _one_token(self) -> OperatorConfig:
        if self.token is not None and self.token_file is not None:
            raise ValueError("give token or token_file, not both")
        return self


class ConsoleConfig(BaseConfig):
    """The basestation's end: which robots to talk to."""

    robots: dict[str, str] = pydantic.Field(
        default_factory=dict, description="robot name -> host:port of its operator link"
    )
    token_file: str | None = None
    timeout_s: float = pydantic.Field(3.0, gt=0, description="connect and reply timeout")
    watch_hz: float = pydantic.Field(2.0, gt=0, description="telemetry rate of `minequad operator watch`")


class OperatorFile(BaseConfig):
    """``configs/operator.yaml``: both ends in one file."""

    robot: OperatorConfig = OperatorConfig()
    basestation: ConsoleConfig = ConsoleConfig()
