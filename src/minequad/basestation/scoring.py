"""SubT scoring of a list of reports, by the command post's rule (:func:`minequad.darpa.rules.judge`,
as the SubT virtual testbed scores): a report scores when the nearest artifact of its type lies
under ``radius_m`` from it and has not scored yet; each ground-truth artifact scores once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from minequad.darpa import rules


@dataclass(frozen=True)
class Match:
    report: int  # index into the reports
    artifact: int | None  # index into the ground truth, None: no point
    distance_m: float  # to the nearest same-type artifact (inf if there is none)


def score(
    reports: list[tuple[str, np.ndarray]], truth: list[tuple[str, np.ndarray]],
    radius_m: float = rules.RADIUS_M
) -> list[Match]:
    """Reports in the order they were made (first come, first scored), each (type, position), against
    the ground truth (type, position)."""
    types = np.array([t for t, _ in truth], dtype=object)
    xyz = np.array([np.asarray(q, float) for _, q in truth], float).reshape(-1, 3)
    found = np.zeros(len(truth), bool)
    out = []
    for k, (typ, pos) in enumerate(reports):
        i, d, scores = rules.judge(np.asarray(pos, float), typ, types, xyz, found, radius_m)
        if scores:
            found[i] = True
        out.append(Match(k, i if scores else None, d))
    return out


def truth_from_mine(meta: dict) -> list[tuple[str, np.ndarray]]:
    return [(str(a["type"]), np.asarray(a["position"], float)) for a in meta.get("artifacts", [])]
