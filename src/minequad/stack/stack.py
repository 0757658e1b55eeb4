"""RobotStack: one robot's whole stack on any Backend, as one process (paper Sec. II-B).

The robot's nodes come from the composition root (:func:`minequad.stack.robot.build_robot`): on a
backend that can actuate (SimBackend) the whole mission (mapping, planner + controller, exploration),
on one that cannot (HardwareBackend: no Vision 60 mainboard driver) perception only, saying so in its
status rows and operator telemetry. Artifact detection runs when enabled and its checkpoint is there
(otherwise a note says which is missing); the operator link always runs. Rows go into the stack's own
SQLite store (the robot's table) and are forwarded by :class:`~minequad.stack.forward.Forwarder` to the
robot's database server. Everything runs on one Executor on the backend's clock (a WallClock on
hardware); :func:`minequad.stack.loop.run` runs it.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from minequad.db.keys import load
from minequad.db.store import Database
from minequad.runconfig import RunConfig
from minequad.runtime import Bus, Executor
from minequad.stack.robot import RobotNodes, build_robot

log = logging.getLogger(__name__)


class RobotStack:
    """One robot's nodes on ``backend`` plus its store and forwarder; :meth:`close` flushes and closes."""

    def __init__(self, backend: Any, cfg: RunConfig | None = None, db_path: Path | None = None,
                 keys_dir: Path | None = None) -> None:
        self.cfg = cfg = cfg or RunConfig()
        self.backend = be = backend
        self.bus, self.executor = Bus(), Executor(be)
        self.nodes: RobotNodes | None = None
        self.forwarder: Any = None
        self.db: Database | None = None
        self.closed = False
        name, st = cfg.stack.robot, cfg.database.store
        try:
            path = Path(db_path) if db_path is not None else Path(st.path.format(robot=name))
            keys = None  # the robot's keys: the forwarder's channel, and the signature on every row
            if st.server is not None:
                keys = load(Path(keys_dir) if keys_dir is not None else Path(st.keys_dir.format(robot=name)),
                            name)
            if name in be.robots():
                self.db = Database(path, name, st.basestation, st.synchronous,
                                   signer=keys[0].signer if keys else None,
                                   verifier=keys[1].verifier if keys else None, epoch=st.epoch)
            on = cfg.model_copy(update={"operator": cfg.operator.model_copy(update={"enabled": True})})
            self.nodes = build_robot(
                be, name, on, self.bus, self.executor, time_limit_s=cfg.stack.time_limit_s,
                turns=list(cfg.stack.turns), db=self.db, strict=False,
                go_at=None if cfg.stack.auto_go_s is None else be.clock.now() + cfg.stack.auto_go_s)
            if keys is not None:
                from minequad.stack.forward import Forwarder

                self.forwarder = Forwarder(self.db, st, *keys)
                self.executor.add(self.forwarder, start=self.nodes.t0 + self.forwarder.start_offset_s)
                self.nodes.reporters.append(self._forwarded)
                self.nodes.notes.append(f"database: {path} -> {st.server}")
            else:
                self.nodes.notes.append(f"database: {path} (local only: store.server not set)")
        except BaseException:
            self.close(close_backend=False)
            raise

    @property
    def robot(self) -> str:
        return self.cfg.stack.robot

    @property
    def operator(self) -> Any:
        return self.nodes.operator

    def go(self, now: float | None = None) -> bool:
        """The mission's go (what the operator's ``go`` does)."""
        now = self.backend.clock.now() if now is None else now
        return self.nodes.go(now, "stack")

    def _forwarded(self) -> dict:
        f = self.forwarder
        return {"forwarded": {"server": self.cfg.database.store.server, "up": f.up, "rows_sent": f.rows_sent,
                              "acked_seq": f.acked_seq, "rows_pulled": f.rows_pulled}}

    def summary(self) -> dict:
        """What runs and what it has written (telemetry, the CLI's last line)."""
        return self.nodes.summary() if self.nodes is not None else {}

    def flush(self) -> None:
        """What the writers hold goes into the store, and the store to the server."""
        if self.nodes is not None and self.db is not None and not self.closed:
            self.nodes.flush(self.backend.clock.now())
            if self.forwarder is not None:
                self.forwarder.push()

    def close(self, close_backend: bool = True) -> None:
        if self.closed:
            return
        try:
            self.flush()
        finally:
            if self.nodes is not None:
                self.nodes.close()
            if self.forwarder is not None and hasattr(self.forwarder, "close"):
                self.forwarder.close()
            if self.db is not None:
                self.db.close()
            self.closed = True
            if close_backend:
                self.backend.close()
