"""``minequad db``: serve a node, put/get/list/ack rows, pull from a peer, make keys."""

from __future__ import annotations

import json
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from minequad.config import load_config
from minequad.db.channel import Channel, LinkDown
from minequad.db.config import DatabaseConfig
from minequad.db.keys import generate, load
from minequad.db.protocol import RemoteError
from minequad.db.row import ACK_FEATURE, DataType, RowError, make_row
from minequad.db.store import Database, Rejected
from minequad.errors import UserError

app = typer.Typer(no_args_is_help=True, add_completion=False)
console = Console()

Config = Annotated[Path | None, typer.Option("--config", "-c", help="configs/database.yaml or a copy of it.")]
Sets = Annotated[list[str] | None, typer.Option("--set", help="Override a setting, e.g. node_id=robot1.")]


def _cfg(config: Path | None, overrides: list[str]) -> DatabaseConfig:
    return load_config(DatabaseConfig, config, overrides or [])


def _checked(endpoint: str, what: str = "--endpoint") -> str:
    if not re.fullmatch(r"tcp://(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9.\-]+):\d{1,5}", endpoint):
        raise UserError(f"{what} {endpoint!r}: expected tcp://HOST:PORT, e.g. tcp://10.0.0.11:5600")
    return endpoint


def _endpoint(cfg: DatabaseConfig, peer: str, endpoint: str | None) -> str:
    if endpoint:
        return _checked(endpoint)
    for p in cfg.peers:
        if p.id == peer:
            return p.endpoint
    raise UserError(f"peer {peer!r}: not in the config's peers; pass --endpoint")


@app.command()
def keys(nodes: Annotated[str, typer.Option(help="Comma-separated node ids, e.g. basestation,robot1.")],
         out: Annotated[Path, typer.Option(help="Writes OUT/<node>/.")] = Path("out/keys")) -> None:
    """Generate each node's CurveZMQ key pair and Ed25519 signing key, and its directory of public keys
    (over a directory from before signing keys: add the signing keys, keep the CurveZMQ pairs)."""
    names = [n.strip() for n in nodes.split(",") if n.strip()]
    if not names:
        raise UserError("--nodes: give at least one node id")
    for n, d in generate(names, out).items():
        console.print(f"{n}: {d}  (copy this directory to {n}; set keys_dir to it)")


@app.command()
def serve(config: Config = None, set_: Sets = None) -> None:
    """Run a database node: the server plus a sync channel to every configured peer."""
    import zmq

    from minequad.db.node import DatabaseNode

    cfg = _cfg(config, set_)
    path = Path(cfg.resolved_path())
    fresh = not path.exists()
    try:
        node = DatabaseNode(cfg).start()
    except zmq.ZMQError as e:
        if fresh:  # the store this run just made, empty: leave nothing behind
            for p in (path, path.with_name(path.name + "-wal"), path.with_name(path.name + "-shm")):
                p.unlink(missing_ok=True)
        raise UserError(f"server.bind {cfg.server.bind!r}: cannot serve there: {e}") from None
    print(f"serving {cfg.node_id} on {node.server.endpoint}", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        period = 1.0 / cfg.sync_rate_hz
        while not stop.wait(period):
            node.tick(time.monotonic())
    except KeyboardInterrupt:
        pass
    finally:
        node.close()


def _read_data(data: str | None, file: Path | None) -> bytes:
    if (data is None) == (file is None):
        raise UserError("put: give exactly one of --data TEXT or --file PATH")
    if file is not None:
        try:
            return file.read_bytes()
        except OSError as e:
            raise UserError(f"{file}: cannot read: {e.strerror}") from None
    return data.encode()


@app.command()
def put(feature: Annotated[str, typer.Option(help="Feature name.")],
        key: Annotated[str, typer.Option(help="Identity in the feature (a new version).")] = "",
        data: Annotated[str | None, typer.Option(help="Data as text.")] = None,
        file: Annotated[Path | None, typer.Option(help="Data from a file.")] = None,
        priority: Annotated[int | None, typer.Option(help="0..255, higher syncs first.")] = None,
        dtype: Annotated[int, typer.Option(help="Data type code 0..255.")] = int(DataType.BINARY),
        endpoint: Annotated[str | None, typer.Option(help="Put via the server here.")] = None,
        server_node: Annotated[str | None, typer.Option(help="Its node id (default: ours).")] = None,
        config: Config = None, set_: Sets = None) -> None:
    """Write one row into this node's own table (locally, or through a running server)."""
    cfg = _cfg(config, set_)
    payload = _read_data(data, file)
    if priority is None:
        priority = cfg.features[feature].priority if feature in cfg.features else 100
    if not 0 <= priority <= 255 or not 0 <= dtype <= 255:
        raise UserError("--priority and --dtype must be 0..255")
    if dtype == DataType.JSON:
        try:
            json.loads(payload)
        except ValueError as e:
            raise UserError(f"--dtype {dtype} (JSON): the data is not JSON: {e}") from None
    try:  # every rule a row obeys, before any file is touched
        make_row(cfg.node_id, feature, key, 1, dtype, priority, 0.0, payload)
    except RowError as e:
        raise UserError(f"put: {e} (--feature {feature[:40]!r}, --key of {len(key)} characters)") from None
    if endpoint is not None:
        _checked(endpoint)
    if endpoint is None:
        db = _store(cfg)
        try:
            row = db.put(feature, payload, key=key, dtype=dtype, priority=priority)
        except Rejected as e:
            raise UserError(f"put: {e}") from None
        finally:
            db.close()
    else:
        k, ring = load(Path(cfg.resolved_keys_dir()), cfg.node_id)
        target = server_node or cfg.node_id
        ch = Channel(Database(None, cfg.node_id, cfg.basestation), target, endpoint, k, ring.public(target),
                     cfg.channel)
        try:
            epoch, version = ch.next_version(cfg.node_id, feature, key)
            row = make_row(cfg.node_id, feature, key, version, dtype, priority, time.time(), payload,
                           signer=k.signer, epoch=epoch)
            ch.put([row])
        except (LinkDown, RemoteError) as e:
            raise UserError(f"put via {endpoint}: {e}") from None
        finally:
            ch.close()
    console.print(f"{row.hex}  {row.table}/{row.feature}/{row.key} v{row.version}  {len(row.data)} bytes")


@app.command()
def ack(hash_: Annotated[str, typer.Argument(metavar="HASH", help="12 hex digits of the row to ack.")],
        endpoint: Annotated[str | None, typer.Option(help="Ack via the running server here.")] = None,
        config: Config = None, set_: Sets = None) -> None:
    """Basestation only: mark a row as received by the operator (an ack row of the base's table)."""
    cfg = _cfg(config, set_)
    h = _hash(hash_)
    if cfg.node_id != cfg.basestation:
        raise UserError(f"ack: only the basestation ({cfg.basestation!r}) may ack; this is {cfg.node_id!r}")
    if endpoint is None:
        db = _open(cfg, read_only=False)
        try:
            row = db.ack(h)
        except Rejected as e:
            raise UserError(f"ack: {e}") from None
        finally:
            db.close()
    else:
        k, ring = load(Path(cfg.resolved_keys_dir()), cfg.node_id)
        ch = Channel(Database(None, cfg.node_id, cfg.basestation), cfg.node_id, _checked(endpoint), k,
                     ring.public(cfg.node_id), cfg.channel)
        try:
            epoch, version = ch.next_version(cfg.node_id, ACK_FEATURE, h.hex())
            row = make_row(cfg.node_id, ACK_FEATURE, h.hex(), version, DataType.ACK, 255, time.time(), h,
                           ack=True, signer=k.signer, epoch=epoch)
            if ch.head(cfg.node_id, ACK_FEATURE, h.hex()) == 0:
                ch.put([row])
        except (LinkDown, RemoteError) as e:
            raise UserError(f"ack via {endpoint}: {e}") from None
        finally:
            ch.close()
    console.print(f"acked {h.hex()} ({row.hex})")


def _hash(text: str) -> bytes:
    try:
        h = bytes.fromhex(text)
    except ValueError:
        h = b""
    if len(h) != 6:
        raise UserError(f"HASH {text!r}: expected 12 hex digits")
    return h


def _open(cfg: DatabaseConfig, read_only: bool = True) -> Database:
    if not Path(cfg.resolved_path()).exists():
        raise UserError(f"{cfg.resolved_path()}: no database (node {cfg.node_id!r} never ran here)")
    if read_only:
        return Database(cfg.resolved_path(), cfg.node_id, cfg.basestation, cfg.synchronous, read_only=True)
    return _store(cfg)


def _store(cfg: DatabaseConfig) -> Database:
    """The node's store to write; it signs with the node's key when the node has its keys here."""
    keys_dir = Path(cfg.resolved_keys_dir())
    if not (keys_dir / f"{cfg.node_id}.key_secret").exists():
        return Database(cfg.resolved_path(), cfg.node_id, cfg.basestation, cfg.synchronous, epoch=cfg.epoch)
    k, ring = load(keys_dir, cfg.node_id)
    return Database(cfg.resolved_path(), cfg.node_id, cfg.basestation, cfg.synchronous, signer=k.signer,
                    verifier=ring.verifier, epoch=cfg.epoch)


@app.command()
def get(hash_: Annotated[str, typer.Argument(metavar="HASH", help="12 hex digits.")],
        out: Annotated[Path | None, typer.Option(help="Write the data to this file.")] = None,
        config: Config = None, set_: Sets = None) -> None:
    """Show one row by its hash."""
    h = _hash(hash_)
    db = _open(_cfg(config, set_))
    try:
        row = db.get(h)
        if row is None:
            raise UserError(f"HASH {hash_}: no such row")
        meta = {"hash": row.hex, "table": row.table, "feature": row.feature, "key": row.key,
                "version": row.version, "epoch": row.epoch, "signed": bool(row.signature),
                "dtype": row.dtype, "priority": row.priority, "stamp": row.stamp,
                "ack": row.ack, "acked": db.is_acked(row.hash), "bytes": len(row.data)}
        if out is not None:
            out.write_bytes(row.data)
        elif row.dtype == DataType.JSON:
            meta["data"] = json.loads(row.data)
        console.print_json(json.dumps(meta))
    finally:
        db.close()


@app.command(name="list")
def list_(table: Annotated[str | None, typer.Option()] = None,
          feature: Annotated[str | None, typer.Option()] = None,
          latest: Annotated[bool, typer.Option(help="Only the newest version of each identity.")] = False,
          config: Config = None, set_: Sets = None) -> None:
    """List rows in sync order (priority, then age)."""
    db = _open(_cfg(config, set_))
    try:
        t = Table("hash", "table", "feature", "key", "v", "prio", "stamp", "acked", "bytes")
        t.columns[0].no_wrap = True
        for r in db.list(table, feature, latest):
            t.add_row(r.hex, r.table, r.feature, r.key, str(r.version), str(r.priority), f"{r.stamp:.3f}",
                      "yes" if db.is_acked(r.hash) else "", str(len(r.data)))
        console.print(t)
    finally:
        db.close()


@app.command()
def sync(peer: Annotated[str, typer.Option(help="Node id to pull from.")],
         endpoint: Annotated[str | None, typer.Option(help="Default: from peers.")] = None,
         config: Config = None, set_: Sets = None) -> None:
    """Pull everything new from one peer into this node's database file, once."""
    cfg = _cfg(config, set_)
    k, ring = load(Path(cfg.resolved_keys_dir()), cfg.node_id)
    at = _endpoint(cfg, peer, endpoint)
    probe = Channel(Database(None, cfg.node_id, cfg.basestation), peer, at, k, ring.public(peer), cfg.channel)
    try:  # before the store is opened (or created): a peer that is down, or refuses our key
        probe.ping()
    except (LinkDown, RemoteError) as e:
        raise UserError(f"{peer} at {at}: no answer ({e}); is it running, and does it hold our public key "
                        f"({cfg.node_id})?") from None
    finally:
        probe.close()
    db = Database(cfg.resolved_path(), cfg.node_id, cfg.basestation, cfg.synchronous, signer=k.signer,
                  verifier=ring.verifier, epoch=cfg.epoch)
    ch = Channel(db, peer, at, k, ring.public(peer), cfg.channel)
    try:
        st = ch.sync()
    finally:
        ch.close()
        db.close()
    console.print(f"{peer}: {st.rows_new} new rows, {st.rows_rejected} rejected, {st.requests} requests, "
                  f"{st.bytes_recv} bytes received in {st.seconds:.2f} s")
    if not st.completed:
        console.print(f"[yellow]{peer}: link lost; run again to resume[/]")
        sys.exit(1)


def main() -> None:
    """``python -m minequad.db.cli``: this group alone, without importing every subsystem's CLI."""
    try:
        app(standalone_mode=False)
    except UserError as e:
        Console(stderr=True).print(f"[bold red]error:[/] {e}", highlight=False)
        sys.exit(2)


if __name__ == "__main__":
    main()
