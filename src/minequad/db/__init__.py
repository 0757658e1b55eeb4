"""Distributed database (paper Sec. VIII, Table I, Figs. 9-10).

Modules: ``row`` (the message of Table I, its encoding and 48-bit hash),
``store`` (:class:`Database`: every row in memory, persisted in SQLite WAL),
``server`` (:class:`DatabaseServer`: ZeroMQ REP + CurveZMQ, table rules),
``signing`` (Ed25519 row signatures), ``channel`` (:class:`Channel`: the
client-driven pull with Lazy Pirate retries, in priority order, within a
byte budget per step), ``link`` (link monitors with hysteresis; the radio's
bandwidth), ``translators`` (robot messages <-> rows), ``node``
(:class:`DatabaseNode`: all of it for one node; ``add_peer``; each tick's
budget = bandwidth x dt), ``keys`` (CurveZMQ key pairs and signing keys),
``linkproxy`` (a byte-counting, cuttable TCP relay for tests and
benchmarks), ``cli`` (``minequad db``).

Usage::

    db = Database("out/db/robot1.sqlite", "robot1", basestation="basestation")
    row = db.put("artifact", data, key="a3", dtype=DataType.JSON, priority=200)
    server = DatabaseServer(db, my_keys, keyring).start()
    Channel(db, "basestation", "tcp://10.0.0.1:5600", my_keys, keyring.public("basestation")).sync()

Rules and how they are checked
------------------------------
- A row's identity is ``(table, feature, key)``; a put writes the next
  version. Versions are separate rows with separate hashes; nothing is erased.
  Each store is one incarnation of its node (``epoch``, its creation time):
  versions are ordered by ``epoch << 32 | version`` and a new incarnation (a
  wiped disk) writes above all the earlier ones, so it never clashes with the
  copies its peers hold.
- Only a table's owner writes it. Locally, :meth:`Database.put` writes only
  ``node_id``'s table. Over the wire, ``PUT`` is accepted only for rows whose
  table is the CurveZMQ-authenticated peer's own. On pull, a node refuses
  rows of its own table that it does not already hold unless it signed them
  (an earlier incarnation's rows coming back), and any second row claiming
  an existing identity + version.
- Only the basestation acks: an ack is a row of the basestation's table
  (feature ``ack``, ``ack=True``, data = the acked row's hash); a row with
  ``ack=True`` anywhere else is refused wherever it arrives. Robots learn of
  acks by pulling the base's table, directly or through a relay.

Threat model
------------
CurveZMQ authenticates and encrypts each channel: a server talks only to
keys in its keyring and knows which node each request comes from, and an
eavesdropper or a man in the middle without a node's secret key can neither
read nor alter traffic. The 48-bit hash is an integrity check against
corruption (bit rot on disk, bugs, a peer's damaged copy), not an
authenticity proof: anyone can compute it. Authorship is the owner's Ed25519
signature on each row (``signing``, 64 bytes per row, row format 2): a row
that arrives from a peer is stored only if its table's owner signed it, so an
authenticated but malicious node can no longer invent rows for a third node's
table, fake acks (rows of the base's table) included. Unsigned rows (format 1:
written before signatures, or by a node without a signing key) still read, and
are accepted only from their owner itself on its own channel; a node whose
keyring holds no signing keys at all trusts each channel as before. What a
signature cannot stop: a malicious node may withhold rows it relays, and a
node's stolen keys sign as that node. Keys are provisioned by the operator
(``minequad db keys``); a lost robot's keys must be removed from the keyrings.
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
    "DataType", "HeartbeatMonitor", "Hysteresis", "Keyring", "LinkDown", "LinkMonitor", "LinkQualityMonitor",
    "NodeKeys", "Rejected", "Row", "RowError", "SyncStats", "collision_probability", "decode", "encode",
    "make_row",
]
