"""The run loop: every node of one or more robots on one Executor, for a duration or until a stop.

Used by ``minequad explore`` (one robot) and ``minequad stack run`` (one robot, on the simulator or
the real robot); a team's robot workers step with :func:`advance` on the mission's lockstep
(:mod:`minequad.team.lockstep`). The loop runs the executor in steps of ``step_s``: at each robot's
``go_at`` it gives that robot the go (:func:`advance`), after each step it calls
``on_sample`` (where a simulated run samples its ground truth), and it checks ``stop``
(SIGTERM/SIGINT). On the simulator it runs as fast as it can or paced to wall time (``realtime``);
on hardware the backend's ``advance`` waits for wall time by itself. It ends at ``duration_s``
(None: only on a stop) or once every robot with a mission has been back at base for ``linger_s``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

from minequad.runtime import Executor
from minequad.stack.robot import RobotNodes


def advance(executor: Executor, robots: Sequence[RobotNodes], t: float, t_next: float) -> None:
    """Run ``executor`` from ``t`` to ``t_next``, giving each robot whose ``go_at`` falls in between its
    go at that instant; a go already due (on a wall clock the stack took longer to build than its
    ``auto_go_s``) is given at ``t``."""
    for r in sorted(robots, key=lambda r: float("inf") if r.go_at is None else r.go_at):
        if r.go_at is not None and r.go_at <= t_next and not r.go_given:
            at = max(r.go_at, t)
            executor.run_until(at)
            r.go(at)
            r.go_given = True
    executor.run_until(t_next)


def run(
    executor: Executor,
    robots: Sequence[RobotNodes],
    duration_s: float | None,
    step_s: float,
    linger_s: float | None = None,
    on_sample: Callable[[float], None] | None = None,
    stop: threading.Event | None = None,
    realtime: bool = False,
) -> float:
    """Run until ``duration_s`` (see the module docstring); returns the backend time reached."""
    clock = executor.backend.clock
    t = clock.now()
    end = float("inf") if duration_s is None else t + duration_s
    t_sim0, t_wall0 = t, time.monotonic()
    arrived: dict[str, float] = {}
    missions = [r for r in robots if r.sm is not None]
    while t < end - 1e-9 and not (stop is not None and stop.is_set()):
        t_next = min(end, t + step_s)
        advance(executor, robots, t, t_next)
        t = t_next
        for r in robots:
            if r.at_base():
                arrived.setdefault(r.name, t)
        if on_sample is not None:
            on_sample(t)
        if realtime:
            (stop or threading.Event()).wait(max(0.0, t_wall0 + (t - t_sim0) - time.monotonic()))
        if (linger_s is not None and missions and len(arrived) == len(missions)
                and all(t - a >= linger_s for a in arrived.values())):
            break
    return t
