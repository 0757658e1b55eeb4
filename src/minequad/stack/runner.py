"""The stack's run loop: the Executor on the backend's clock until a duration passes or a stop.

On hardware the backend's ``advance`` waits for wall time; on the simulator the loop runs as fast as
it can, or paced to wall time (``realtime``). The loop runs the executor in steps of ``step_s`` and
checks ``stop`` (set by SIGTERM/SIGINT) between them, so the launch manager's SIGTERM ends it within a
step; the caller then closes the stack (writers flushed, store closed, sockets closed).
"""

from __future__ import annotations

import threading
import time

from minequad.stack.stack import RobotStack


def run(stack: RobotStack, duration_s: float | None, stop: threading.Event, realtime: bool = False) -> float:
    """Run ``stack`` for ``duration_s`` (None: until ``stop``); returns the backend time reached."""
    be, cfg = stack.backend, stack.cfg
    t = be.clock.now()
    end = float("inf") if duration_s is None else t + duration_s
    t_sim0, t_wall0 = t, time.monotonic()
    go_at = None if cfg.auto_go_s is None else stack.t0 + cfg.auto_go_s
    while not stop.is_set() and t < end - 1e-9:
        t_next = min(end, t + cfg.step_s)
        if go_at is not None and t - 1e-9 < go_at <= t_next:
            stack.executor.run_until(go_at)
            stack.go(go_at)
        stack.executor.run_until(t_next)
        t = t_next
        if realtime:
            stop.wait(max(0.0, t_wall0 + (t - t_sim0) - time.monotonic()))
    return t
