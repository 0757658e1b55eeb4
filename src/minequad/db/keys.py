"""Node keys: a CurveZMQ pair for the channels and an Ed25519 key for signing rows, and the keyring.

``generate(nodes, out)`` writes, for every node, the directory it is deployed
with::

    out/<node>/<node>.key_secret     its own CurveZMQ key pair (ZMQ certificate format)
    out/<node>/<node>.sign_secret    its Ed25519 signing seed (z85)
    out/<node>/public/<peer>.key     the CurveZMQ public key of every node, itself included
    out/<node>/public/<peer>.sign    the Ed25519 public key of every node (z85)

The CurveZMQ public key is a node's identity on a channel: a server maps a
client's key to its node id (the ZAP User-Id) and refuses keys it does not
know. The signing key proves who wrote a row wherever it travels
(:mod:`minequad.db.signing`). A directory from before signing keys (no
``.sign`` files) still loads; its node writes unsigned rows, and
``generate`` over it adds the signing keys and keeps the CurveZMQ pairs.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth
from zmq.utils import z85

from minequad.db.signing import SEED_BYTES, Signer, Verifier
from minequad.errors import UserError


@dataclass(frozen=True)
class NodeKeys:
    node_id: str
    public: bytes  # z85
    secret: bytes  # z85
    sign_seed: bytes | None = None  # Ed25519 seed, 32 bytes; None: this node writes unsigned rows

    @classmethod
    def generate(cls, node_id: str) -> NodeKeys:
        public, secret = zmq.curve_keypair()
        return cls(node_id, public, secret, os.urandom(SEED_BYTES))

    @property
    def signer(self) -> Signer | None:
        return None if self.sign_seed is None else Signer(self.sign_seed)


class Keyring:
    """Public keys of the nodes we trust: node id <-> z85 CurveZMQ key, and node id -> Ed25519 key."""

    def __init__(self, keys: dict[str, bytes], signing: dict[str, bytes] | None = None) -> None:
        self.by_node = dict(keys)
        self.by_key = {v: k for k, v in keys.items()}
        if len(self.by_key) != len(self.by_node):
            raise UserError("keyring: two nodes share one public key")
        self.verifier = Verifier(signing)

    def node_of(self, public_z85: bytes) -> str | None:
        return self.by_key.get(public_z85)

    def public(self, node_id: str) -> bytes:
        try:
            return self.by_node[node_id]
        except KeyError:
            raise UserError(f"keyring: no public key for node {node_id!r}") from None


def _check_name(node: str) -> None:
    if not node or not all(c.isalnum() or c in "-_" for c in node):
        raise UserError(f"node id {node!r}: use letters, digits, '-' and '_' only")


def generate(nodes: list[str], out: Path, seed: int | None = None) -> dict[str, Path]:
    """Create each node's keys and deployment directory.

    ``seed`` derives the signing keys from it instead of the OS's randomness, so that a seeded
    simulated mission writes the same row bytes (signatures, hence hashes) run after run. Never for
    keys that protect a real deployment: anyone who knows the seed can sign as any node.
    """
    out = Path(out)
    for n in nodes:
        _check_name(n)
    if len(set(nodes)) != len(nodes):
        raise UserError("keys: node ids must be distinct")
    for n in nodes:
        if (out / n / f"{n}.sign_secret").exists():
            raise UserError(f"{out / n}: keys already exist; refusing to overwrite a node's identity")
    existing = [n for n in nodes if (out / n / f"{n}.key_secret").exists()]
    if existing and len(existing) != len(nodes):
        raise UserError(f"{out}: {', '.join(existing)} already have CurveZMQ keys and "
                        f"{', '.join(n for n in nodes if n not in existing)} do not; name either all of a "
                        "directory's nodes (to add signing keys) or only new ones in a new directory")
    staging = out / ".staging"
    staging.mkdir(parents=True, exist_ok=True)
    certs = {}  # node -> (public certificate, secret certificate) bytes
    for n in nodes:
        if existing:  # a directory from before signing keys: keep each node's channel identity
            sec = (out / n / f"{n}.key_secret").read_bytes()
            pub = (out / n / "public" / f"{n}.key").read_bytes()
        else:
            pub_path, sec_path = (Path(p) for p in zmq.auth.create_certificates(str(staging), n))
            pub, sec = pub_path.read_bytes(), sec_path.read_bytes()
            pub_path.unlink()
            sec_path.unlink()
        certs[n] = (pub, sec)
    staging.rmdir()
    seeds = {n: os.urandom(SEED_BYTES) if seed is None else
             hashlib.blake2b(f"{seed}/{n}".encode(), digest_size=SEED_BYTES, person=b"minequad.sim").digest()
             for n in nodes}
    publics = {m: z85.encode(Signer(seeds[m]).public) + b"\n" for m in nodes}
    dirs = {}
    for n in nodes:
        d = out / n
        (d / "public").mkdir(parents=True, exist_ok=True)
        for name, content in ((f"{n}.key_secret", certs[n][1]), (f"{n}.sign_secret", z85.encode(seeds[n]))):
            path = d / name
            path.write_bytes(content)
            os.chmod(path, 0o600)
        for m in nodes:
            (d / "public" / f"{m}.key").write_bytes(certs[m][0])
            (d / "public" / f"{m}.sign").write_bytes(publics[m])
        dirs[n] = d
    return dirs


def load(keys_dir: Path, node_id: str) -> tuple[NodeKeys, Keyring]:
    """A node's own key pair and its keyring, from a directory written by :func:`generate`."""
    d = Path(keys_dir)
    secret_path = d / f"{node_id}.key_secret"
    if not secret_path.exists():
        raise UserError(f"{secret_path}: no key pair for node {node_id!r} (run `minequad db keys`)")
    try:
        public, secret = zmq.auth.load_certificate(str(secret_path))
    except (ValueError, OSError) as e:
        raise UserError(f"{secret_path}: unreadable key pair: {e}") from None
    if secret is None:
        raise UserError(f"{secret_path}: holds no secret key")
    ring = {}
    for p in sorted((d / "public").glob("*.key")):
        try:
            pub, _ = zmq.auth.load_certificate(str(p))
        except (ValueError, OSError) as e:
            raise UserError(f"{p}: unreadable public key: {e}") from None
        ring[p.stem] = pub
    if ring.get(node_id) not in (None, public):
        raise UserError(f"{d / 'public' / (node_id + '.key')}: does not match {secret_path}")
    ring[node_id] = public
    signing = {p.stem: _z85_file(p, 32) for p in sorted((d / "public").glob("*.sign"))}
    seed_path = d / f"{node_id}.sign_secret"
    seed = _z85_file(seed_path, SEED_BYTES) if seed_path.exists() else None
    if seed is not None:
        own = Signer(seed).public
        if signing.get(node_id) not in (None, own):
            raise UserError(f"{d / 'public' / (node_id + '.sign')}: does not match {seed_path}")
        signing[node_id] = own
    return NodeKeys(node_id, public, secret, seed), Keyring(ring, signing)


def _z85_file(path: Path, n: int) -> bytes:
    """A key of ``n`` bytes written as z85 text."""
    try:
        text = path.read_bytes().strip()
        key = z85.decode(text)
    except (ValueError, OSError, KeyError, IndexError) as e:
        raise UserError(f"{path}: unreadable key: {e}") from None
    if len(key) != n:
        raise UserError(f"{path}: expected a {n}-byte key, got {len(key)} bytes")
    return key
