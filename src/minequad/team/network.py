"""The team's distributed database: a DatabaseNode per robot and one for the basestation.

Each node gets its CurveZMQ key pair and the keyring of every node (:func:`minequad.db.keys.generate`
into ``out/keys``), its SQLite store in ``out/db``, and a real server bound to an ephemeral loopback
port. Channels need their peer's endpoint, known only once the peer's server is bound, so the nodes are
made first and wired afterwards (:meth:`DatabaseNode.add_peer`). Every channel's link monitor is a
``LinkQualityMonitor`` fed by the simulator's ``link`` stream (the radio model between every pair of
robots and the basestation): a channel pulls only while its link is up, and each round moves at most
what the link's reported bandwidth carries since the last round (simulated time), in priority order.
Robots pull from each other as well as from the basestation, so a robot carries its teammates' rows
home (relaying) and the basestation's acks travel back out the same way.
"""

from __future__ import annotations

from pathlib import Path

from minequad.db.config import DatabaseConfig, NetworkConfig
from minequad.db.keys import generate, load
from minequad.db.node import DatabaseNode
from minequad.errors import UserError
from minequad.messages import LinkQuality

BASESTATION = "basestation"


def node_config(node_id: str, out: Path, cfg: NetworkConfig) -> DatabaseConfig:
    return DatabaseConfig(
        node_id=node_id,
        basestation=BASESTATION,
        path=str(out / "db" / f"{node_id}.sqlite"),
        synchronous=cfg.synchronous,
        keys_dir=str(out / "keys" / node_id),
        sync_rate_hz=cfg.sync_rate_hz,
        channel=cfg.channel,
        link=cfg.link,
    )


def peers_of(node: str, robots: list[str], cfg: NetworkConfig) -> list[str]:
    if node == BASESTATION:
        return list(robots)
    others = [r for r in robots if r != node] if cfg.robot_to_robot else []
    return [BASESTATION, *others]


def make_network(robots: list[str], out: Path, cfg: NetworkConfig) -> dict[str, DatabaseNode]:
    """Keys, stores, servers (started) and link-monitored channels for ``robots`` + the basestation.

    A run directory holds one mission: one that holds an earlier run's keys or databases is refused
    (stored data is never overwritten, and a store would refuse rows clashing with another mission's).
    """
    out = Path(out)
    names = [*robots, BASESTATION]
    for sub in ("keys", "db"):
        if (out / sub).exists():
            raise UserError(f"--out: {out / sub} exists (an earlier run); choose a new run directory")
    generate(names, out / "keys")
    nodes: dict[str, DatabaseNode] = {}
    try:
        for n in names:
            dc = node_config(n, out, cfg)
            keys, ring = load(Path(dc.resolved_keys_dir()), n)
            nodes[n] = DatabaseNode(dc, keys, ring).start()
        for n, node in nodes.items():
            for p in peers_of(n, robots, cfg):
                node.add_peer(p, nodes[p].server.endpoint)
    except BaseException:
        close_network(nodes)
        raise
    return nodes


def route_links(backend, nodes: dict[str, DatabaseNode]) -> None:
    """Feed each robot's simulated radio reports to its node, and the robot-basestation ones to the
    basestation's node as well (seen from its side)."""
    base = nodes[BASESTATION]
    for r in backend.robots():
        if r not in nodes:
            continue

        def on_link(msg: LinkQuality, r: str = r) -> None:
            nodes[r].on_link(msg)
            if msg.peer == BASESTATION:
                base.on_link(LinkQuality(msg.stamp, r, msg.connected, msg.rssi_dbm, msg.bandwidth_bps))

        backend.subscribe(r, "link", on_link)


def close_network(nodes: dict[str, DatabaseNode]) -> None:
    for node in nodes.values():
        node.close()
