"""Configuration of a database node (``configs/database.yaml``)."""

from __future__ import annotations

from typing import Literal

import pydantic

from minequad.config import BaseConfig


class ServerConfig(BaseConfig):
    bind: str = "tcp://127.0.0.1:0"  # port 0: an ephemeral port
    max_frame_bytes: int = pydantic.Field(16 * 2**20, gt=1024)  # larger: ERR; over twice this: disconnect
    max_frames: int = pydantic.Field(4096, gt=1)  # frames per request
    max_reply_bytes: int = pydantic.Field(4 * 2**20, gt=1024)  # a GET reply stops growing past this


class ChannelConfig(BaseConfig):
    timeout_s: float = pydantic.Field(1.0, gt=0)  # Lazy Pirate: wait this long for a reply
    retries: int = pydantic.Field(3, ge=1)  # then the link counts as down
    list_page: int = pydantic.Field(8192, ge=1)  # hashes per LIST reply (6 bytes each)
    batch_rows: int = pydantic.Field(1, ge=1)  # rows per GET: a cut re-sends at most one batch
    reconnect_ivl_ms: int = pydantic.Field(20, ge=1)
    flush_rows: int = pydantic.Field(512, ge=1)  # pulled rows are committed in transactions of this many
    flush_bytes: int = pydantic.Field(8 << 20, ge=1)  # or of this many data bytes
    # under a byte budget a round spans several steps: at each resumption, rows written since it was
    # listed that outrank where it stands are pulled first (a new artifact does not wait for a backlog)
    preempt: bool = True
    # pull only rows of at least this priority (pages come highest first, so the round ends at the first
    # page below it and its cursor moves past the rest): a reader that wants the team's news, not its maps
    min_priority: int = pydantic.Field(0, ge=0, le=255)


class LinkConfig(BaseConfig):
    kind: Literal["heartbeat", "link_quality", "always"] = "heartbeat"
    up_after: int = pydantic.Field(3, ge=1)  # consecutive good samples before the link counts as up
    down_after: int = pydantic.Field(2, ge=1)  # consecutive bad samples before it counts as down
    max_rtt_s: float = pydantic.Field(0.25, gt=0)  # heartbeat: a ping slower than this is a bad sample
    up_bandwidth_bps: float = pydantic.Field(1e6, ge=0)  # link_quality: good above this bandwidth
    down_bandwidth_bps: float = pydantic.Field(2e5, ge=0)  # and bad below this one (hysteresis band)
    # link_quality: a sync round moves at most the reported bandwidth x the time since the last round
    bandwidth_limit: bool = True
    max_bandwidth_bps: float | None = pydantic.Field(None, gt=0)  # a fixed cap for any kind (None: none)


class PeerConfig(BaseConfig):
    id: str
    endpoint: str  # e.g. tcp://10.0.0.2:5600


class FeatureConfig(BaseConfig):
    translator: str
    priority: int = pydantic.Field(100, ge=0, le=255)  # higher is sent first


class DatabaseConfig(BaseConfig):
    node_id: str = "basestation"
    basestation: str = "basestation"
    path: str = "out/db/{node_id}.sqlite"
    synchronous: Literal["NORMAL", "FULL", "EXTRA"] = "FULL"
    keys_dir: str = "out/keys/{node_id}"  # written by `minequad db keys`
    # the incarnation a new store starts (its versions and numbering go above epoch << 32, so a node whose
    # disk was wiped never clashes with what its peers hold); None: the wall clock's seconds since 2020
    epoch: int | None = pydantic.Field(None, ge=0, le=2**31 - 1)
    sync_rate_hz: float = pydantic.Field(1.0, gt=0)
    server: ServerConfig = ServerConfig()
    channel: ChannelConfig = ChannelConfig()
    link: LinkConfig = LinkConfig()
    peers: list[PeerConfig] = []
    features: dict[str, FeatureConfig] = {
        "artifact": FeatureConfig(translator="artifact", priority=200),
        "bluetooth": FeatureConfig(translator="bluetooth", priority=180),
        "status": FeatureConfig(translator="status", priority=150),
        "mission": FeatureConfig(translator="mission", priority=150),
        # below the reports, above the map: a teammate that knows where one is going splits the mine
        "frontier": FeatureConfig(translator="frontier", priority=140),
        "trail": FeatureConfig(translator="trail", priority=120),
        "pose_graph": FeatureConfig(translator="pose_graph", priority=100),
        "keyframe": FeatureConfig(translator="keyframe", priority=50),
    }

    def resolved_path(self) -> str:
        return self.path.format(node_id=self.node_id)

    def resolved_keys_dir(self) -> str:
        return self.keys_dir.format(node_id=self.node_id)


class WriterConfig(BaseConfig):
    """What a robot's writers put into its table, and how often."""

    status_rate_hz: float = pydantic.Field(1.0, gt=0, description="robot status rows")
    pose_graph_period_s: float = pydantic.Field(
        5.0, gt=0, description="a changed pose graph at most this often"
    )


class NetworkConfig(BaseConfig):
    """The distributed database of a simulated team: one node per robot and the basestation."""

    sync_rate_hz: float = pydantic.Field(1.0, gt=0)
    synchronous: Literal["NORMAL", "FULL", "EXTRA"] = "NORMAL"  # WAL + NORMAL: durable across crashes
    link: LinkConfig = LinkConfig(kind="link_quality")
    # Every node is in this process on loopback: a reply is never lost, only late when the machine is
    # busy, so wait longer than the db default before a round counts as cut (the link monitor decides).
    channel: ChannelConfig = ChannelConfig(timeout_s=5.0)
    robot_to_robot: bool = pydantic.Field(True, description="robots sync with each other (relaying)")


class StoreConfig(BaseConfig):
    """The stack's own SQLite store and the robot's database server it forwards its rows to."""

    path: str = pydantic.Field("out/stack/{robot}.sqlite", description="the stack's store (WAL)")
    basestation: str = "basestation"
    # FULL: every row survives a power cut once written (an fsync per put, ~5-12 ms here, on the
    # executor's thread); NORMAL survives a crash of the stack only, the server has them a forward later.
    synchronous: Literal["NORMAL", "FULL", "EXTRA"] = "FULL"
    epoch: int | None = pydantic.Field(None, ge=0, le=2**31 - 1, description="as database.epoch")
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
    # The server also holds what the teammates' rows brought in over the radio; the forwarder pulls those of
    # at least this priority back into the stack's store (frontiers, trails, status, artifacts: not their
    # keyframes), where exploration's TeamLink reads them. None: push only.
    pull_min_priority: int | None = pydantic.Field(120, ge=0, le=255)
    pull_budget_s: float = pydantic.Field(0.1, gt=0, description="time one pull may take on the executor")
