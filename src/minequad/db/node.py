"""A database node (paper Fig. 9): the server, one channel per peer, and their link monitors.

``DatabaseNode`` is what the robot stack and the basestation run: the
translators write through ``node.db``; ``tick`` (a runtime ``Node``) samples
each link and syncs from the peers whose link is good.
"""

from __future__ import annotations

import logging
from pathlib import Path

from minequad.db.channel import Channel, SyncStats
from minequad.db.config import DatabaseConfig
from minequad.db.keys import Keyring, NodeKeys, load
from minequad.db.link import AlwaysUp, HeartbeatMonitor, LinkMonitor, LinkQualityMonitor
from minequad.db.server import DatabaseServer
from minequad.db.store import Database
from minequad.messages import LinkQuality
from minequad.runtime import Node

log = logging.getLogger(__name__)


class DatabaseNode(Node):
    name = "database"

    def __init__(self, cfg: DatabaseConfig, keys: NodeKeys | None = None,
                 keyring: Keyring | None = None) -> None:
        self.cfg = cfg
        self.rate_hz = cfg.sync_rate_hz
        if keys is None or keyring is None:
            keys, keyring = load(Path(cfg.resolved_keys_dir()), cfg.node_id)
        self.keys, self.keyring = keys, keyring
        self.db = Database(cfg.resolved_path(), cfg.node_id, cfg.basestation, cfg.synchronous)
        self.server = DatabaseServer(self.db, keys, keyring, cfg.server)
        self.channels: dict[str, Channel] = {}
        for p in cfg.peers:
            ch = Channel(self.db, p.id, p.endpoint, keys, keyring.public(p.id), cfg.channel)
            ch.monitor = self._monitor(ch)
            self.channels[p.id] = ch
        self.last: dict[str, SyncStats] = {}

    def _monitor(self, ch: Channel) -> LinkMonitor:
        lc = self.cfg.link
        if lc.kind == "heartbeat":
            return HeartbeatMonitor(lambda: ch.probe(lc.max_rtt_s), lc.max_rtt_s, lc.up_after, lc.down_after)
        if lc.kind == "link_quality":
            return LinkQualityMonitor(ch.peer, lc.up_bandwidth_bps, lc.down_bandwidth_bps, lc.up_after,
                                      lc.down_after)
        return AlwaysUp()

    def on_link(self, msg: LinkQuality) -> None:
        """Feed the simulator's (or the radio's) link reports to the link_quality monitors."""
        ch = self.channels.get(msg.peer)
        if ch is not None and isinstance(ch.monitor, LinkQualityMonitor):
            ch.monitor.on_link(msg)

    def start(self) -> DatabaseNode:
        self.server.start()
        return self

    def tick(self, now: float) -> None:
        for peer, ch in self.channels.items():
            if isinstance(ch.monitor, HeartbeatMonitor):
                ch.monitor.sample()
            st = ch.step()
            if st is not None:
                self.last[peer] = st
                if st.rows_new or not st.completed:
                    log.info("%s <- %s: %d new rows, %d rejected, %s", self.db.node_id, peer, st.rows_new,
                             st.rows_rejected, "done" if st.completed else "interrupted")

    def close(self) -> None:
        for ch in self.channels.values():
            ch.close()
        self.server.stop()
        self.db.close()
