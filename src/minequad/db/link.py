"""Link monitors: when is the link to a peer good enough to sync (paper Sec. VIII-B, step 1)?

A monitor turns samples into a good/bad state with hysteresis, so that a
flapping link does not start and abort a sync on every sample: it goes up
after ``up_after`` consecutive good samples and down after ``down_after``
consecutive bad ones (or at once when a sync finds no reply). Monitors here:

- :class:`HeartbeatMonitor`: the round-trip time of a PING on the channel;
- :class:`LinkQualityMonitor`: the radio model's ``LinkQuality`` messages
  (the simulator's), with separate up and down bandwidth thresholds;
- :class:`AlwaysUp`: wired links and tests.

The Rajant API monitor belongs to the hardware backend, which publishes the
same ``LinkQuality`` messages.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable

from minequad.messages import LinkQuality


class Hysteresis:
    def __init__(self, up_after: int, down_after: int, good: bool = False) -> None:
        self.up_after, self.down_after = up_after, down_after
        self.good = good
        self._run = 0  # consecutive samples disagreeing with the current state

    def update(self, sample_good: bool) -> bool:
        if sample_good == self.good:
            self._run = 0
        else:
            self._run += 1
            if self._run >= (self.up_after if sample_good else self.down_after):
                self.good, self._run = sample_good, 0
        return self.good

    def force_down(self) -> None:
        self.good, self._run = False, 0


class LinkMonitor(ABC):
    """Whether the link to one peer is good now."""

    @property
    @abstractmethod
    def good(self) -> bool: ...

    @abstractmethod
    def report_failure(self) -> None:
        """A request got no reply after every retry: the link is down whatever the samples said."""


class AlwaysUp(LinkMonitor):
    @property
    def good(self) -> bool:
        return True

    def report_failure(self) -> None:
        return None  # a wired link has no state to reset: the next sync simply tries again


class _HysteresisMonitor(LinkMonitor):
    """A monitor whose samples feed ``self.state``; a failed request forces it down."""

    state: Hysteresis

    @property
    def good(self) -> bool:
        return self.state.good

    def report_failure(self) -> None:
        self.state.force_down()


class HeartbeatMonitor(_HysteresisMonitor):
    """Good while PINGs come back faster than ``max_rtt_s`` (the ``LinkConfig`` values).

    ``probe`` is a callable returning the round-trip time in seconds or None
    when no reply came (:meth:`Channel.probe`).
    """

    def __init__(self, probe: Callable[[], float | None], max_rtt_s: float, up_after: int,
                 down_after: int) -> None:
        self.probe, self.max_rtt_s = probe, max_rtt_s
        self.state = Hysteresis(up_after, down_after)
        self.last_rtt_s: float | None = None

    def sample(self) -> bool:
        self.last_rtt_s = self.probe()
        return self.state.update(self.last_rtt_s is not None and self.last_rtt_s <= self.max_rtt_s)


class LinkQualityMonitor(_HysteresisMonitor):
    """Fed ``LinkQuality`` messages for one peer; good above ``up_bps``, bad below ``down_bps``."""

    def __init__(self, peer: str, up_bps: float, down_bps: float, up_after: int, down_after: int) -> None:
        if down_bps > up_bps:
            raise ValueError("down_bps must not exceed up_bps")
        self.peer, self.up_bps, self.down_bps = peer, up_bps, down_bps
        self.state = Hysteresis(up_after, down_after)
        self.bandwidth_bps = 0.0  # the last report's: what a sync may move (DatabaseNode.budget)

    def on_link(self, msg: LinkQuality) -> None:
        if msg.peer != self.peer:
            return
        self.bandwidth_bps = float(msg.bandwidth_bps) if msg.connected else 0.0
        if not msg.connected or msg.bandwidth_bps < self.down_bps:
            self.state.update(False)
        elif msg.bandwidth_bps >= self.up_bps:
            self.state.update(True)
        else:  # inside the band: keep the state, restart the count
            self.state.update(self.state.good)
