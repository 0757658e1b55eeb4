"""TeamLink: what exploration reads of its teammates, from the robot's own database.

The database node syncs the teammates' tables into the robot's store whenever the radio lets rows
through (relayed by other robots too); this reads their ``trail`` rows (the drifts they have walked)
and their newest ``frontier`` row (their open frontiers and the one each is walking to). With no link
nothing new arrives and the robot goes on with what it last heard, or with its own knowledge alone.
Map frames are shared: every robot's mapper starts at its known pose in the staging area's frame.
"""

from __future__ import annotations

import logging

import numpy as np

from minequad.db.store import Database
from minequad.db.translators import DecodeError, Translators
from minequad.exploration.frontiers import Coverage
from minequad.messages import FrontierSet

log = logging.getLogger(__name__)


class TeamLink:
    def __init__(self, db: Database, robot: str, translators: Translators, basestation: str = "basestation"
                 ) -> None:
        self.db, self.robot, self.tr, self.basestation = db, robot, translators, basestation
        self.frontiers: dict[str, FrontierSet] = {}
        self._heads: dict[tuple[str, str, str], int] = {}  # identity -> version read
        self._next: dict[str, int] = {}  # teammate -> the first trail stretch not yet complete

    def teammates(self) -> list[str]:
        return [t for t in self.db.tables() if t not in (self.robot, self.basestation)]

    def _fresh(self, table: str, feature: str, key: str):
        """The newest version of an identity if it is newer than the one read, else None."""
        ident = (table, feature, key)
        head = self.db.head(*ident)
        if head <= self._heads.get(ident, 0):
            return None
        row = self.db.latest(*ident)
        self._heads[ident] = head
        try:
            msg = self.tr.read(row)
        except (DecodeError, KeyError) as e:
            log.warning("%s: teammate row %s/%s/%s unreadable (%s); ignored", self.robot, *ident, e)
            return None
        return msg

    def poll(self, coverage: Coverage) -> bool:
        """Read what is new into ``coverage`` (trails, by teammate) and :attr:`frontiers`; True if any."""
        changed = False
        for mate in self.teammates():
            k = self._next.get(mate, 0)
            while self.db.head(mate, "trail", str(k)):
                t = self._fresh(mate, "trail", str(k))
                if t is not None:
                    coverage.set(mate, t.index, t.points)
                    changed = True
                if not self.db.head(mate, "trail", str(k + 1)):
                    break  # the last stretch may still grow: read it again next time
                k += 1
            self._next[mate] = k
            fs = self._fresh(mate, "frontier", "")
            if fs is not None:
                self.frontiers[mate] = fs
                changed = True
        return changed

    def claims(self) -> list[tuple[str, np.ndarray]]:
        """(teammate, point) of each frontier a teammate is walking to."""
        out = []
        for mate, fs in sorted(self.frontiers.items()):
            xy = fs.claim_xy()
            if xy is not None:
                out.append((mate, xy))
        return out
