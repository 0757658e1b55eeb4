"""Exploration behaviour (paper Sec. IV-B): which tunnel to follow.

Follow the tracked tunnel closest to the current heading; keep it while it is tracked. When the
terrain planner reports the cost of going on too high, that frontier is marked untraversable and the
next closest is taken; with none left, return to base. A mission specification is a queue of turns
("L,R,R"): when a new frontier appears on the side of the next turn it becomes the current tunnel and
the turn is popped; with the queue empty the robot keeps to its current tunnel.

A turn is popped only at a real junction: the tunnel on the queued side (relative to the way in) and
another one more than ``junction_sep`` away from it must both be frontiers that have persisted for
``junction_persist_s`` (a bend with a short-lived spurious side region is not a junction); at a fork
(no branch past ``turn_min``) the outer branch, at least ``fork_min`` to that side, counts. When the
planner then reports the branch taken untraversable near where the turn was taken, the turn goes
back to the front of the queue for the next junction instead of being lost.

Beyond the paper: tunnels in ``avoid`` (walked already, by the robot or a teammate, or claimed by
one) are taken only when nothing else is left here; the tunnel followed is left for a fresh one at a
junction. With no traversable frontier left the decision says ``exhausted``: the exploration node then
walks to a remembered frontier (:mod:`minequad.exploration.frontiers`) or returns to base.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from math import radians

import numpy as np

from minequad.errors import UserError
from minequad.exploration.config import BehaviourConfig
from minequad.exploration.ekf import Track
from minequad.geometry import wrap_angle

TURNS = {"L": 1.0, "R": -1.0}


def parse_turns(text: str | None) -> list[str]:
    """ "L,R,R" (or "left,right") -> ["L", "R", "R"]; a bad item is a UserError naming it."""
    if text is None or not text.strip():
        return []
    out = []
    for i, item in enumerate(text.split(",")):
        t = item.strip().upper()
        t = {"LEFT": "L", "RIGHT": "R"}.get(t, t)
        if t not in TURNS:
            raise UserError(f"--turns: item {i + 1} {item.strip()!r} is not L or R (e.g. --turns L,R,R)")
        out.append(t)
    return out


@dataclass
class Junction:
    """A decision point met: two or more frontiers at once."""

    stamp: float
    xy: np.ndarray  # odometry frame
    heading: float  # reference heading when met (odometry frame)
    branches: list[float]  # frontier bearings relative to the heading [rad]
    chosen: float | None = None  # relative bearing of the tunnel followed
    action: str = ""  # "L", "R" (a queued turn popped) or "S" (kept the current tunnel)


@dataclass
class Decision:
    bearing: float | None  # desired direction (odometry frame), None = no opinion yet
    exhausted: bool = False  # no traversable frontier left here
    reason: str = ""


@dataclass
class Explorer:
    """Holds the current tunnel, the turn queue and the frontiers marked untraversable. ``params``
    speaks degrees (a tunnel is on a side when its relative bearing is in [turn_min, turn_max] to
    the left, or the negative); the bearings here are radians."""

    turns: list[str] = field(default_factory=list)
    params: BehaviourConfig = field(default_factory=BehaviourConfig)

    def __post_init__(self) -> None:
        self.queue: deque[str] = deque(self.turns)
        self.taken: list[str] = []
        self.current: int | None = None
        self.bearing: float | None = None  # last desired direction
        self.blocked_ids: set[int] = set()
        self.blocked: list[tuple[float, np.ndarray]] = []  # (bearing, where marked)
        self.junctions: list[Junction] = []
        self._bad = 0
        self.origin: np.ndarray | None = None
        self._turned: np.ndarray | None = None  # where the last queued turn was taken
        self.events: list[tuple[float, str]] = []
        self._since: dict[int, float] = {}  # track id -> since when it has been a candidate, unbroken
        self._pick: tuple[int, float, str, np.ndarray] | None = None  # turn taken: id, bearing, turn, where
        self._prefer: float | None = None  # the next tunnel picked is the one nearest this (resume)

    def set_turns(self, turns: list[str]) -> None:
        """A new mission specification (before the first step: the operator may change it in START)."""
        self.turns = list(turns)
        self.queue = deque(self.turns)

    def _persists(self, tr: Track, now: float) -> bool:
        return tr.frontier and now - self._since.get(tr.id, now) >= self.params.junction_persist_s

    def _at_junction(self, tr: Track, cands: list[Track], now: float) -> bool:
        """``tr`` (on the queued side) is one branch of a junction: another persisting tunnel, well apart."""
        return self._persists(tr, now) and any(
            o.id != tr.id
            and self._persists(o, now)
            and abs(float(wrap_angle(o.bearing - tr.bearing))) > radians(self.params.junction_sep_deg)
            for o in cands
        )

    def is_blocked(self, tr: Track, xy: np.ndarray) -> bool:
        if tr.id in self.blocked_ids:
            return True
        p = self.params
        return any(
            abs(wrap_angle(tr.bearing - b)) < radians(p.untraversable_gate_deg)
            and np.hypot(*(xy - at)) < p.untraversable_radius_m
            for b, at in self.blocked
        )

    def resume(self, bearing: float) -> None:
        """Local exploration again, heading ``bearing`` (odometry frame): the robot has walked to a
        remembered frontier; the tunnel nearest that way becomes the current one."""
        self.current, self.bearing, self._bad, self._pick = None, float(bearing), 0, None
        self._prefer = float(bearing)

    def planner_status(self, ok: bool) -> None:
        """Feed each planner status for the current direction; counts the failures in a row."""
        self._bad = 0 if ok else self._bad + 1

    def _side(self, rel: float, turn: str) -> bool:
        p = self.params
        return radians(p.turn_min_deg) <= TURNS[turn] * rel <= radians(p.turn_max_deg)

    def _queued_side(self, tr: Track, ref: float, turn: str, cands: list[Track], now: float) -> bool:
        """``tr`` is the branch to take for ``turn``: on that side, or (a fork) the outer of two branches."""
        s, rel = TURNS[turn], float(wrap_angle(tr.bearing - ref))
        if self._side(rel, turn):
            return True
        return radians(self.params.fork_min_deg) <= s * rel <= radians(self.params.turn_max_deg) and any(
            o.id != tr.id
            and self._persists(o, now)
            and s * float(wrap_angle(tr.bearing - o.bearing)) > radians(self.params.junction_sep_deg)
            for o in cands
        )

    def step(
        self,
        now: float,
        frontiers: list[Track],
        new: list[Track],
        heading: float,
        xy: np.ndarray,
        approach: float | None = None,
        avoid: frozenset[int] = frozenset(),
    ) -> Decision:
        """``frontiers``: confirmed, non-backtrack tracks alive now; ``new`` those confirmed this update;
        ``approach``: the direction the robot came in by (sides are judged against it; default the
        current tunnel's direction); ``avoid``: ids of tracks into ground already walked or claimed."""
        p = self.params
        xy = np.asarray(xy, float)[:2]
        reason = ""
        if self._bad >= p.blocked_cycles and self.bearing is not None:
            # Cost too high toward the current frontier: never take it again from here.
            if self.current is not None:
                self.blocked_ids.add(self.current)
            self.blocked.append((self.bearing, xy.copy()))
            reason = f"cost too high toward {np.degrees(self.bearing):.0f} deg: untraversable"
            pk = self._pick
            if (
                pk is not None
                and (
                    self.current == pk[0]
                    or abs(float(wrap_angle(self.bearing - pk[1]))) < radians(p.untraversable_gate_deg)
                )
                and np.hypot(*(xy - pk[3])) < p.junction_merge_m
            ):
                # The branch the queued turn chose cannot be walked: the turn waits for the next junction.
                self.queue.appendleft(pk[2])
                self.taken.pop()
                self._turned = None
                reason += f"; turn {pk[2]} back on the queue"
                if self.junctions and np.hypot(*(self.junctions[-1].xy - pk[3])) < p.junction_merge_m:
                    self.junctions[-1].chosen, self.junctions[-1].action = None, "S"
            self._pick = None
            self.events.append((now, reason))
            self.current, self._bad = None, 0
            self.bearing = None
        cands = [t for t in frontiers if not self.is_blocked(t, xy)]
        ids = {t.id: t for t in cands}
        self._since = {i: self._since.get(i, now) for i in ids}
        ref = approach if approach is not None else (self.bearing if self.bearing is not None else heading)
        new_ids = {t.id for t in new}
        if self.origin is None:
            self.origin = xy.copy()
        away = np.hypot(*(xy - self.origin)) >= p.start_radius_m
        branch = away and len(cands) >= 2 and any(t.id in new_ids for t in cands)
        if branch and self.current in ids:
            self._junction(now, xy, ref, cands)
        if self._turned is not None and np.hypot(*(xy - self._turned)) > p.junction_merge_m:
            self._turned = None  # one queued turn per junction
        # A queued turn: at a junction, the tunnel on that side becomes the current one (a new one, or
        # the current one when it is the branch bending off). The junction evidence is the persisting,
        # well-separated tracks themselves, not the moment a new frontier appeared: a side branch is
        # often confirmed far off, at a small bearing, and only comes onto the queued side as the robot
        # walks up to it.
        if self.queue and away and self._turned is None and len(cands) >= 2:
            side = [
                t
                for t in cands
                if self._queued_side(t, ref, self.queue[0], cands, now) and self._at_junction(t, cands, now)
            ]
            if side:
                self._turned = xy.copy()
                pick = min(side, key=lambda t: abs(abs(float(wrap_angle(t.bearing - ref))) - np.pi / 2))
                turn = self.queue.popleft()
                self.taken.append(turn)
                self.current = pick.id
                self._pick = (pick.id, pick.bearing, turn, xy.copy())
                reason = f"turn {turn}: tunnel at {np.degrees(wrap_angle(pick.bearing - ref)):+.0f} deg"
                self.events.append((now, reason))
                if self.junctions and np.hypot(*(self.junctions[-1].xy - xy)) < p.junction_merge_m:
                    j = self.junctions[-1]
                    j.chosen, j.action = float(wrap_angle(pick.bearing - j.heading)), turn
        pk = self._pick
        if pk is not None and pk[0] not in ids:
            # The branch the turn chose lost its track while still at the junction (seen early through
            # the opening, re-tracked nearer): its successor is the tunnel on the turn's side nearest it.
            sgn = TURNS[pk[2]]
            side = [
                t
                for t in cands
                if radians(p.fork_min_deg) <= sgn * float(wrap_angle(t.bearing - ref))
                <= radians(p.turn_max_deg)
            ]
            if side:
                nxt = min(side, key=lambda t: abs(float(wrap_angle(t.bearing - pk[1]))))
                self.current = nxt.id
                self._pick = (nxt.id, nxt.bearing, pk[2], pk[3])
        fresh = [t for t in cands if t.id not in avoid]
        if (
            self.current in ids
            and self.current in avoid
            and self._pick is None
            and away
            and any(self._persists(t, now) for t in fresh)
        ):
            # The tunnel ahead has been walked (or a teammate is walking it): a fresh one here instead.
            pick = min((t for t in fresh if self._persists(t, now)),
                       key=lambda t: abs(float(wrap_angle(t.bearing - ref))))
            self.current = pick.id
            rel = np.degrees(wrap_angle(pick.bearing - heading))
            reason = f"tunnel ahead walked already: taking the one at {rel:+.0f} deg"
            self.events.append((now, reason))
        if self.current not in ids:
            if cands:
                to = ref if self._prefer is None else self._prefer
                pick = min(fresh or cands, key=lambda t: abs(float(wrap_angle(t.bearing - to))))
                self._prefer = None
                self.current = pick.id
                reason = (
                    reason
                    or f"following the tunnel at {np.degrees(wrap_angle(pick.bearing - heading)):+.0f} deg"
                )
            else:
                self.current = None
                if self.bearing is None and self.blocked:
                    return Decision(None, True, "no traversable frontier left")
        if self.current is not None:
            self.bearing = ids[self.current].bearing
            if self._pick is not None and self._pick[0] == self.current:
                self._pick = (self.current, self.bearing, self._pick[2], self._pick[3])
        if self._pick is not None and np.hypot(*(xy - self._pick[3])) > p.junction_merge_m:
            self._pick = None  # well past the junction: the turn stands
        return Decision(self.bearing, False, reason)

    def _junction(self, now: float, xy: np.ndarray, ref: float, cands: list[Track]) -> None:
        rel = sorted(float(wrap_angle(t.bearing - ref)) for t in cands)
        if self.junctions and np.hypot(*(self.junctions[-1].xy - xy)) < self.params.junction_merge_m:
            j = self.junctions[-1]
            j.branches = sorted(set(np.round(j.branches, 3)) | set(np.round(rel, 3)))
            return
        cur = next(t for t in cands if t.id == self.current)
        self.junctions.append(Junction(now, xy.copy(), ref, rel, float(wrap_angle(cur.bearing - ref)), "S"))
