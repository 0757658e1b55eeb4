"""Clocks: simulated time (advanced by the simulator) or wall time (hardware)."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds since the clock's start."""

    def sleep_until(self, t: float) -> None:
        """Block until ``now() >= t`` (a simulated clock jumps there)."""


class SimClock:
    """Simulated time. Only the simulator moves it, so runs are deterministic."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        if t > self._t:
            self._t = float(t)


class WallClock:
    """Monotonic wall time from the moment of construction."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t: float) -> None:
        dt = t - self.now()
        if dt > 0:
            time.sleep(dt)
