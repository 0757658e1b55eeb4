"""Per-row Ed25519 signatures: an authenticated but malicious peer cannot invent a third node's rows."""

from __future__ import annotations

import dataclasses

import pytest

from dbnet import channel
from minequad.db import Database, Keyring, NodeKeys
from minequad.db import protocol as P
from minequad.db.keys import generate, load
from minequad.db.row import DataType, decode, digest, encode, make_row
from minequad.errors import UserError

NODES = ("basestation", "robot1", "robot2")


@pytest.fixture(scope="module")
def keys():
    """Key pairs with signing keys, and a keyring holding every node's CurveZMQ and signing public key
    (overrides conftest's ``keys``, so its ``serve`` serves with these)."""
    ks = {n: NodeKeys.generate(n) for n in NODES}
    return ks, Keyring({n: k.public for n, k in ks.items()}, {n: k.signer.public for n, k in ks.items()})


def store(keys, node, path=None):
    ks, ring = keys
    return Database(path, node, signer=ks[node].signer, verifier=ring.verifier)


def reforged(row, **changes):
    """``row`` with fields changed and its 48-bit hash recomputed, signature kept: what a forger can make."""
    r = dataclasses.replace(row, **changes)
    body = r.signed_body() if r.signature else encode(dataclasses.replace(r, hash=b""))
    return dataclasses.replace(r, hash=digest(body + r.signature))


def test_a_signed_row_round_trips_and_its_hash_covers_the_signature(keys):
    ks, ring = keys
    row = make_row("robot1", "artifact", "a1", 1, DataType.JSON, 200, 3.5, b"{}", signer=ks["robot1"].signer)
    raw = encode(row)
    assert raw[0] == 2 and len(row.signature) == 64 and decode(raw) == row
    assert ring.verifier.verify("robot1", row.signature, row.signed_body())
    assert not ring.verifier.verify("robot2", row.signature, row.signed_body())
    rotted = bytearray(raw)
    rotted[-10] ^= 1  # inside the signature
    with pytest.raises(ValueError, match="hash mismatch"):
        decode(bytes(rotted))
    # deterministic (RFC 8032): the same key and row are the same bytes
    again = make_row("robot1", "artifact", "a1", 1, DataType.JSON, 200, 3.5, b"{}",
                     signer=ks["robot1"].signer)
    assert encode(again) == raw


def test_a_relay_cannot_invent_rows_or_acks_for_a_third_node(keys, serve):
    r1, base = store(keys, "robot1"), store(keys, "basestation")
    r2 = store(keys, "robot2")  # the malicious relay: authenticated, but it writes what it likes
    genuine = r1.put("artifact", b'{"type": "drill"}', key="d1", priority=200)
    r2.insert([genuine], source="robot1")
    invented = make_row("robot1", "artifact", "d9", 1, DataType.JSON, 200, 1.0, b'{"type": "survivor"}')
    by_r2 = make_row("robot1", "artifact", "d8", 1, DataType.JSON, 200, 1.0, b"{}",
                     signer=keys[0]["robot2"].signer)
    altered = reforged(genuine, data=b'{"type": "backpack"}', key="d7")
    fake_ack = make_row("basestation", "ack", genuine.hex, 1, DataType.ACK, 255, 1.0, genuine.hash, ack=True)
    r2._commit([invented, by_r2, altered, fake_ack])  # straight into its own store: it is the attacker
    s2 = serve(r2)
    base_from_r2 = channel(keys, base, "robot2", s2.endpoint)
    st = base_from_r2.sync()
    assert st.completed and st.rows_new == 1 and st.rows_rejected == 4  # the fake ack: the base's own table
    assert base.has(genuine.hash)
    assert not any(base.has(r.hash) for r in (invented, by_r2, altered))
    assert not base.has(fake_ack.hash)
    r1_from_r2 = channel(keys, r1, "robot2", s2.endpoint)
    st = r1_from_r2.sync()
    assert st.rows_new == 0 and not r1.is_acked(genuine.hash)  # the fake ack does not reach robot1 either
    # the real ack, signed by the base, travels through an honest relay
    honest = store(keys, "robot2")
    honest.insert([base.ack(genuine.hash)], source="basestation")
    r1_from_honest = channel(keys, r1, "robot2", serve(honest).endpoint)
    assert r1_from_honest.sync().rows_new == 1 and r1.is_acked(genuine.hash)
    for c in (base_from_r2, r1_from_r2, r1_from_honest):
        c.close()


def test_a_put_with_a_bad_signature_is_refused_by_the_server(keys, serve):
    base = store(keys, "basestation")
    srv = serve(base)
    ch = channel(keys, store(keys, "robot1"), "basestation", srv.endpoint)
    good = make_row("robot1", "artifact", "a", 1, DataType.JSON, 200, 1.0, b"{}",
                    signer=keys[0]["robot1"].signer)
    assert ch.put([good]) == 1
    bad = reforged(good, key="b")
    with pytest.raises(P.RemoteError, match="signature is not by 'robot1'"):
        ch.put([bad])
    assert not base.has(bad.hash) and len(base) == 1
    ch.close()


def test_unsigned_rows_from_before_signatures_still_read_and_come_from_their_owner(keys, serve, tmp_path):
    # a store written by a node without a signing key (format 1) opens, reads and serves
    old = Database(tmp_path / "robot1.sqlite", "robot1", epoch=0)  # as a store made before epochs
    legacy = old.put("artifact", b'{"type": "drill"}', key="d1", priority=200)
    assert encode(legacy)[0] == 1
    old.close()
    r1 = store(keys, "robot1", tmp_path / "robot1.sqlite")
    assert r1.get(legacy.hash) == legacy
    newer = r1.put("artifact", b'{"type": "drill", "n": 2}', key="d1", priority=200)
    assert newer.version == 2 and newer.signature
    base, r2 = store(keys, "basestation"), store(keys, "robot2")
    s1 = serve(r1)
    base_from_r1 = channel(keys, base, "robot1", s1.endpoint)
    assert base_from_r1.sync().rows_new == 2  # from the owner itself, on its authenticated channel
    r2_from_r1 = channel(keys, r2, "robot1", s1.endpoint)
    assert r2_from_r1.sync().rows_new == 2
    # relayed by a third node, the unsigned row is refused and the signed one passes
    base2 = store(keys, "basestation")
    n, rejected = base2.insert([r2.get(legacy.hash), r2.get(newer.hash)], source="robot2")
    assert n == 1 and base2.has(newer.hash) and "relayed a row of 'robot1' unsigned" in rejected[0][1]
    # a node whose keyring has no signing keys trusts its channels as before
    plain = Database(None, "basestation")
    assert plain.insert([r2.get(legacy.hash)], source="robot2")[0] == 1
    for c in (base_from_r1, r2_from_r1):
        c.close()


def test_keys_carry_signing_keys_and_a_directory_from_before_gets_them_added(tmp_path):
    generate(list(NODES), tmp_path / "keys")
    k, ring = load(tmp_path / "keys" / "robot1", "robot1")
    assert k.signer is not None and all(ring.verifier.knows(n) for n in NODES)
    assert ring.verifier.keys["robot1"] == k.signer.public
    with pytest.raises(UserError, match="keys already exist"):
        generate(list(NODES), tmp_path / "keys")
    # a directory written before signing keys: the same CurveZMQ identities, signing keys added
    for n in NODES:
        (tmp_path / "keys" / n / f"{n}.sign_secret").unlink()
        for m in NODES:
            (tmp_path / "keys" / n / "public" / f"{m}.sign").unlink()
    k0, ring0 = load(tmp_path / "keys" / "robot1", "robot1")
    assert k0.signer is None and not ring0.verifier and k0.public == k.public
    with pytest.raises(UserError, match="name either all"):
        generate(["robot1", "robot3"], tmp_path / "keys")
    generate(list(NODES), tmp_path / "keys")
    k2, ring2 = load(tmp_path / "keys" / "robot1", "robot1")
    assert k2.public == k.public and k2.secret == k.secret and k2.signer.public != k.signer.public
    assert load(tmp_path / "keys" / "basestation", "basestation")[1].verifier.keys == ring2.verifier.keys
    (tmp_path / "keys" / "robot1" / "public" / "robot2.sign").write_text("not a key\n")
    with pytest.raises(UserError, match=r"robot2\.sign: unreadable key"):
        load(tmp_path / "keys" / "robot1", "robot1")


def test_seeded_keys_make_a_seeded_run_the_same_bytes(tmp_path):
    a = generate(["robot1"], tmp_path / "a", seed=7)["robot1"]
    b = generate(["robot1"], tmp_path / "b", seed=7)["robot1"]
    c = generate(["robot1"], tmp_path / "c")["robot1"]
    sa, sb, sc = ((d / "robot1.sign_secret").read_bytes() for d in (a, b, c))
    assert sa == sb != sc
