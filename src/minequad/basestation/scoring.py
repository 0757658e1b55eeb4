"""SubT scoring (as the SubT virtual testbed scores it): a report scores when an artifact of the same
type lies within ``radius_m`` of the reported position; each ground-truth artifact scores once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Match:
    report: int  # index into the reports
    artifact: int | None  # index into the ground truth, None: no point
    distance_m: float  # to the nearest same-type artifact (inf if there is none)


def score(
    reports: list[tuple[str, np.ndarray]], truth: list[tuple[str, np.ndarray]], radius_m: float = 5.0
) -> list[Match]:
    """Reports in the order they were made (first come, first scored), each (type, position), against
    the ground truth (type, position). A report takes the nearest same-type artifact within the radius
    not yet scored by an earlier report."""
    scored: set[int] = set()
    out = []
    for k, (typ, pos) in enumerate(reports):
        p = np.asarray(pos, float)
        best, best_d, nearest = None, np.inf, np.inf
        for i, (t, q) in enumerate(truth):
            if t != typ:
                continue
            d = float(np.linalg.norm(np.asarray(q, float) - p))
            nearest = min(nearest, d)
            if i not in scored and d <= radius_m and d < best_d:
                best, best_d = i, d
        if best is not None:
            scored.add(best)
        out.append(Match(k, best, best_d if best is not None else nearest))
    return out


def truth_from_mine(meta: dict) -> list[tuple[str, np.ndarray]]:
    return [(str(a["type"]), np.asarray(a["position"], float)) for a in meta.get("artifacts", [])]
