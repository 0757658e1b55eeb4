"""Distributed database without sockets: rows, hash, table rules, store, translators, links, config."""

from __future__ import annotations

import io
import random
import sqlite3

import cv2
import numpy as np
import pytest

from minequad.config import load_config
from minequad.db import (
    ACK_FEATURE,
    Database,
    DataType,
    Hysteresis,
    LinkQualityMonitor,
    Rejected,
    RowError,
    collision_probability,
    decode,
    encode,
    make_row,
)
from minequad.db import keys as dbkeys
from minequad.db.config import DatabaseConfig
from minequad.db.translators import DecodeError, Translators, pack_arrays, unpack_arrays
from minequad.errors import UserError
from minequad.messages import (
    ArtifactReport,
    BluetoothReport,
    Keyframe,
    LinkQuality,
    MissionStatus,
    Mode,
    Pose,
    PoseGraph,
    RobotState,
    Twist,
)


def test_row_roundtrip_and_every_flipped_byte_is_caught():
    row = make_row("robot1", "artifact", "a1", 3, DataType.JSON, 200, 12.5, b'{"x":1}')
    raw = encode(row)
    assert decode(raw) == row and len(row.hash) == 6
    for i in range(len(raw)):
        bad = bytearray(raw)
        bad[i] ^= 0x01
        with pytest.raises(RowError):
            decode(bytes(bad))
    with pytest.raises(RowError, match="exceeds"):
        decode(raw, max_bytes=len(raw) - 1)
    with pytest.raises(RowError):
        decode(raw[:-1])


def test_hash_covers_identity_and_version():
    a = make_row("robot1", "f", "k", 1, 0, 0, 0.0, b"same")
    assert make_row("robot1", "f", "k", 2, 0, 0, 0.0, b"same").hash != a.hash
    assert make_row("robot2", "f", "k", 1, 0, 0, 0.0, b"same").hash != a.hash
    assert make_row("robot1", "f", "k2", 1, 0, 0, 0.0, b"same").hash != a.hash


def test_collision_probability_at_50k_messages_is_below_the_papers_bound():
    p = collision_probability(50_000)
    upper = 50_000 * 49_999 / 2 / 2.0**48  # union bound over the n(n-1)/2 pairs
    assert p <= upper < 1e-5  # 0.001 %, as Sec. VIII-A claims
    assert p > 0.99 * upper  # the exact product is close to the bound here
    assert 0.030 < collision_probability(2**22) < 0.031  # 1 - exp(-1/32): the function does grow


def test_versions_are_kept_and_the_newest_is_latest(tmp_path):
    db = Database(tmp_path / "r.sqlite", "robot1")
    v1 = db.put("pose_graph", b"g1", priority=100)
    v2 = db.put("pose_graph", b"g1g2", priority=100)
    assert (v1.version, v2.version) == (1, 2) and v1.hash != v2.hash
    assert db.latest("robot1", "pose_graph").data == b"g1g2"
    assert [r.data for r in db.versions("robot1", "pose_graph")] == [b"g1", b"g1g2"]
    assert len(db.list(latest_only=True)) == 1 and len(db.list()) == 2


def test_persistence_reopens_every_row_and_checks_the_owner(tmp_path):
    p = tmp_path / "r.sqlite"
    db = Database(p, "robot1")
    rows = [db.put("s", bytes([i]) * i, key=str(i % 3), priority=i % 5) for i in range(50)]
    db.close()
    db = Database(p, "robot1")
    assert db.hashes() == {r.hash for r in rows} and db.get(rows[7].hash) == rows[7]
    assert db.put("s", b"next", key="0").version == 18  # versions continue after the reopen
    db.close()
    with pytest.raises(UserError, match="belongs to node 'robot1'"):
        Database(p, "robot2")


def test_a_row_corrupted_on_disk_is_not_served(tmp_path, caplog):
    p = tmp_path / "r.sqlite"
    db = Database(p, "robot1")
    good, bad = db.put("s", b"good"), db.put("s", b"bad!")
    db.close()
    con = sqlite3.connect(p)
    raw = bytearray(con.execute("SELECT raw FROM rows WHERE hash=?", (bad.hash,)).fetchone()[0])
    raw[-8] ^= 0xFF
    con.execute("UPDATE rows SET raw=? WHERE hash=?", (bytes(raw), bad.hash))
    con.commit()
    con.close()
    db = Database(p, "robot1")
    assert db.has(good.hash) and not db.has(bad.hash)
    assert "fails verification" in caplog.text


def _rot(p, hash_: bytes) -> None:
    """Flip a byte of one stored row's bytes, as bit rot would."""
    con = sqlite3.connect(p)
    raw = bytearray(con.execute("SELECT raw FROM rows WHERE hash=?", (hash_,)).fetchone()[0])
    raw[len(raw) // 2] ^= 0x01
    con.execute("UPDATE rows SET raw=? WHERE hash=?", (bytes(raw), hash_))
    con.commit()
    con.close()


def test_bit_rot_in_the_newest_row_is_quarantined_and_the_node_keeps_writing(tmp_path):
    p = tmp_path / "r.sqlite"
    db = Database(p, "robot1")
    db.put("s", b"v1")
    newest = db.put("s", b"v2")  # the newest version of its identity, and the newest row
    base = Database(None, "basestation")  # a peer that had pulled both
    base.insert(db.list(), source="robot1")
    ack = base.ack(newest.hash)
    db.insert([ack], source="basestation", progress=("basestation", 1))
    db.close()
    _rot(p, newest.hash)
    db = Database(p, "robot1")
    first = db.epoch << 32  # this incarnation numbers its rows from here
    assert not db.has(newest.hash) and db.max_seq == first + 3
    again = db.put("s", b"v3")  # neither its seq nor its version is reused
    assert again.version == 3 and db.seq(again.hash) == first + 4
    assert db.put("other", b"x").version == 1
    assert db.peer_since("basestation") == 0  # every peer is listed afresh, to fetch the row again
    con = sqlite3.connect(p)
    (n, raw), = con.execute("SELECT count(*), raw FROM quarantine").fetchall()
    con.close()
    assert n == 1 and raw != encode(newest)  # the damaged bytes are kept, not served
    # The copy a peer holds comes back (an own-table row we did write); an invented one does not.
    forged = make_row("robot1", "s", "", 9, DataType.BINARY, 0, 0.0, b"never written")
    new, rejected = db.insert([newest, forged], source="basestation")
    assert new == 1 and [r.hash for r, _ in rejected] == [forged.hash] and db.has(newest.hash)
    assert [r.data for r in db.versions("robot1", "s")] == [b"v1", b"v2", b"v3"]
    db.close()
    db = Database(p, "robot1")  # and after another restart all of it verifies
    assert db.has(newest.hash) and db.head("robot1", "s") == first + 3 and db.max_seq == first + 6
    db.close()


def test_a_store_has_one_writer_and_readers_never_write(tmp_path):
    p = tmp_path / "r.sqlite"
    db = Database(p, "robot1")
    row = db.put("s", b"x")
    with pytest.raises(UserError, match="in use by another writer"):
        Database(p, "robot1")
    ro = Database(p, "robot1", read_only=True)
    assert ro.get(row.hash).data == b"x"
    with pytest.raises(UserError, match="read-only"):
        ro.put("s", b"y")
    ro.close()
    db.put("s", b"z")  # the writer is untouched
    db.close()
    Database(p, "robot1").close()  # free again once closed
    empty = tmp_path / "empty.sqlite"
    empty.write_bytes(b"")
    with pytest.raises(UserError, match="not a minequad database"):
        Database(empty, "robot1", read_only=True)
    assert empty.stat().st_size == 0
    with pytest.raises(UserError, match="no database there"):
        Database(tmp_path / "missing.sqlite", "robot1", read_only=True)
    assert not (tmp_path / "missing.sqlite").exists()


def test_a_rotten_ack_is_written_again_at_a_new_version(tmp_path):
    p = tmp_path / "b.sqlite"
    robot, base = Database(None, "robot1"), Database(p, "basestation")
    r = robot.put("artifact", b"x")
    base.insert([r], source="robot1")
    first = base.ack(r.hash)
    base.close()
    _rot(p, first.hash)
    base = Database(p, "basestation")
    assert not base.is_acked(r.hash)
    second = base.ack(r.hash)
    assert second.version == 2 and base.is_acked(r.hash)
    base.close()


def test_table_rules():
    robot, base = Database(None, "robot1"), Database(None, "basestation")
    r = robot.put("artifact", b"x")
    with pytest.raises(Rejected, match="only the basestation"):
        robot.ack(r.hash)
    forged_ack = make_row("robot1", "artifact", "", 2, DataType.ACK, 0, 0.0, r.hash, ack=True)
    n, rej = base.insert([forged_ack], source="robot1")
    assert n == 0 and "only the basestation may set Ack" in rej[0][1]
    assert base.insert([r], source="robot1") == (1, [])
    ack = base.ack(r.hash)
    assert ack.table == "basestation" and ack.feature == ACK_FEATURE and base.is_acked(r.hash)
    assert base.ack(r.hash) == ack  # acking twice writes nothing new
    # the ack travels back as an ordinary row of the base's table
    assert robot.insert([ack], source="basestation") == (1, []) and robot.is_acked(r.hash)
    # no peer may hand us a row of our own table that we never wrote
    foreign = make_row("robot1", "artifact", "", 9, 0, 0, 0.0, b"forged")
    assert "our own table" in robot.insert([foreign], source="basestation")[1][0][1]
    # a second, different row claiming an existing identity + version is refused
    twin = make_row("robot1", "artifact", "", 1, 0, 0, 0.0, b"other")
    assert "already stored with another hash" in base.insert([twin], source="robot2")[1][0][1]
    with pytest.raises(Rejected, match="reserved"):
        base.put(ACK_FEATURE, b"123456")


def test_hash_pages_follow_priority_and_cover_each_row_once():
    rng = random.Random(1)
    db = Database(None, "robot1")
    rows = [db.put("f", rng.randbytes(4), key=str(i), priority=rng.choice([0, 7, 200, 255]))
            for i in range(500)]
    seq = {r.hash: i + 1 for i, r in enumerate(rows)}
    prio = {r.hash: r.priority for r in rows}
    got, after = [], None
    while True:
        page, after = db.hash_page(0, db.max_seq, after, 37)
        got += page
        if after is None:
            break
    assert sorted(got) == sorted(seq) and len(got) == len(set(got))
    keys = [(-prio[h], seq[h]) for h in got]
    assert keys == sorted(keys)
    tail, _ = db.hash_page(400, db.max_seq, None, 1000)  # incremental listing: only what came later
    assert {seq[h] for h in tail} == set(range(401, 501))


def _png(seed: int = 0) -> bytes:
    img = np.random.default_rng(seed).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def test_translators_roundtrip_through_the_database():
    cfg = DatabaseConfig(node_id="robot1")
    tr = Translators(cfg.features)
    db = Database(None, "robot1")
    pose = Pose(np.array([1.0, 2.0, 0.3]), np.array([0.0, 0.0, 0.0, 1.0]))
    msgs = [
        ArtifactReport("a1", "backpack", np.array([3.0, 4.0, 0.5]), 10.0, 0.9, 4),
        ArtifactReport("a2", "survivor", np.array([3.0, 4.0, 0.5]), 10.5, 0.7, 4,
                       {"detections": 5.0, "ir_max_c": 31.5}, b"\xff\xd8jpeg bytes\xff\xd9"),
        RobotState(11.0, pose, Mode.WALK, False, Twist(0.5, 0.0, 0.1)),
        BluetoothReport(12.0, "AA:BB:CC:DD:EE:FF", -61.0, pose, "phone"),
        Keyframe(4, 13.0, pose, _png(), 1, 2),
        Keyframe(5, 13.5, pose, _png(1)),  # steps not known
        PoseGraph(14.0, np.arange(3), np.tile([0, 0, 0, 1.0, 0, 0, 0], (3, 1)), np.array([[0, 1], [1, 2]]),
                  ("icp", "loop")),
        PoseGraph(14.5, np.arange(2), np.tile([0, 0, 0, 1.0, 0, 0, 0], (2, 1)), np.array([[0, 1]])),
        MissionStatus(15.0, "EXPLORE", "EXPLORE (fallback: breadcrumbs)", 12.0, 240.0, ["L"], ["R", "R"], 7),
    ]
    for m in msgs:
        row = tr.write(db, m)
        assert row.priority == cfg.features[row.feature].priority and row.stamp == m.stamp
        back = tr.read(db.get(row.hash))
        assert type(back) is type(m)
        for f in m.__dataclass_fields__:
            a, b = getattr(m, f), getattr(back, f)
            if isinstance(a, Pose):
                assert np.allclose(a.position, b.position) and np.allclose(a.quaternion, b.quaternion)
            elif isinstance(a, np.ndarray):
                assert np.array_equal(a, b)
            else:
                assert a == b, f
    stronger = BluetoothReport(15.0, "AA:BB:CC:DD:EE:FF", -40.0, pose)
    assert tr.write(db, stronger).version == 2  # the same phone, heard louder: a new version


def test_rows_written_before_keyframe_steps_edge_kinds_and_the_mission_translator_still_read():
    import json
    import struct

    tr = Translators(DatabaseConfig().features)
    db = Database(None, "robot1")
    pose = Pose(np.array([1.0, 2.0, 0.3]), np.array([1.0, 0.0, 0.0, 0.0]))
    png = _png(2)
    old_kf = struct.pack("<Qd7d", 9, 3.0, *pose.position, *pose.quaternion) + png  # id, stamp, pose, PNG
    kf = tr.read(db.put("keyframe", old_kf, key="9", dtype=DataType.PNG, priority=50))
    assert (kf.id, kf.png, kf.row_step, kf.col_step) == (9, png, 0, 0)
    old_pg = pack_arrays({"stamp": np.array([4.0]), "node_ids": np.arange(2), "poses": np.zeros((2, 7)),
                          "edges": np.array([[0, 1]])})
    pg = tr.read(db.put("pose_graph", old_pg, dtype=DataType.ARRAYS, priority=100))
    assert pg.kinds == () and pg.edges.tolist() == [[0, 1]]
    # team.writers wrote the mission state as JSON with these keys before it had a translator
    old_ms = {"stamp": 5.0, "state": "RETURN", "label": "RETURN", "elapsed_s": 200.0, "time_limit_s": 180.0,
              "turns_left": [], "turns_taken": ["L"], "keyframes": 12}
    ms = tr.read(db.put("mission", json.dumps(old_ms).encode(), dtype=DataType.JSON, priority=150))
    assert ms == MissionStatus(5.0, "RETURN", "RETURN", 200.0, 180.0, [], ["L"], 12)
    with pytest.raises(ValueError, match="unknown edge kinds"):
        tr.write(db, PoseGraph(1.0, np.arange(2), np.zeros((2, 7)), np.array([[0, 1]]), ("gps",)))
    with pytest.raises(ValueError, match="kinds for"):
        tr.write(db, PoseGraph(1.0, np.arange(2), np.zeros((2, 7)), np.array([[0, 1]]), ("icp", "odom")))
    bad = pack_arrays({"stamp": np.array([4.0]), "node_ids": np.arange(2), "poses": np.zeros((2, 7)),
                       "edges": np.array([[0, 1]]), "kinds": np.array([7], np.uint8)})
    with pytest.raises(DecodeError):
        tr.read(db.put("pose_graph", bad, dtype=DataType.ARRAYS, priority=100))
    steps_no_png = struct.pack("<Qd7dHH", 1, 1.0, *pose.position, *pose.quaternion, 1, 2) + b"junk"
    with pytest.raises(DecodeError):
        tr.read(db.put("keyframe", steps_no_png, key="1", dtype=DataType.PNG, priority=50))


def test_array_container_refuses_objects_and_truncation():
    blob = pack_arrays({"a": np.arange(6, dtype=np.float32).reshape(2, 3)})
    assert np.array_equal(unpack_arrays(blob)["a"], np.arange(6, dtype=np.float32).reshape(2, 3))
    with pytest.raises(DecodeError):
        unpack_arrays(blob[:-1])
    with pytest.raises(DecodeError):
        unpack_arrays(blob.replace(b"<f4", b"|O8"))
    with pytest.raises(ValueError):
        pack_arrays({"o": np.array([io.BytesIO()], dtype=object)})


def test_hysteresis_ignores_a_flapping_link():
    h = Hysteresis(up_after=3, down_after=2)
    assert [h.update(s) for s in [True, False, True, True, False, True, True, True]] == [False] * 7 + [True]
    assert [h.update(s) for s in [False, True, False, False]] == [True, True, True, False]
    m = LinkQualityMonitor("basestation", up_bps=1e6, down_bps=2e5, up_after=2, down_after=1)
    for bw in (5e6, 5e6):
        m.on_link(LinkQuality(0.0, "basestation", True, -50.0, bw))
    assert m.good
    m.on_link(LinkQuality(0.0, "basestation", True, -70.0, 5e5))  # inside the band: stays up
    m.on_link(LinkQuality(0.0, "robot2", False, -99.0, 0.0))  # another peer's report
    assert m.good
    m.on_link(LinkQuality(0.0, "basestation", False, -99.0, 0.0))
    assert not m.good


def test_config_file_and_bad_values_name_the_line(tmp_path):
    assert load_config(DatabaseConfig, "configs/database.yaml") == DatabaseConfig()
    bad = tmp_path / "db.yaml"
    bad.write_text("node_id: r1\nchannel:\n  timeout_s: -1\n")
    with pytest.raises(UserError, match=r"db.yaml:3: channel.timeout_s"):
        load_config(DatabaseConfig, bad)
    with pytest.raises(UserError, match="unknown 'nope'"):
        Translators({"x": DatabaseConfig().features["artifact"].model_copy(update={"translator": "nope"})})


def test_keys_generate_and_load(tmp_path):
    dirs = dbkeys.generate(["basestation", "robot1"], tmp_path)
    k, ring = dbkeys.load(dirs["robot1"], "robot1")
    kb, _ = dbkeys.load(dirs["basestation"], "basestation")
    assert ring.node_of(kb.public) == "basestation" and ring.node_of(k.public) == "robot1"
    with pytest.raises(UserError, match="already exist"):
        dbkeys.generate(["robot1"], tmp_path)
    with pytest.raises(UserError, match="no key pair"):
        dbkeys.load(dirs["robot1"], "robot2")
