"""The team's distributed database: a DatabaseNode per robot and one for the basestation.

Each node gets its CurveZMQ key pair and the keyring of every node (:func:`minequad.db.keys.generate`
into ``out/keys``), its SQLite store in ``out/db``, and a real server bound to an ephemeral loopback
port, in the process that runs it (a robot's worker, or the mission's for the basestation). Channels
need their peer's endpoint, known only once the peer's server is bound, so the nodes are made first and
wired afterwards (:meth:`DatabaseNode.add_peer`). Every channel's link monitor is a
``LinkQualityMonitor`` fed by the simulator's ``link`` stream (the radio model between every pair of
robots and the basestation): a channel pulls only while its link is up, and each round moves at most
what the link's reported bandwidth carries since the last round (simulated time), in priority order.
Robots pull from each other as well as from the basestation, so a robot carries its teammates' rows
home (relaying) and the basestation's acks travel back out the same way.
"""

from __future__ import annotations

from pathlib import Path

from minequad.db.config import DatabaseConfig, NetworkConfig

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
        epoch=0,  # a simulated mission is each node's one incarnation: a seeded run writes the same bytes
    )


def peers_of(node: str, robots: list[str], cfg: NetworkConfig) -> list[str]:
    if node == BASESTATION:
        return list(robots)
    others = [r for r in robots if r != node] if cfg.robot_to_robot else []
    return [BASESTATION, *others]
