"""Scenario: a robot whose disk was wiped comes back mid-mission with empty storage.

Three database nodes (basestation, robot1, robot2) with their own SQLite stores, CurveZMQ servers on
loopback and signing keys, syncing as in a mission. robot1 reports, its teammates and the base pull
its rows, then its store is deleted and it restarts as a new incarnation (a later epoch). Its new rows
never clash with the copies the others hold, their sync cursors do not hide what it writes after the
restart (even more rows than before), nothing already synced is lost anywhere, and its own signed rows
come back to it from its peers.
"""

from __future__ import annotations

import json

import pytest

from minequad.db.config import DatabaseConfig, LinkConfig
from minequad.db.keys import generate, load
from minequad.db.node import DatabaseNode
from minequad.db.row import DataType

pytestmark = pytest.mark.scenario

NODES = ("basestation", "robot1", "robot2")


def node(tmp_path, name, epoch):
    cfg = DatabaseConfig(node_id=name, path=str(tmp_path / "db" / f"{name}.sqlite"),
                         keys_dir=str(tmp_path / "keys" / name), link=LinkConfig(kind="always"), epoch=epoch)
    return DatabaseNode(cfg, *load(tmp_path / "keys" / name, name)).start()


def connect(nodes):
    """Every node pulls every other (what the radio allows in a mission when all are in range)."""
    for a in nodes.values():
        for b in nodes.values():
            if a is not b:
                a.channels.pop(b.db.node_id, None)
                a.add_peer(b.db.node_id, b.server.endpoint)


def sync(nodes, rounds=2):
    for i in range(rounds):
        for n in nodes.values():
            n.tick(float(i))
        for n in nodes.values():
            for peer, st in n.last.items():
                assert not st.rejected, f"{n.db.node_id} <- {peer}: {st.rejected}"


def report(db, t, n_keyframes):
    """What a robot writes in a while: its status, an artifact it keeps refining, its keyframes."""
    rows = [db.put("status", json.dumps({"t": t}).encode(), dtype=DataType.JSON, priority=150, stamp=t)]
    rows.append(db.put("artifact", json.dumps({"type": "drill", "t": t}).encode(), key="a1",
                       dtype=DataType.JSON, priority=200, stamp=t))
    rows += [db.put("keyframe", f"scan {t} {k}".encode(), key=str(k), priority=50, stamp=t)
             for k in range(n_keyframes)]
    return rows


def test_a_wiped_robot_comes_back_as_a_new_incarnation_and_nothing_clashes_or_is_lost(tmp_path):
    generate(list(NODES), tmp_path / "keys")
    nodes = {n: node(tmp_path, n, epoch=1000) for n in NODES}
    try:
        connect(nodes)
        before = report(nodes["robot1"].db, 10.0, 8) + report(nodes["robot1"].db, 20.0, 0)
        sync(nodes)
        for n in ("basestation", "robot2"):
            assert all(nodes[n].db.has(r.hash) for r in before)
        acked = nodes["basestation"].db.ack(before[1].hash)  # the operator has the first artifact report
        sync(nodes)
        # the disk is wiped: the store goes, the robot restarts later with empty storage
        nodes["robot1"].close()
        for f in (tmp_path / "db").glob("robot1.sqlite*"):
            f.unlink()
        nodes["robot1"] = node(tmp_path, "robot1", epoch=5000)
        r1 = nodes["robot1"].db
        assert len(r1) == 0 and r1.epoch == 5000
        # more rows than before the wipe, written before it meets anyone: the peers' cursors lie beyond
        # the old numbering, yet they must see all of these
        after = report(r1, 30.0, 30)
        assert len(after) > len(before)
        assert all(r.epoch == 5000 and r.version == 1 for r in after)  # numbering starts afresh, above
        connect(nodes)
        sync(nodes)  # no rejection anywhere (asserted in sync)
        for n in ("basestation", "robot2"):
            db = nodes[n].db
            assert all(db.has(r.hash) for r in before + after), n  # nothing lost, nothing refused
            assert db.latest("robot1", "status").data == after[0].data  # the newest is the new one
            assert [v.stamp for v in db.versions("robot1", "artifact", "a1")] == [10.0, 20.0, 30.0]
        # its own rows from before come back to it, signed by itself, and the base's ack with them
        assert all(r1.has(r.hash) for r in before) and r1.is_acked(before[1].hash) and r1.has(acked.hash)
        nxt = r1.put("status", b'{"t": 40}', dtype=DataType.JSON, priority=150, stamp=40.0)
        assert nxt.rank > max(v.rank for v in r1.versions("robot1", "status")[:-1])
        sync(nodes)
        assert nodes["basestation"].db.latest("robot1", "status") == nxt
        fingerprints = {n.db.fingerprint() for n in nodes.values()}
        assert len(fingerprints) == 1  # every store holds the same rows
    finally:
        for n in nodes.values():
            n.close()


def test_without_a_new_epoch_the_restarted_robot_is_hidden_or_clashes(tmp_path):
    """What happened before incarnations: the same numbering twice. The base's cursor hides the rows the
    restarted robot numbered below it, and those would be refused as conflicts anyway."""
    generate(["basestation", "robot1"], tmp_path / "keys")
    base, r1 = node(tmp_path, "basestation", 0), node(tmp_path, "robot1", 0)
    try:
        base.add_peer("robot1", r1.server.endpoint)
        report(r1.db, 10.0, 2)
        base.tick(0.0)
        r1.close()
        for f in (tmp_path / "db").glob("robot1.sqlite*"):
            f.unlink()
        r1 = node(tmp_path, "robot1", 0)
        after = report(r1.db, 30.0, 6)
        base.channels.pop("robot1")
        base.add_peer("robot1", r1.server.endpoint)
        base.tick(1.0)
        missing = [r for r in after if not base.db.has(r.hash)]
        assert len(missing) == 4  # status, artifact and two keyframes, numbered below the cursor
        new, rejected = base.db.insert(missing, source="robot1")
        assert new == 0 and all("already stored with another hash" in why for _, why in rejected)
    finally:
        base.close()
        r1.close()
