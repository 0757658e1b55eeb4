"""Per-row Ed25519 signatures: a row relayed by a third node is trusted only if its table's owner signed it.

CurveZMQ proves who is on the other end of a channel, not who wrote the rows it carries: without
signatures an authenticated but malicious node could invent rows of a third node's table (fake
acks included). Each node therefore signs the rows it writes with its own Ed25519 key (32-byte seed,
provisioned by ``minequad db keys`` beside its CurveZMQ pair), and every node verifies a row's
signature against the owner's public key in its keyring before storing it. Ed25519 is deterministic
(RFC 8032): the same key and row give the same signature, so a row's bytes and hash stay one value.
"""

from __future__ import annotations

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

SIGNATURE_BYTES = 64
SEED_BYTES = 32


class Signer:
    """A node's signing key."""

    def __init__(self, seed: bytes) -> None:
        if len(seed) != SEED_BYTES:
            raise ValueError(f"an Ed25519 seed is {SEED_BYTES} bytes, got {len(seed)}")
        self._key = Ed25519PrivateKey.from_private_bytes(bytes(seed))
        self.public = self._key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw)

    def sign(self, body: bytes) -> bytes:
        return self._key.sign(body)


class Verifier:
    """Public signing keys of the nodes we trust: node id -> 32-byte Ed25519 key."""

    def __init__(self, keys: dict[str, bytes] | None = None) -> None:
        self.keys = dict(keys or {})
        self._parsed = {n: Ed25519PublicKey.from_public_bytes(k) for n, k in self.keys.items()}

    def __bool__(self) -> bool:
        return bool(self.keys)

    def knows(self, node: str) -> bool:
        return node in self._parsed

    def verify(self, node: str, signature: bytes, body: bytes) -> bool:
        key = self._parsed.get(node)
        if key is None:
            return False
        try:
            key.verify(signature, body)
        except InvalidSignature:
            return False
        return True
