"""The basestation's thin node: every ``refresh_s`` it rebuilds the operator view from its database,
acks the reports it now shows, and (with a recorder) logs the view to Rerun on simulated time."""

from __future__ import annotations

from typing import Any

from minequad.basestation.config import BasestationConfig
from minequad.basestation.view import Basestation, Snapshot
from minequad.db.store import Database
from minequad.runtime import Node


class BasestationNode(Node):
    name = "basestation"

    def __init__(
        self, db: Database, mine: Any = None, cfg: BasestationConfig | None = None, recorder: Any = None
    ) -> None:
        self.cfg = cfg or BasestationConfig()
        self.rate_hz = 1.0 / self.cfg.refresh_s
        self.base = Basestation(db, None if mine is None else mine.meta, self.cfg)
        self.recorder = recorder
        self.snapshot: Snapshot | None = None
        self.acks = 0
        if recorder is not None and mine is not None:
            recorder.mine(mine.meta, mine.graph())

    def refresh(self, now: float) -> Snapshot:
        snap = self.base.snapshot(now)
        self.acks += self.base.ack_shown(snap)
        if self.recorder is not None:
            self.recorder.snapshot(snap, self.base)
        self.snapshot = snap
        return snap

    def tick(self, now: float) -> None:
        self.refresh(now)
