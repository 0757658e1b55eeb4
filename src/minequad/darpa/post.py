"""The command post's game, without HTTP: run clock, report budget, score and the report log.

One lock serialises every report, so concurrent requests can never spend more than the budget or
score one artifact twice. The client learns only whether a report scored: the error to the nearest
artifact goes to the log (for the after-action review), never into the response, as on the real
command post.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from minequad.darpa import rules


class Refused(Exception):
    """A report the command post does not accept; ``status`` is the HTTP status to answer with,
    ``report_status`` the SubT status string ("report limit exceeded", "time limit exceeded")."""

    def __init__(self, status: int, report_status: str, detail: str) -> None:
        super().__init__(detail)
        self.status, self.report_status, self.detail = status, report_status, detail


REFUSED_STATUS = 409  # the request is valid but conflicts with the run's state (budget spent, run over)


def _since_start() -> Callable[[], float]:
    t0 = time.monotonic()
    return lambda: time.monotonic() - t0


class CommandPost:
    def __init__(
        self,
        truth: Sequence[tuple[str, Sequence[float]]],
        budget: int | None = None,
        duration_s: float | None = rules.RUN_DURATION_S,
        radius_m: float = rules.RADIUS_M,
        clock: Callable[[], float] | None = None,
        log_path: str | Path | None = None,
        team: str = "minequad",
        run: str = "1",
    ) -> None:
        """``truth``: [(our type name, xyz)]; ``budget`` None: two reports per artifact;
        ``duration_s`` None: no time limit; ``clock``: run seconds (default: wall time since now)."""
        for typ, _ in truth:
            rules.to_darpa(typ)  # a ground truth with a type DARPA does not know is a bug upstream
        self.truth_types = np.array([t for t, _ in truth], dtype=object)
        self.truth_xyz = np.array([np.asarray(p, float) for _, p in truth], float).reshape(-1, 3)
        self.found = np.zeros(len(truth), bool)
        self.budget = rules.default_budget(len(truth)) if budget is None else int(budget)
        self.duration_s, self.radius_m = duration_s, radius_m
        self.clock = clock or _since_start()
        self.log_path = Path(log_path) if log_path is not None else None
        self.team, self.run = team, run
        self.log: list[dict] = []
        self.score = 0
        self._lock = threading.Lock()

    @property
    def reports(self) -> int:
        return len(self.log)

    def status(self) -> dict:
        with self._lock:
            return {
                "score": self.score,
                "remaining_reports": self.budget - len(self.log),
                "current_team": self.team,
                "run_clock": round(self.clock(), 3),
            }

    def submit(self, x: float, y: float, z: float, type: str) -> dict:
        """Judge one report (``type`` a DARPA type string); the response the client gets.

        Raises ``Refused`` once the budget is spent or the run is over, ValueError on a bad type."""
        ours = rules.from_darpa(type)
        xyz = np.array([x, y, z], float)
        if not np.isfinite(xyz).all():
            raise ValueError(f"position {xyz.tolist()} is not finite")
        with self._lock:
            t = self.clock()
            if self.duration_s is not None and t >= self.duration_s:
                raise Refused(REFUSED_STATUS, "time limit exceeded",
                              f"the run is over ({t:.1f} s of {self.duration_s:.0f} s)")
            if len(self.log) >= self.budget:
                raise Refused(REFUSED_STATUS, "report limit exceeded",
                              f"all {self.budget} reports are spent")
            i, err, scores = rules.judge(xyz, ours, self.truth_types, self.truth_xyz, self.found,
                                         self.radius_m)
            if scores:
                self.found[i] = True
                self.score += 1
            entry = {
                "id": len(self.log) + 1,
                "time": round(t, 3),
                "submitted_datetime": datetime.now(UTC).isoformat(),
                "type": type,
                "xyz": xyz.tolist(),
                "scored": scores,
                "error_m": err if math.isfinite(err) else None,  # None: no artifact of this type
                "artifact": i,  # the nearest artifact of the type, the one error_m is to
            }
            self.log.append(entry)
            if self.log_path is not None:
                with self.log_path.open("a") as f:
                    f.write(json.dumps(entry) + "\n")
            return {
                "id": entry["id"],
                "x": float(x), "y": float(y), "z": float(z), "type": type,
                "submitted_datetime": entry["submitted_datetime"],
                "run_clock": entry["time"],
                "team": self.team,
                "run": self.run,
                "report_status": "scored",  # the SubT status of a judged report, points or not
                "score_change": int(scores),
                "remaining_reports": self.budget - len(self.log),
            }
