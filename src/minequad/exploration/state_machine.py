"""The robot's mission state machine (paper Sec. III-A).

START: in the staging area, waiting; the operator sets the time limit and the turn specification.
EXPLORE: on the operator's command; searching for and following tunnels. MOVEBASE: returning, entered
when the elapsed time passes the limit (which the operator may change while in contact), when no
traversable frontier is left, or (``exploration.time_aware_return``) when the exploration node finds
that the way home would outlast the limit. ATBASE: back within reach of the start: the mission is over and the
robot stands idle (terminal, until the operator sends it out again). STOP pauses (stand still) and
ESTOP sits the robot down, both from any state; ``resume`` returns to the state they interrupted.
Every transition is logged with its time and reason.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass

log = logging.getLogger(__name__)


class State(enum.Enum):
    START = "START"
    EXPLORE = "EXPLORE"
    MOVEBASE = "MOVEBASE"
    ATBASE = "ATBASE"
    STOP = "STOP"
    ESTOP = "ESTOP"


@dataclass(frozen=True)
class Transition:
    stamp: float
    source: State
    target: State
    reason: str

    def as_dict(self) -> dict:
        return {
            "t": round(self.stamp, 3),
            "from": self.source.value,
            "state": self.target.value,
            "reason": self.reason,
        }


class StateMachine:
    def __init__(self, time_limit_s: float, turns: list[str] | None = None, stamp: float = 0.0) -> None:
        self._check_limit(time_limit_s)
        self.state = State.START
        self.time_limit = float(time_limit_s)
        self.turns = list(turns or [])
        self.started: float | None = None  # when EXPLORE was first entered
        self.resume_to: State | None = None
        self.log: list[Transition] = [
            Transition(stamp, State.START, State.START, "powered up in the staging area")
        ]

    @staticmethod
    def _check_limit(t: float) -> None:
        if not t > 0:
            raise ValueError(f"time limit must be positive, got {t}")

    def _go(self, stamp: float, target: State, reason: str) -> None:
        tr = Transition(stamp, self.state, target, reason)
        self.log.append(tr)
        log.info("t=%.1f %s -> %s: %s", stamp, tr.source.value, target.value, reason)
        self.state = target

    # ------------------------------------------------------------------ operator
    def set_time_limit(self, stamp: float, limit_s: float, in_contact: bool = True) -> bool:
        """Change the limit: in START, or later while the robot can talk to the base station."""
        self._check_limit(limit_s)
        if self.state is not State.START and not in_contact:
            return False
        self.time_limit = float(limit_s)
        self.log.append(Transition(stamp, self.state, self.state, f"time limit set to {limit_s:.0f} s"))
        return True

    def set_turns(self, turns: list[str]) -> bool:
        if self.state is not State.START:
            return False
        self.turns = list(turns)
        return True

    def go(self, stamp: float) -> bool:
        if self.state is not State.START:
            return False
        self.started = stamp
        self._go(stamp, State.EXPLORE, "operator command")
        return True

    def stop(self, stamp: float) -> bool:
        return self._interrupt(stamp, State.STOP, "operator STOP")

    def estop(self, stamp: float) -> bool:
        return self._interrupt(stamp, State.ESTOP, "operator ESTOP")

    def _interrupt(self, stamp: float, target: State, reason: str) -> bool:
        if self.state is target:
            return False
        if self.state not in (State.STOP, State.ESTOP):
            self.resume_to = self.state
        self._go(stamp, target, reason)
        return True

    def resume(self, stamp: float) -> bool:
        if self.state not in (State.STOP, State.ESTOP) or self.resume_to is None:
            return False
        target, self.resume_to = self.resume_to, None
        self._go(stamp, target, f"operator resume from {self.state.value}")
        return True

    def return_to_base(self, stamp: float, reason: str) -> bool:
        """Operator recall or the behaviour out of frontiers."""
        if self.state is not State.EXPLORE:
            return False
        self._go(stamp, State.MOVEBASE, reason)
        return True

    # ------------------------------------------------------------------ clock and arrival
    def elapsed(self, stamp: float) -> float:
        return 0.0 if self.started is None else stamp - self.started

    def tick(self, stamp: float) -> None:
        if self.state is State.EXPLORE and self.elapsed(stamp) > self.time_limit:
            self._go(
                stamp,
                State.MOVEBASE,
                f"elapsed {self.elapsed(stamp):.0f} s > time limit {self.time_limit:.0f} s",
            )

    def arrived(self, stamp: float, distance_m: float) -> bool:
        if self.state is not State.MOVEBASE:
            return False
        self._go(stamp, State.ATBASE, f"back at base ({distance_m:.1f} m from the start)")
        return True

    def history(self) -> list[dict]:
        return [t.as_dict() for t in self.log]
