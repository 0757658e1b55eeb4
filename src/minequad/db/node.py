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
    streams = ("link",)  # with link.kind: link_quality (the simulator's radio)
    start_offset_s = 0.52

    def __init__(self, cfg: DatabaseConfig, keys: NodeKeys | None = None,
                 keyring: Keyring | None = None) -> None:
        self.cfg = cfg
        self.rate_hz = cfg.sync_rate_hz
        if keys is None or keyring is None:
            keys, keyring = load(Path(cfg.resolved_keys_dir()), cfg.node_id)
        self.keys, self.keyring = keys, keyring
        self.db = Database(cfg.resolved_path(), cfg.node_id, cfg.basestation, cfg.synchronous,
                           signer=keys.signer, verifier=keyring.verifier, epoch=cfg.epoch)
        try:
            self.server = DatabaseServer(self.db, keys, keyring, cfg.server)
        except BaseException:  # e.g. its port is taken: the store is not left locked
            self.db.close()
            raise
        self.channels: dict[str, Channel] = {}
        self._ticked: dict[str, float] = {}  # peer -> time of its last step (the byte budget's dt)
        for p in cfg.peers:
            self.add_peer(p.id, p.endpoint)
        self.last: dict[str, SyncStats] = {}

    def add_peer(self, peer_id: str, endpoint: str, monitor: LinkMonitor | None = None) -> Channel:
        """A channel pulling ``peer_id`` at ``endpoint`` (for peers whose endpoint is known only once
        their server is bound), with this node's channel config and, unless given, a link monitor
        made from its link config. The peer's key must be in the keyring."""
        if peer_id in self.channels:
            raise ValueError(f"{self.db.node_id}: already has a channel to {peer_id!r}")
        ch = Channel(self.db, peer_id, endpoint, self.keys, self.keyring.public(peer_id), self.cfg.channel)
        ch.monitor = monitor if monitor is not None else self._monitor(ch)
        self.channels[peer_id] = ch
        return ch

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

    def budget(self, ch: Channel, dt: float) -> float | None:
        """Bytes the link to ``ch.peer`` carries in ``dt`` seconds: the link monitor's bandwidth (radio
        reports) capped by ``link.max_bandwidth_bps``; None: no limit."""
        lc = self.cfg.link
        bps = lc.max_bandwidth_bps
        if lc.bandwidth_limit and isinstance(ch.monitor, LinkQualityMonitor) and ch.monitor.bandwidth_bps:
            bps = ch.monitor.bandwidth_bps if bps is None else min(bps, ch.monitor.bandwidth_bps)
        return None if bps is None else bps / 8.0 * dt

    def tick(self, now: float) -> None:
        """Sample the links and sync from each peer whose link is good, moving at most what its link
        carries since the last tick (``now`` is the executor's time: simulated time in simulation,
        so the same run moves the same bytes in the same rounds)."""
        for peer, ch in self.channels.items():
            if isinstance(ch.monitor, HeartbeatMonitor):
                ch.monitor.sample()
            last = self._ticked.get(peer)
            self._ticked[peer] = now
            dt = 1.0 / self.rate_hz if last is None else max(now - last, 0.0)
            st = ch.step(self.budget(ch, dt))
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
