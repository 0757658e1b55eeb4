"""Fixtures shared by several test modules."""

from __future__ import annotations

import pytest

from dbnet import NODES
from minequad.db import Database, DatabaseServer, Keyring, NodeKeys
from minequad.db.config import ServerConfig


@pytest.fixture(scope="module")
def keys():
    """CurveZMQ key pairs and the keyring of the basestation and two robots."""
    ks = {n: NodeKeys.generate(n) for n in NODES}
    return ks, Keyring({n: k.public for n, k in ks.items()})


@pytest.fixture
def serve(keys):
    """Start a database server on loopback for a Database; all are stopped after the test."""
    ks, ring = keys
    servers = []

    def start(db: Database, cfg: ServerConfig | None = None) -> DatabaseServer:
        s = DatabaseServer(db, ks[db.node_id], ring, cfg).start()
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.stop()
