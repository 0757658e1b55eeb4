"""Distributed database on real sockets: CurveZMQ on loopback, ephemeral ports, injected cuts."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap

import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbnet import FAST, channel
from minequad.db import Channel, Database, DatabaseServer, HeartbeatMonitor, LinkDown, NodeKeys
from minequad.db import keys as dbkeys
from minequad.db import protocol as P
from minequad.db.config import ChannelConfig, ServerConfig
from minequad.db.linkproxy import LinkProxy
from minequad.db.row import encode, make_row


def fill(db: Database, n: int, seed: int, big_every: int = 10) -> None:
    rng = random.Random(seed)
    for i in range(n):
        size = 20_000 if i % big_every == 0 else rng.randint(10, 400)
        prio = rng.choice([10, 50, 150, 200, 255])
        db.put(f"f{i % 4}", rng.randbytes(size), key=str(i % 25), priority=prio)


def same_tables(a: Database, b: Database) -> bool:
    return a.hashes() == b.hashes() and all(a.raw(h) == b.raw(h) for h in a.hashes())


def test_sync_pulls_everything_then_only_what_is_new(keys, serve):
    robot, base = Database(None, "robot1"), Database(None, "basestation")
    fill(robot, 120, 0)
    srv = serve(robot)
    ch = channel(keys, base, "robot1", srv.endpoint)
    s1 = ch.sync()
    assert s1.completed and s1.rows_new == 120 and same_tables(robot, base)
    robot.put("f0", b"late", key="x", priority=1)
    s2 = ch.sync()
    assert s2.completed and s2.rows_new == 1 and s2.requests == 2  # one LIST page, one GET
    assert srv.counters()["rows_resent"] == 0
    ch.close()


def test_a_peer_with_a_new_database_is_listed_from_the_start(keys, serve):
    old, base = Database(None, "robot1"), Database(None, "basestation")
    fill(old, 30, 8)
    srv = serve(old)
    ch = channel(keys, base, "robot1", srv.endpoint)
    assert ch.sync().completed and base.peer_since("robot1") == 30
    ch.close()
    fresh = Database(None, "robot1")  # robot1 reinstalled: new rows, numbered from 1 again
    late = fresh.put("status", b"after the reinstall", key="new")
    srv2 = serve(fresh)
    ch = channel(keys, base, "robot1", srv2.endpoint)
    assert ch.sync().completed and base.has(late.hash) and base.peer_since("robot1") == 1
    ch.close()


def test_100_seeded_cuts_lose_and_duplicate_nothing(keys, serve, tmp_path):
    robot = Database(tmp_path / "robot1.sqlite", "robot1")
    fill(robot, 200, 1)
    srv = serve(robot)
    base = Database(tmp_path / "base.sqlite", "basestation")
    with LinkProxy(srv.endpoint) as clean:  # measure the transfer once to place the cuts inside it
        ch = channel(keys, Database(None, "basestation"), "robot1", clean.endpoint)
        assert ch.sync().completed
        ch.close()
        total = clean.bytes_total
    served_before = srv.counters()["rows_served"]
    rng = random.Random(42)
    with LinkProxy(srv.endpoint) as px:
        px.cut_at(rng.sample(range(1, total), 100))
        ch = channel(keys, base, "robot1", px.endpoint)
        for _ in range(200):
            if ch.sync().completed:
                break
        assert px.cuts == 100
        ch.close()
    assert same_tables(robot, base) and len(base) == 200
    dup = base._sql.execute("SELECT COUNT(*), COUNT(DISTINCT hash) FROM rows").fetchone()
    assert dup == (200, 200)
    resent = srv.counters()["rows_served"] - served_before - 200
    assert 0 <= resent <= 100  # batch_rows=1: a cut re-sends at most the one row in flight
    base.close()


def test_priority_order_holds_on_a_slow_link(keys, serve):
    robot, base = Database(None, "robot1"), Database(None, "basestation")
    rng = random.Random(3)
    for i in range(40):
        robot.put("kf", rng.randbytes(4000), key=str(i), priority=rng.randrange(256))
    srv = serve(robot)
    with LinkProxy(srv.endpoint, bandwidth_bps=8e6) as px:
        px.cut_at([80_000])  # about half of the transfer
        ch = channel(keys, base, "robot1", px.endpoint, ChannelConfig(timeout_s=0.5, retries=1))
        s = ch.sync()
        assert not s.completed and 5 < len(base) < 40
        got = [robot.get(h).priority for h in base.hashes()]
        missing = [robot.get(h).priority for h in robot.hashes() - base.hashes()]
        assert min(got) >= max(missing)  # what got through is the most important part
        arrival = sorted(base.hashes(), key=base.seq)
        prios = [robot.get(h).priority for h in arrival]
        assert prios == sorted(prios, reverse=True)
        assert ch.sync().completed and same_tables(robot, base)
        ch.close()


def test_corrupted_payload_is_rejected_by_its_hash(keys, serve, caplog):
    robot, base = Database(None, "robot1"), Database(None, "basestation")
    good, bad = robot.put("f", b"fine"), robot.put("f", b"tampered")
    original = robot._raw[bad.hash]
    raw = bytearray(original)
    raw[-10] ^= 0x20  # the peer's copy rots (or the peer lies): CurveZMQ cannot see this
    robot._raw[bad.hash] = bytes(raw)
    srv = serve(robot)
    ch = channel(keys, base, "robot1", srv.endpoint)
    s = ch.sync()
    assert base.has(good.hash) and not base.has(bad.hash)
    assert s.rows_rejected == 1 and "hash mismatch" in s.rejected[0][1] and "hash mismatch" in caplog.text
    assert base.peer_since("robot1") == 0  # the damaged row will be listed again next time
    robot._raw[bad.hash] = original  # repaired: the next sync fetches it
    assert ch.sync().completed and base.has(bad.hash) and base.peer_since("robot1") == robot.max_seq
    ch.close()


def test_a_peer_that_lost_a_listed_row_does_not_stall_the_sync(keys, serve, caplog):
    robot, base = Database(None, "robot1"), Database(None, "basestation")
    fill(robot, 20, 9, big_every=1000)
    robot_row = robot.list()[3]
    lost = robot_row.hash
    srv = serve(robot)
    del robot._raw[lost]  # its store is damaged: the row is still listed but cannot be sent
    ch = channel(keys, base, "robot1", srv.endpoint)
    s = ch.sync()
    assert s.completed and len(base) == 19 and not base.has(lost) and "unknown hash" in caplog.text
    assert base.peer_since("robot1") == 0  # it will be asked for again
    robot._raw[lost] = encode(robot_row)  # repaired
    assert ch.sync().completed and base.has(lost) and base.peer_since("robot1") == robot.max_seq
    ch.close()


def test_table_rules_are_enforced_on_put(keys, serve):
    base = Database(None, "basestation")
    srv = serve(base)
    ch = channel(keys, Database(None, "robot1"), "basestation", srv.endpoint)
    mine = make_row("robot1", "artifact", "a", 1, 1, 200, 1.0, b"{}")
    assert ch.put([mine]) == 1 and base.has(mine.hash)
    other = make_row("robot2", "artifact", "a", 1, 1, 200, 1.0, b"{}")
    with pytest.raises(P.RemoteError, match="may write only its own table"):
        ch.put([other])
    with pytest.raises(P.RemoteError, match="may write only its own table"):
        ch.put([make_row("basestation", "ack", mine.hex, 1, 4, 255, 1.0, mine.hash, ack=True)])
    with pytest.raises(P.RemoteError, match="only the basestation may set Ack"):
        ch.put([make_row("robot1", "artifact", "b", 1, 1, 200, 1.0, b"{}", ack=True)])
    with pytest.raises(P.RemoteError, match="already stored with another hash"):
        ch.put([make_row("robot1", "artifact", "a", 1, 1, 200, 1.0, b"[]")])
    assert len(base) == 1 and not base.has(other.hash)
    assert ch.head("robot1", "artifact", "a") == 1
    ch.close()


def test_unknown_key_is_refused_and_the_server_keeps_serving(keys, serve):
    ks, ring = keys
    srv = serve(Database(None, "basestation"))
    intruder = NodeKeys.generate("robot9")
    ch = Channel(Database(None, "robot9"), "basestation", srv.endpoint, intruder, ring.public("basestation"),
                 ChannelConfig(timeout_s=2.0, retries=1))
    with pytest.raises(LinkDown):
        ch.ping()
    ch.close()
    assert srv.counters()["auth_denied"] >= 1
    ok = channel(keys, Database(None, "robot1"), "basestation", srv.endpoint)
    assert ok.ping() < 1.0
    ok.close()


def test_three_node_relay_and_the_ack_travels_back(keys, serve):
    r1, r2, base = Database(None, "robot1"), Database(None, "robot2"), Database(None, "basestation")
    s1, s2, sb = serve(r1), serve(r2), serve(base)
    found = r2.put("artifact", b'{"type":"drill"}', key="d1", priority=200)
    # robot2 never talks to the base: robot1 meets robot2, then the base
    r1_from_r2 = channel(keys, r1, "robot2", s2.endpoint)
    base_from_r1 = channel(keys, base, "robot1", s1.endpoint)
    r1_from_base = channel(keys, r1, "basestation", sb.endpoint)
    r2_from_r1 = channel(keys, r2, "robot1", s1.endpoint)
    assert r1_from_r2.sync().completed and r1.has(found.hash)
    assert base_from_r1.sync().completed and base.get(found.hash) == found
    ack = base.ack(found.hash)
    assert r1_from_base.sync().completed and r1.is_acked(found.hash)
    assert r2_from_r1.sync().completed and r2.is_acked(found.hash) and r2.get(ack.hash) == ack
    # a relay cannot slip rows of the base's own table past it, nor of the receiver's own table
    forged = make_row("robot2", "artifact", "d1", 2, 1, 200, 0.0, b"{}")
    r1.insert([forged], source="robot2")
    n, rejected = r2.insert([r1.get(forged.hash)], source="robot1")
    assert n == 0 and "own table" in rejected[0][1]
    for c in (r1_from_r2, base_from_r1, r1_from_base, r2_from_r1):
        c.close()


def test_heartbeat_monitor_follows_the_link_with_hysteresis(keys, serve):
    srv = serve(Database(None, "robot1"))
    with LinkProxy(srv.endpoint) as px:
        ch = channel(keys, Database(None, "basestation"), "robot1", px.endpoint)
        mon = HeartbeatMonitor(lambda: ch.probe(0.3), max_rtt_s=0.3, up_after=2, down_after=2)
        ch.monitor = mon
        assert [mon.sample(), mon.sample()] == [False, True]
        assert ch.step() is not None
        px.set_up(False)
        assert [mon.sample(), mon.sample()] == [True, False]
        assert ch.step() is None  # no sync attempted while down
        px.set_up(True)
        assert [mon.sample(), mon.sample()] == [False, True]
        ch.close()


def test_oversized_and_malformed_frames_get_errors_not_crashes(keys, serve):
    srv = serve(Database(None, "basestation"), ServerConfig(max_frame_bytes=65536, max_frames=8))
    ch = channel(keys, Database(None, "robot1"), "basestation", srv.endpoint,
                 ChannelConfig(timeout_s=0.5, retries=1))
    with pytest.raises(P.RemoteError, match="frame of 100000 bytes exceeds the limit of 65536"):
        ch.request([P.PUT, b"\0" * 100_000])
    with pytest.raises(LinkDown):  # libzmq drops a connection that sends a frame past MAXMSGSIZE
        ch.request([P.PUT, b"\0" * 200_000])
    with pytest.raises(P.RemoteError, match="exceed the limit"):
        ch.request([P.GET] + [b"x"] * 10)
    with pytest.raises(P.RemoteError, match="out of order"):
        ch.request([P.LIST, P.LIST_REQ.pack(5, 3, 0, 0, 0, 10)])
    with pytest.raises(P.RemoteError, match="unknown command"):
        ch.request([b"DROP TABLE"])
    assert ch.ping() < 1.0
    ch.close()


@pytest.fixture(scope="module")
def fuzz_target(keys):
    ks, ring = keys
    robot = Database(None, "robot1")
    fill(robot, 30, 5)
    srv = DatabaseServer(robot, ks["robot1"], ring, ServerConfig(max_frame_bytes=1 << 20)).start()
    ctx = zmq.Context()
    sock = ctx.socket(zmq.REQ)
    sock.curve_serverkey = ks["robot1"].public
    sock.curve_publickey, sock.curve_secretkey = ks["basestation"].public, ks["basestation"].secret
    sock.linger = 0
    sock.connect(srv.endpoint)
    yield srv, sock, robot
    sock.close(0)
    ctx.term()
    srv.stop()


_frame = st.one_of(st.binary(max_size=64), st.sampled_from(P.COMMANDS),
                   st.builds(lambda *a: P.LIST_REQ.pack(*a), st.integers(0, 2**64 - 1),
                             st.integers(0, 2**64 - 1), st.integers(0, 255), st.integers(0, 255),
                             st.integers(0, 2**64 - 1), st.integers(0, 2**32 - 1)))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=st.lists(_frame, min_size=1, max_size=6))
def test_fuzzed_frames_never_crash_or_wedge_the_server(fuzz_target, frames):
    srv, sock, robot = fuzz_target
    sock.send_multipart(frames)
    assert sock.poll(5000), "server did not answer"
    reply = sock.recv_multipart()
    assert reply[0] in (P.OK, P.ERR)
    sock.send_multipart([P.PING])
    assert sock.poll(5000) and sock.recv_multipart()[0] == P.OK


def _start_server(cfg_path, env):
    proc = subprocess.Popen([sys.executable, "-m", "minequad.db.cli", "serve", "-c", str(cfg_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    line = proc.stdout.readline()
    assert line.startswith("serving robot1 on "), line
    return proc, line.split(" on ")[1].strip()


def test_sigkill_and_restart_keeps_every_row(tmp_path):
    dirs = dbkeys.generate(["basestation", "robot1"], tmp_path / "keys")
    cfg = tmp_path / "robot1.yaml"
    cfg.write_text(textwrap.dedent(f"""
        node_id: robot1
        path: {tmp_path}/robot1.sqlite
        keys_dir: {tmp_path}/keys/robot1
        link: {{kind: always}}
    """))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    kb, ring = dbkeys.load(dirs["basestation"], "basestation")
    proc, endpoint = _start_server(cfg, env)
    kr1, _ = dbkeys.load(dirs["robot1"], "robot1")
    # the operator writes into robot1's table through its running server, as robot1
    op = Channel(Database(None, "robot1"), "robot1", endpoint, kr1, ring.public("robot1"), FAST)
    stored = []
    for i in range(40):
        row = make_row("robot1", "status", "", i + 1, 1, 150, float(i), f'{{"i":{i}}}'.encode())
        assert op.put([row]) == 1  # the reply comes after the commit
        stored.append(row.hash)
    op.close()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    proc, endpoint = _start_server(cfg, env)
    try:
        base = Database(None, "basestation")
        ch = Channel(base, "robot1", endpoint, kb, ring.public("robot1"), FAST)
        assert ch.sync().completed
        assert base.hashes() == set(stored)
        ch.close()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()


def test_local_puts_survive_sigkill(tmp_path):
    script = textwrap.dedent(f"""
        from minequad.db import Database
        db = Database({str(tmp_path / 'r.sqlite')!r}, "robot1")
        i = 0
        while True:
            print(db.put("status", b"x" * 100, key=str(i % 7)).hex, flush=True)
            i += 1
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    printed = [proc.stdout.readline().strip() for _ in range(200)]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    db = Database(tmp_path / "r.sqlite", "robot1")
    have = {h.hex() for h in db.hashes()}
    assert set(printed) <= have and len(have) >= 200


def test_a_row_quarantined_for_bit_rot_comes_back_from_a_peer_at_the_next_sync(keys, serve, tmp_path):
    import sqlite3

    p = tmp_path / "r1.sqlite"
    robot, base = Database(p, "robot1"), Database(None, "basestation")
    fill(robot, 20, 3)
    srv = serve(base)
    ch = channel(keys, robot, "basestation", srv.endpoint)
    base.insert(robot.list(), source="robot1")  # the basestation had pulled them all
    assert ch.sync().completed and robot.peer_since("basestation") > 0
    ch.close()
    robot.close()
    victim = max(base.list(table="robot1"), key=lambda r: r.version)
    con = sqlite3.connect(p)
    con.execute("UPDATE rows SET raw=substr(raw, 1, length(raw) - 1) || x'00' WHERE hash=?", (victim.hash,))
    con.commit()
    con.close()
    robot = Database(p, "robot1")
    assert not robot.has(victim.hash)
    ch = channel(keys, robot, "basestation", srv.endpoint)
    st = ch.sync()
    assert st.completed and st.rows_new == 1 and robot.has(victim.hash) and same_tables(robot, base)
    ch.close()
    robot.close()
