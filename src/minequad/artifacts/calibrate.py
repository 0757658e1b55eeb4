"""Fitting the report confidence (:mod:`minequad.artifacts.confidence`) on validation mines.

Each validation mine of the corpus is generated again from its recorded settings and a team mission
runs in it with detection on and no calibration (reports carry the paper's ratio; their evidence does
not depend on it), on the mapper's poses: the clusters the basestation holds at the end are what the
report manager will rank. Each is labelled after the run with the ground truth (an artifact of its
type under 5 m from where the basestation placed it) and a logistic model is fitted per detector
variant: ``rgb_ir`` with the thermal camera on, ``rgb`` with it off. Test mines never enter here.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from minequad.artifacts.confidence import Calibration, brier, features, fit, reliability
from minequad.darpa import rules

log = logging.getLogger(__name__)


def label(type_: str, position: np.ndarray, truth: list[tuple[str, np.ndarray]]) -> tuple[bool, float]:
    """Whether a report of this cluster alone would score (the nearest artifact of its type under the
    radius), and its distance."""
    types = np.array([t for t, _ in truth], dtype=object)
    xyz = np.array([p for _, p in truth], float).reshape(-1, 3)
    i, d, scores = rules.judge(position, type_, types, xyz, np.zeros(len(truth), bool))
    return bool(scores), float(d)


def mission_clusters(mine_dir: Path, out: Path, duration_s: float, overrides: list[str],
                     robots: int = 1) -> list[dict]:
    """Run a team mission in ``mine_dir`` and return its basestation's clusters, labelled."""
    from minequad.basestation.scoring import truth_from_mine
    from minequad.runconfig import load_run_config
    from minequad.team import mission as tm

    cfg = load_run_config("team", None, ["artifacts.enabled=true", "artifacts.calibration=null", *overrides])
    team = tm.build(Path(mine_dir), cfg, out, robots, workers=0, run_s=duration_s)
    try:
        tm.run(team, duration_s)
        snap = team.base.snapshot
        truth = truth_from_mine(team.mine.meta)
    finally:
        team.close()
    rows = []
    for a in snap.artifacts:
        if a.position is None:
            continue
        ok, d = label(a.report.type, a.position, truth)
        rows.append({"mine": Path(mine_dir).name, "robot": a.robot, "id": a.report.id, "type": a.report.type,
                     "evidence": a.report.evidence, "ratio": a.report.confidence, "scores": ok,
                     "error_m": None if not np.isfinite(d) else round(d, 2)})
    return rows


def bluetooth_rows(db_path: Path, mine_meta: dict) -> list[dict]:
    """The phones a finished run's basestation heard (its database at ``db_path``): strongest RSSI and
    whether the robot was then within the scoring radius of that phone."""
    from minequad.basestation.scoring import truth_from_mine
    from minequad.db.config import DatabaseConfig
    from minequad.db.store import Database
    from minequad.db.translators import Translators

    truth = truth_from_mine(mine_meta)
    db = Database(db_path, "basestation")
    try:
        tr = Translators(DatabaseConfig().features)
        out = []
        for t in db.tables():
            for row in db.list(table=t, feature="bluetooth", latest_only=True):
                rep = tr.read(row)
                ok, d = label("cell_phone", np.asarray(rep.pose.position, float), truth)
                out.append({"robot": t, "mac": rep.mac, "rssi_dbm": rep.rssi_dbm, "scores": ok,
                            "error_m": None if not np.isfinite(d) else round(d, 2)})
        return out
    finally:
        db.close()


def fit_variant(rows: list[dict], l2: float = 1.0) -> tuple[Calibration, dict]:
    """The calibration of one variant's clusters, and its in-sample reliability and Brier score
    (against the paper's ratio as a probability)."""
    X = np.stack([features(r["evidence"], r["type"]) for r in rows])
    y = np.array([r["scores"] for r in rows], float)
    cal = fit(X, y, l2)
    p = np.array([cal.probability(r["evidence"], r["type"]) for r in rows])
    ratio = np.array([r["ratio"] for r in rows])
    figures = {"clusters": len(rows), "scoring": int(y.sum()), "brier": round(brier(p, y), 4),
               "brier_ratio": round(brier(ratio, y), 4), "reliability": reliability(p, y)}
    cal.meta.update(figures)
    return cal, figures


def save_rows(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
