"""Nodes, the in-process bus, and the executor that runs each node at its own rate.

A node is thin: it subscribes to what it needs, calls an algorithm (a plain
function in its subsystem), and publishes. In simulation every node of every
robot runs in one process on simulated time: the executor always runs the
earliest due node next, after advancing the backend to that time, so a run is
deterministic. On hardware the same executor runs on a wall clock.
"""

from __future__ import annotations

import heapq
import logging
import time
from abc import ABC, abstractmethod
from collections import Counter, defaultdict
from collections.abc import Callable
from typing import Any

from minequad import topics
from minequad.backend import Backend

log = logging.getLogger(__name__)


class Bus:
    """Synchronous topic-based publish/subscribe inside one process; a message of the wrong type on a
    topic declared in :mod:`minequad.topics` is refused at the publisher (TypeError)."""

    def __init__(self) -> None:
        self._subs: dict[str, list[Callable[[Any], None]]] = defaultdict(list)

    def subscribe(self, topic: str, callback: Callable[[Any], None]) -> None:
        self._subs[topic].append(callback)

    def publish(self, topic: str, message: Any) -> None:
        topics.check(topic, message)
        for cb in self._subs.get(topic, ()):
            cb(message)


class Node(ABC):
    """Something that runs periodically at ``rate_hz``."""

    name: str = "node"
    rate_hz: float = 10.0
    # Backend streams the node subscribes to (the composition root switches on what its nodes read),
    # and when it first runs after the stack starts (nodes of one robot take turns in a fixed order).
    streams: tuple[str, ...] = ()
    start_offset_s: float = 0.0

    @abstractmethod
    def tick(self, now: float) -> None:
        """Do one cycle's work at time ``now``."""


class Executor:
    """Runs nodes at their own rates against one backend's clock."""

    def __init__(self, backend: Backend) -> None:
        self.backend = backend
        # (due time, insertion order, tick index, start time, node): due = start + k / rate,
        # computed from the tick count so rates do not drift by float accumulation.
        self._queue: list[tuple[float, int, int, float, Node]] = []
        self._order = 0
        self.cpu_s: Counter[str] = Counter()  # CPU seconds (all threads) in each node's ticks, by name

    def add(self, node: Node, start: float | None = None) -> None:
        if not node.rate_hz > 0:
            raise ValueError(f"node {node.name!r}: rate_hz must be positive, got {node.rate_hz}")
        t0 = self.backend.clock.now() if start is None else start
        heapq.heappush(self._queue, (t0, self._order, 0, t0, node))
        self._order += 1

    def run_until(self, t_end: float, on_tick: Callable[[float], None] | None = None) -> None:
        """Run every node due before ``t_end``, then advance the backend to ``t_end``."""
        while self._queue and self._queue[0][0] < t_end:
            t, order, k, t0, node = heapq.heappop(self._queue)
            self.backend.advance(t)
            c = time.process_time()
            node.tick(t)
            self.cpu_s[node.name] += time.process_time() - c
            heapq.heappush(self._queue, (t0 + (k + 1) / node.rate_hz, order, k + 1, t0, node))
            if on_tick is not None:
                on_tick(t)
        self.backend.advance(t_end)
