"""The on-robot stack's store (``database.store`` of the run config, :mod:`minequad.runconfig`)."""

from __future__ import annotations

from typing import Literal

import pydantic

from minequad.config import BaseConfig
from minequad.db.config import ChannelConfig, DatabaseConfig, FeatureConfig


class StoreConfig(BaseConfig):
    """The stack's own SQLite store and the robot's database server it forwards its rows to."""

    path: str = pydantic.Field("out/stack/{robot}.sqlite", description="the stack's store (WAL)")
    basestation: str = "basestation"
    # FULL: every row survives a power cut once written (an fsync per put, ~5-12 ms here, on the
    # executor's thread); NORMAL survives a crash of the stack only, the server has them a forward later.
    synchronous: Literal["NORMAL", "FULL", "EXTRA"] = "FULL"
    features: dict[str, FeatureConfig] = DatabaseConfig().features
    # The robot's database node (`minequad db serve`, the launch manager's `database` subsystem) owns
    # its own SQLite file; a minequad Database indexes its file when it opens it, so a second process
    # writing the same file would be neither seen nor safe (both allocate row numbers). The stack
    # therefore PUTs its rows to that server over CurveZMQ with the robot's own key.
    server: str | None = pydantic.Field(None, description="e.g. tcp://127.0.0.1:5600; None: keep rows local")
    keys_dir: str = pydantic.Field("out/keys/{robot}", description="the robot's CurveZMQ keys (db keys)")
    forward_rate_hz: float = pydantic.Field(1.0, gt=0, description="how often new rows are forwarded")
    forward_batch_bytes: int = pydantic.Field(4 << 20, ge=1024, description="rows per PUT, by size")
    retry_after_s: float = pydantic.Field(2.0, gt=0, description="server unreachable: try again after")
    channel: ChannelConfig = ChannelConfig(timeout_s=0.5, retries=1)  # loopback: fail fast, retry later
