"""Getting up after a fall: lie still, stand up, stand, then hand the robot back to its mission.

The mainboard reports a fall (``RobotState.fallen``); the mission state machine does not change (the
time limit keeps running, the robot is still exploring or going home). :class:`FallRecovery` decides,
each exploration cycle, what the node commands meanwhile: nothing while the robot settles, the stand-up
(``Mode.STAND``, which the mainboard answers by folding its legs and rising) after ``settle_s`` and
again every ``retry_s`` while it stays down, and its mission's mode again once it has stood for
``stand_s``. A robot on its side may never get up; it says so in every retry.
"""

from __future__ import annotations

from dataclasses import dataclass

from minequad.exploration.config import RecoveryConfig


@dataclass
class Step:
    hold: bool  # down or getting up: the mission commands nothing else this cycle
    stand: bool = False  # command the stand-up now
    resume: bool = False  # up and steady: the mission's mode again
    event: str = ""


class FallRecovery:
    def __init__(self, cfg: RecoveryConfig) -> None:
        self.cfg = cfg
        self.falls = 0
        self.down_since: float | None = None
        self.up_since: float | None = None
        self.next_try = float("inf")
        self.tries = 0

    @property
    def active(self) -> bool:
        return self.down_since is not None

    def step(self, now: float, fallen: bool) -> Step:
        c = self.cfg
        if fallen:
            if self.down_since is None:
                self.falls += 1
                self.down_since, self.next_try, self.tries = now, now + c.settle_s, 0
                self.up_since = None
                return Step(True, event=f"fell (fall {self.falls}): lying still {c.settle_s:.1f} s")
            if self.up_since is not None:  # went down again while standing up
                self.up_since, self.next_try = None, now + c.settle_s
            if now >= self.next_try:
                self.tries += 1
                self.next_try = now + c.retry_s
                return Step(True, stand=True, event=f"standing up after the fall (try {self.tries})")
            return Step(True)
        if self.down_since is None:
            return Step(False)
        if self.up_since is None:
            self.up_since = now
        if now - self.up_since < c.stand_s:
            return Step(True)
        down = now - self.down_since
        self.down_since = self.up_since = None
        return Step(False, resume=True, event=f"up again after {down:.1f} s down: the mission goes on")
