"""The report manager: what the paper's operator did with the detections, automated and overridable.

Every robot sends its clusters (artifact rows); the DARPA command post takes a limited number of
reports. The manager turns the clusters at the basestation into **candidates** (one per artifact it
believes in: the same type within ``merge_m``, from any robot, at their newest placement), ranks them
by calibrated confidence and submits through the command post:

- at once, a candidate whose confidence reaches ``submit_confidence``;
- below that, down to ``floor_confidence``, the best ones as the budget's pace allows: by time t no
  more than ``budget x (t / run + pace_slack)`` reports in all, so that early doubtful candidates
  cannot spend what later, better ones need;
- in the run's last ``endgame_fraction`` (or when the mission is over), the best of the rest down to
  the floor while reports are left: budget held back early is spent late.

It never spends two reports on what it believes is one artifact: a candidate within ``merge_m`` of
a report of its type that scored is that artifact, and one within the scoring radius of a report
that did not score would not score either (a re-placed candidate that has moved beyond it may try
again). The operator can force or forbid any candidate (``force`` / ``forbid``); every decision
and the command post's answer are kept in ``submissions``.

The baseline policy (``every_cluster``) submits each robot's clusters in the order they arrive,
without merging or ranking, under the same budget.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from minequad.basestation.config import ReportsConfig

log = logging.getLogger(__name__)


@dataclass(eq=False)
class Cluster:
    """One robot's cluster as the basestation sees it (an artifact row, placed)."""

    robot: str
    id: str
    type: str
    position: np.ndarray
    confidence: float
    stamp: float
    detections: int = 1
    thumbnail: bytes = b""


@dataclass(eq=False)
class Candidate:
    type: str
    position: np.ndarray
    confidence: float
    members: list[Cluster] = field(default_factory=list)

    @property
    def key(self) -> str:
        return min(m.id for m in self.members)

    @property
    def thumbnail(self) -> bytes:
        best = max(self.members, key=lambda m: (len(m.thumbnail) > 0, m.confidence))
        return best.thumbnail


@dataclass(eq=False)
class Submission:
    stamp: float
    type: str
    position: np.ndarray
    confidence: float
    members: list[str]
    scored: bool | None = None  # None: the command post refused it or did not answer
    status: str = ""  # "scored", "no point", or why the command post did not answer
    thumbnail: bytes = b""

    def summary(self) -> dict:
        return {"stamp": round(self.stamp, 2), "type": self.type,
                "position": [round(float(v), 2) for v in self.position],
                "confidence": round(self.confidence, 3), "members": self.members, "scored": self.scored,
                "status": self.status}


# ---------------------------------------------------------------- plain functions
def merge(clusters: list[Cluster], merge_m: float) -> list[Candidate]:
    """Candidates from clusters: most confident first, each cluster joins the nearest candidate of its
    type within ``merge_m`` (else starts one). A candidate's position is its members' confidence-weighted
    mean; its confidence is its best member's. (Not robots as independent witnesses, 1 - prod(1 - p):
    the robots run one detector on one scene, so a rock that fools one fools the others; on a test
    mission that rule sent three robots' shared false positives over the floor.)"""
    out: list[Candidate] = []
    by_type: dict[str, tuple[list[Candidate], list[np.ndarray]]] = {}  # candidates, their positions
    sums: dict[int, tuple[float, np.ndarray]] = {}  # id(candidate) -> (sum of weights, of weighted points)
    for c in sorted(clusters, key=lambda c: (-c.confidence, c.id)):
        cands, pos = by_type.setdefault(c.type, ([], []))
        j = -1
        if pos:
            d = np.linalg.norm(np.asarray(pos) - c.position, axis=1)
            j = int(np.argmin(d)) if float(d.min()) <= merge_m else -1
        if j < 0:
            best = Candidate(c.type, c.position.copy(), c.confidence)  # the most confident comes first
            cands.append(best)
            pos.append(best.position)
            out.append(best)
            j = len(cands) - 1
        best = cands[j]
        best.members.append(c)
        w = max(c.confidence, 1e-3)
        sw, swp = sums.get(id(best), (0.0, np.zeros(3)))
        sums[id(best)] = (sw + w, swp + w * c.position)
        best.position = pos[j] = sums[id(best)][1] / sums[id(best)][0]
    return out


def believed_reported(cand: Candidate, done: list[Submission], cfg: ReportsConfig) -> bool:
    """Whether a report already covers ``cand``: one of its type that scored with one of its clusters or
    within ``merge_m``, or one that did not score within the scoring radius (the same place would not
    score now either)."""
    ids = {m.id for m in cand.members}
    for s in done:
        if s.type != cand.type or s.scored is None:
            continue
        if s.scored and ids & set(s.members):  # it scored with these clusters, wherever they move now
            return True
        d = float(np.linalg.norm(s.position - cand.position))
        if (s.scored and d <= cfg.merge_m) or (not s.scored and d <= cfg.radius_m):
            return True
    return False


def choose(cands: list[Candidate], done: list[Submission], left: int, t: float, run_s: float,
           cfg: ReportsConfig, over: bool = False, forced: set[str] = frozenset(),
           forbidden: set[str] = frozenset(), budget: int | None = None) -> list[Candidate]:
    """The candidates to submit now, best first (at most ``left``): the forced ones, every one from
    ``submit_confidence``, and below it, down to ``floor_confidence``, as many as the budget's pace
    allows (``budget`` x the run's elapsed fraction + ``pace_slack`` used in all; all that is left in
    the endgame)."""
    if left <= 0:
        return []
    open_ = [c for c in cands if c.key not in forbidden and not believed_reported(c, done, cfg)
             and (c.key in forced or sum(m.detections for m in c.members) >= cfg.min_detections)]
    open_.sort(key=lambda c: (c.key not in forced, -c.confidence, c.key))
    strong = [c for c in open_ if c.key in forced or c.confidence >= cfg.submit_confidence]
    chosen = {id(c) for c in strong}  # by identity: candidates hold arrays
    weak = [c for c in open_ if id(c) not in chosen and c.confidence >= cfg.floor_confidence]
    budget = left if budget is None else budget
    endgame = over or t >= run_s * (1.0 - cfg.endgame_fraction)
    if endgame:
        room = left
    else:
        used = budget - left
        room = int(np.floor(budget * min(1.0, t / run_s + cfg.pace_slack))) - used - len(strong)
    return (strong + weak[:max(room, 0)])[:left]


# ---------------------------------------------------------------- the manager
Submit = Callable[[str, np.ndarray], tuple[bool | None, str]]
"""(type, map position) -> (scored, status): the command post's answer (scored None: no answer, try
again later); raises :class:`Closed` when the command post takes no more reports."""


class Closed(Exception):
    """The command post refuses reports: the budget is spent or the run is over."""


def command_post_submitter(client) -> Submit:
    """A :data:`Submit` over :class:`minequad.darpa.client.CommandPostClient`."""
    from minequad.darpa.client import CommandPostError
    from minequad.darpa.post import REFUSED_STATUS

    def submit(type_: str, xyz: np.ndarray) -> tuple[bool | None, str]:
        try:
            r = client.report(type_, xyz)
        except CommandPostError as e:
            if e.status == REFUSED_STATUS:
                raise Closed(e.detail) from None
            return None, str(e)
        return r.scored, "scored" if r.scored else "no point"

    return submit


class ReportManager:
    def __init__(self, submit: Submit, budget: int, run_s: float, cfg: ReportsConfig | None = None) -> None:
        self.submit, self.budget, self.run_s = submit, int(budget), float(run_s)
        self.cfg = cfg or ReportsConfig()
        self.submissions: list[Submission] = []
        self.candidates: list[Candidate] = []
        self.forced: set[str] = set()
        self.forbidden: set[str] = set()
        self._sent_ids: set[str] = set()  # every_cluster: the clusters already submitted
        self.exhausted = False  # the command post refused for budget or time
        # [] to keep every update's input (a benchmark replays them under other policies)
        self.history: list[tuple[list[Cluster], float, bool]] | None = None

    @property
    def left(self) -> int:
        return 0 if self.exhausted else self.budget - sum(s.scored is not None for s in self.submissions)

    @property
    def score(self) -> int:
        return sum(bool(s.scored) for s in self.submissions)

    def force(self, key: str) -> None:
        self.forced.add(key)
        self.forbidden.discard(key)

    def forbid(self, key: str) -> None:
        self.forbidden.add(key)
        self.forced.discard(key)

    def update(self, clusters: list[Cluster], t: float, over: bool = False) -> list[Submission]:
        """Merge, rank and submit what the policy picks at time ``t`` (``over``: the mission is over,
        nothing more will come). Returns this call's submissions."""
        cfg = self.cfg
        if self.history is not None:
            self.history.append((list(clusters), t, over))
        if cfg.policy == "every_cluster":
            fresh = sorted((c for c in clusters if c.id not in self._sent_ids), key=lambda c: (c.stamp, c.id))
            picks = [Candidate(c.type, c.position, c.confidence, [c]) for c in fresh][:max(self.left, 0)]
            self._sent_ids |= {p.members[0].id for p in picks}
        else:
            self.candidates = merge(clusters, cfg.merge_m)
            picks = choose(self.candidates, self.submissions, self.left, t, self.run_s, cfg, over,
                           self.forced, self.forbidden, self.budget)
        out = []
        for cand in picks:
            if self.left <= 0:
                break
            try:
                scored, status = self.submit(cand.type, cand.position)
            except Closed as e:
                log.info("command post closed: %s", e)
                self.exhausted = True
                break
            s = Submission(t, cand.type, cand.position.copy(), cand.confidence, [m.id for m in cand.members],
                           scored, status, cand.thumbnail)
            self.submissions.append(s)
            self.forced.discard(cand.key)
            out.append(s)
            log.info("report %d/%d at %.0f s: %s at (%.1f, %.1f, %.1f), confidence %.2f, %d clusters: %s",
                     len(self.submissions), self.budget, t, cand.type, *cand.position, cand.confidence,
                     len(cand.members), status)
        return out

    def summary(self) -> dict:
        return {"policy": self.cfg.policy, "budget": self.budget,
                "reports_submitted": sum(s.scored is not None for s in self.submissions),
                "score": self.score, "candidates": len(self.candidates),
                "submissions": [s.summary() for s in self.submissions]}
