"""Distributed database (paper Sec. VIII): rows per Table I, SQLite-backed server, pull sync channels.

Public API::

    from minequad.db import Database, DatabaseServer, Channel, keys
    db = Database("out/db/robot1.sqlite", "robot1", basestation="base")
    row = db.put("artifact", data, key="a3", dtype=DataType.JSON, priority=200)
"""

from minequad.db.channel import Channel, LinkDown, SyncStats
from minequad.db.config import DatabaseConfig
from minequad.db.keys import Keyring, NodeKeys
from minequad.db.link import AlwaysUp, HeartbeatMonitor, Hysteresis, LinkMonitor, LinkQualityMonitor
from minequad.db.row import (
    ACK_FEATURE,
    HASH_BYTES,
    DataType,
    Row,
    RowError,
    collision_probability,
    decode,
    encode,
    make_row,
)
from minequad.db.server import DatabaseServer
from minequad.db.store import Database, Rejected

__all__ = [
    "ACK_FEATURE", "HASH_BYTES", "AlwaysUp", "Channel", "Database", "DatabaseConfig", "DatabaseServer",
    "DataType",
    "HeartbeatMonitor", "Hysteresis", "Keyring", "LinkDown", "LinkMonitor", "LinkQualityMonitor", "NodeKeys",
    "Rejected", "Row", "RowError", "SyncStats", "collision_probability", "decode", "encode", "make_row",
]
