"""The basestation's thin node: every ``refresh_s`` it rebuilds the operator view from its database,
acks the reports it now shows, lets the report manager (if any) submit to the command post, and (with
a recorder) logs the view to Rerun on simulated time."""

from __future__ import annotations

from typing import Any

import numpy as np

from minequad.artifacts.confidence import SignalCalibration
from minequad.basestation.config import BasestationConfig
from minequad.basestation.reports import Cluster, ReportManager
from minequad.basestation.view import Basestation, Snapshot
from minequad.db.store import Database
from minequad.runtime import Node


def clusters_of(snap: Snapshot, signal: SignalCalibration | None = None) -> list[Cluster]:
    """The placed artifact rows of a snapshot, as the report manager takes them; with a Bluetooth
    ``signal`` model, each phone heard too: a cell phone where its robot heard it strongest."""
    out = [Cluster(a.robot, a.report.id, a.report.type, a.position, float(a.report.confidence),
                   float(a.report.stamp), int(a.report.evidence.get("detections", 1)), a.report.thumbnail)
           for a in snap.artifacts if a.position is not None]
    if signal is not None:
        for name, v in snap.robots.items():
            for rep, _ in v.bluetooth:
                # a device heard counts as more than one detection: one strong reply is evidence enough
                out.append(Cluster(name, f"{name}/bt/{rep.mac}", "cell_phone",
                                   np.asarray(rep.pose.position, float),
                                   signal.probability(rep.rssi_dbm), float(rep.stamp), 2))
    return out


class BasestationNode(Node):
    name = "basestation"

    def __init__(
        self, db: Database, mine: Any = None, cfg: BasestationConfig | None = None, recorder: Any = None,
        reports: ReportManager | None = None,
    ) -> None:
        self.cfg = cfg or BasestationConfig()
        self.rate_hz = 1.0 / self.cfg.refresh_s
        self.base = Basestation(db, None if mine is None else mine.meta, self.cfg)
        self.recorder = recorder
        self.reports = reports
        cal = self.cfg.reports.calibration
        self.signal = SignalCalibration.load(cal) if reports is not None and cal is not None else None
        self.snapshot: Snapshot | None = None
        self.acks = 0
        if recorder is not None and mine is not None:
            recorder.mine(mine.meta, mine.graph())

    def refresh(self, now: float, over: bool = False) -> Snapshot:
        """``over``: the mission has ended (the report manager spends what it holds back)."""
        snap = self.base.snapshot(now)
        self.acks += self.base.ack_shown(snap)
        if self.reports is not None:
            self.reports.update(clusters_of(snap, self.signal), now, over)
        if self.recorder is not None:
            self.recorder.snapshot(snap, self.base, reports=self.reports)
        self.snapshot = snap
        return snap

    def tick(self, now: float) -> None:
        self.refresh(now)
