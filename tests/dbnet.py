"""Shared by the database network tests: node names, a fast channel config and a channel factory."""

from __future__ import annotations

from minequad.db import Channel
from minequad.db.config import ChannelConfig

FAST = ChannelConfig(timeout_s=0.5, retries=3)
NODES = ("basestation", "robot1", "robot2")


def channel(keys, db, peer, endpoint, cfg=FAST, **kw):
    """A channel from ``db``'s node to ``peer`` with the ``keys`` fixture's key pairs."""
    ks, ring = keys
    return Channel(db, peer, endpoint, ks[db.node_id], ring.public(peer), cfg, **kw)
