"""CurveZMQ key pairs: one per node, and the keyring mapping public keys to node ids.

``generate(nodes, out)`` writes, for every node, the directory it is deployed
with::

    out/<node>/<node>.key_secret     its own key pair (ZMQ certificate format)
    out/<node>/public/<peer>.key     the public key of every node, itself included

The public key is a node's identity: a server maps a client's key to its node
id (the ZAP User-Id) and refuses keys it does not know.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth

from minequad.errors import UserError


@dataclass(frozen=True)
class NodeKeys:
    node_id: str
    public: bytes  # z85
    secret: bytes  # z85

    @classmethod
    def generate(cls, node_id: str) -> NodeKeys:
        public, secret = zmq.curve_keypair()
        return cls(node_id, public, secret)


class Keyring:
    """Public keys of the nodes we trust: node id <-> z85 public key."""

    def __init__(self, keys: dict[str, bytes]) -> None:
        self.by_node = dict(keys)
        self.by_key = {v: k for k, v in keys.items()}
        if len(self.by_key) != len(self.by_node):
            raise UserError("keyring: two nodes share one public key")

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


def generate(nodes: list[str], out: Path) -> dict[str, Path]:
    """Create a key pair per node and each node's deployment directory."""
    out = Path(out)
    for n in nodes:
        _check_name(n)
    if len(set(nodes)) != len(nodes):
        raise UserError("keys: node ids must be distinct")
    staging = out / ".staging"
    staging.mkdir(parents=True, exist_ok=True)
    for n in nodes:
        if (out / n / f"{n}.key_secret").exists():
            raise UserError(f"{out / n}: keys already exist; refusing to overwrite a node's identity")
    made = {}
    for n in nodes:
        pub, sec = zmq.auth.create_certificates(str(staging), n)
        made[n] = (Path(pub), Path(sec))
    dirs = {}
    for n in nodes:
        d = out / n
        (d / "public").mkdir(parents=True, exist_ok=True)
        secret_path = d / f"{n}.key_secret"
        secret_path.write_bytes(made[n][1].read_bytes())
        os.chmod(secret_path, 0o600)
        for m in nodes:
            (d / "public" / f"{m}.key").write_bytes(made[m][0].read_bytes())
        dirs[n] = d
    for pub, sec in made.values():
        pub.unlink()
        sec.unlink()
    staging.rmdir()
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
    return NodeKeys(node_id, public, secret), Keyring(ring)
