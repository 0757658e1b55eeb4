"""The SubT scoring rules the command post applies, as plain functions.

Types: our class names (``minequad.messages.ARTIFACT_CLASSES``) against the strings the DARPA
command post takes ("Survivor", "Cell Phone", ...). Scoring follows the SubT virtual testbed
(``GameLogicPlugin::ScoreArtifact``): a report is judged against the *nearest* artifact of its type;
it scores when that one is closer than 5 m (strictly, ``distToArtifact < 5``) and has not scored
before. That is stricter than ``minequad.basestation.scoring.score`` (``<=`` and the nearest
*unscored* artifact), which grades a whole run offline.
"""

from __future__ import annotations

import numpy as np

from minequad.messages import ARTIFACT_CLASSES

RADIUS_M = 5.0
RUN_DURATION_S = 3600.0  # a Tunnel Circuit run lasts 60 minutes
REPORTS_PER_ARTIFACT = 2  # the virtual circuit allowed 40 reports for 20 artifacts

# our class name -> DARPA type string (Tunnel Circuit artifacts; "background" has none)
DARPA_TYPES: dict[str, str] = {
    "survivor": "Survivor",
    "backpack": "Backpack",
    "cell_phone": "Cell Phone",
    "drill": "Drill",
    "fire_extinguisher": "Fire Extinguisher",
}
OUR_TYPES: dict[str, str] = {v: k for k, v in DARPA_TYPES.items()}
assert set(DARPA_TYPES) == set(ARTIFACT_CLASSES) - {"background"}


def to_darpa(name: str) -> str:
    """Our class name (or a DARPA type string, passed through) -> the DARPA type string."""
    if name in OUR_TYPES:
        return name
    if name not in DARPA_TYPES:
        raise ValueError(f"unknown artifact type {name!r}; expected one of: {', '.join(DARPA_TYPES)}")
    return DARPA_TYPES[name]


def from_darpa(darpa_type: str) -> str:
    """DARPA type string -> our class name."""
    if darpa_type not in OUR_TYPES:
        raise ValueError(f"unknown artifact type {darpa_type!r}; expected one of: {', '.join(OUR_TYPES)}")
    return OUR_TYPES[darpa_type]


def default_budget(n_artifacts: int) -> int:
    """Reports allowed for a run: two per artifact (the virtual circuit rule)."""
    return REPORTS_PER_ARTIFACT * n_artifacts


def nearest(xyz, typ: str, truth_types: np.ndarray, truth_xyz: np.ndarray) -> tuple[int | None, float]:
    """Index of and distance to the nearest artifact of type ``typ`` (None, inf when there is none).

    ``truth_types`` (N,) strings, ``truth_xyz`` (N, 3): the ground truth as arrays."""
    same = np.flatnonzero(np.asarray(truth_types) == typ)
    if same.size == 0:
        return None, float("inf")
    d = np.linalg.norm(np.asarray(truth_xyz, float)[same] - np.asarray(xyz, float), axis=1)
    k = int(np.argmin(d))
    return int(same[k]), float(d[k])


def judge(
    xyz, typ: str, truth_types: np.ndarray, truth_xyz: np.ndarray, found: np.ndarray,
    radius_m: float = RADIUS_M,
) -> tuple[int | None, float, bool]:
    """(nearest same-type artifact, its distance, whether the report scores it): it scores when the
    nearest lies within ``radius_m`` and is not yet ``found`` (N,) bool."""
    i, d = nearest(xyz, typ, truth_types, truth_xyz)
    return i, d, i is not None and d < radius_m and not bool(found[i])
