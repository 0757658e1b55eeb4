"""Forwarder: the stack's rows into the robot's database server (PUT over CurveZMQ, own table only).

The stack writes every row into its own SQLite store first (durable when ``put`` returns), so a
database server that is down or restarting loses nothing: the forwarder keeps the sequence number
up to which the server has acknowledged everything and PUTs what is newer, in sync order (priority
first). A PUT of a row the server already holds is a no-op there (same hash, same bytes), so
re-sending after a cut or a restart of either process is safe.

The server also holds the teammates' rows its database node pulled over the radio. After each push
the forwarder pulls those of at least ``store.pull_min_priority`` back (the team's frontiers, trails,
status and artifacts; not their keyframes), within ``store.pull_budget_s``, so that exploration's
:class:`~minequad.exploration.team.TeamLink` sees them in the stack's own store.
"""

from __future__ import annotations

import logging

from minequad.db import protocol as P
from minequad.db.channel import Channel, LinkDown
from minequad.db.config import StoreConfig
from minequad.db.keys import Keyring, NodeKeys
from minequad.db.store import Database, Rejected
from minequad.runtime import Node

log = logging.getLogger(__name__)


class Forwarder(Node):
    name = "db_forward"
    start_offset_s = 0.52

    def __init__(self, db: Database, cfg: StoreConfig, keys: NodeKeys, ring: Keyring) -> None:
        self.db, self.cfg = db, cfg
        self.rate_hz = cfg.forward_rate_hz
        public = ring.public(db.node_id)  # the robot's own server holds the robot's key pair
        floor = cfg.pull_min_priority or 0
        self.channel = Channel(db, db.node_id, cfg.server, keys, public,
                               cfg.channel.model_copy(update={"min_priority": floor}))
        self.acked_seq = 0  # every row with seq <= this is on the server
        self.rows_sent = 0
        self.rows_new = 0
        self.rows_pulled = 0  # teammates' rows pulled back from the server
        self.up: bool | None = None
        self._retry_at = float("-inf")

    def tick(self, now: float) -> None:
        if now < self._retry_at:
            return
        if self.push():
            self.pull()
        else:
            self._retry_at = now + self.cfg.retry_after_s

    def pull(self) -> None:
        """Pull the teammates' news the server holds (see the module docstring); an unfinished pull
        (budget spent, link cut) resumes at the next one."""
        if self.cfg.pull_min_priority is not None:
            self.rows_pulled += self.channel.sync(max_seconds=self.cfg.pull_budget_s).rows_new

    def push(self) -> bool:
        """Forward everything new; False when the server could not be reached (try again later)."""
        until = self.db.max_seq
        if until <= self.acked_seq:
            return True
        hashes, _ = self.db.hash_page(self.acked_seq, until, None, 1 << 30)
        batch: list = []
        size = 0
        try:
            for h in hashes:
                row = self.db.get(h)
                if row.table != self.db.node_id:  # a teammate's row pulled back from the server
                    continue
                if batch and size + len(row.data) > self.cfg.forward_batch_bytes:
                    self._put(batch)
                    batch, size = [], 0
                batch.append(row)
                size += len(row.data)
            if batch:
                self._put(batch)
        except (LinkDown, P.ProtocolError) as e:
            if self.up is not False:
                log.warning("%s: database server %s unreachable (%s); rows stay in %s and are sent later",
                            self.db.node_id, self.cfg.server, e, self.db.path)
            self.up = False
            return False
        except (P.RemoteError, Rejected) as e:  # a rule or version clash: the store is not the server's
            log.error("%s: database server %s refused rows: %s", self.db.node_id, self.cfg.server, e)
            self.up = False
            return False
        if self.up is not True:
            log.info("%s: forwarding rows to database server %s", self.db.node_id, self.cfg.server)
        self.up = True
        self.acked_seq = until
        return True

    def _put(self, rows: list) -> None:
        self.rows_new += self.channel.put(rows)
        self.rows_sent += len(rows)

    def close(self) -> None:
        self.channel.close()
