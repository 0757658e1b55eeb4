"""Lockstep between the world and the robots: physics in one place, each robot's sensors in its own.

A team mission splits the simulator in two. The **world** (:class:`WorldStepper`, in the mission's
process) holds the MuJoCo physics of every robot, so robots still collide with each other, and the
radio model between every pair (one random draw per pair). Each **robot** (a
:class:`MirrorBackend`, in its worker) holds its own copy of the static scene and of the world model,
and measures only its own robot's sensors there, from :class:`Frame`\\ s the world sends: the whole
world's joint state at each instant its sensors tick.

Time moves in steps of ``step_s`` (one control period). For the step (T, T + step_s] the world
applies the twists and modes the robots sent during the step before (so a command acts at most one
step late, like a real robot's command latency), steps the physics to every instant a robot asked
for, and records a frame at each; the robots then run their whole stacks over the step on those
frames. A node reading the world between two frames sees the last one (a zero-order hold). Whether
the robots run in this process one after the other or in worker processes at once, they see the
same frames and send the same commands: the run is the same (tested).
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from minequad.backend import SENSORS
from minequad.backends.sim import SimBackend
from minequad.messages import LinkQuality, Mode, RobotState, Twist

Command = tuple[str, str, Any]  # ("twist" | "mode", robot, Twist | Mode)


@dataclass(frozen=True)
class Frame:
    """The world at the instant a robot asked for (``t``; ``time``: the physics time reached there,
    the last physics step at or before ``t`` in a dynamic world)."""

    t: float
    time: float
    qpos: np.ndarray
    qvel: np.ndarray
    states: dict[str, RobotState]


class WorldStepper:
    """The world's side: physics of every robot and the radio between them, on a SimBackend that
    measures no robot's own sensors (``sensors_for=[]``), only the ``link`` network stream."""

    def __init__(self, backend: SimBackend) -> None:
        self.backend = backend
        self._links: dict[str, list[LinkQuality]] = {n: [] for n in backend.robots()}
        self.listeners: list[Any] = []  # called with (robot, LinkQuality): the basestation's side
        for n in backend.robots():
            backend.subscribe(n, "link", lambda msg, n=n: self._on_link(n, msg))

    def _on_link(self, robot: str, msg: LinkQuality) -> None:
        self._links[robot].append(msg)
        for f in self.listeners:
            f(robot, msg)

    def apply(self, commands: Iterable[Command]) -> None:
        for kind, robot, value in commands:
            if kind == "twist":
                self.backend.send_twist(robot, value)
            else:
                self.backend.set_mode(robot, value)

    def frames(self, times: Iterable[float]) -> list[Frame]:
        """Step to each of ``times`` in order and record the world there."""
        world = self.backend.world
        out = []
        for t in sorted(set(times)):
            self.backend.advance(t)
            out.append(Frame(t, world.time, world.data.qpos.copy(), world.data.qvel.copy(),
                             {n: r.state() for n, r in world.robots.items()}))
        return out

    def take_links(self, robot: str) -> list[LinkQuality]:
        out, self._links[robot] = self._links[robot], []
        return out


class MirrorBackend(SimBackend):
    """A robot's side: a SimBackend whose world does not step but shows the frames the world sent, and
    whose twists and modes are collected for the world (``take_commands``). Built like any SimBackend
    (same mine, same robots, same seeds), with ``sensors_for=[its robot]``."""

    def __init__(self, world: Any, config: Any = None, mine: Any = None,
                 sensors_for: list[str] | None = None) -> None:
        super().__init__(world, config, mine, sensors_for)
        self._frames: list[Frame] = []
        self._keys: list[float] = []
        self._at = -1
        self._links: list[tuple[str, LinkQuality]] = []
        self._commands: list[Command] = []
        self._states = {n: r.state() for n, r in world.robots.items()}

    # ------------------------------------------------------------------ the exchange
    def feed(self, frames: list[Frame], links: dict[str, list[LinkQuality]]) -> None:
        """The world for the coming step, and the radio reports measured in it (per robot)."""
        self._frames, self._keys, self._at = frames, [f.t for f in frames], -1
        self._links += [(r, m) for r, ms in links.items() for m in ms]
        self._links.sort(key=lambda rm: rm[1].stamp)

    def take_commands(self) -> list[Command]:
        out, self._commands = self._commands, []
        return out

    def requested(self, t_end: float) -> list[float]:
        """The instants up to ``t_end`` this backend will measure at (its event queue), and ``t_end``."""
        out = [t_end]
        for due, _, k, t0, rate, _, _ in self._queue:
            j = k
            while (t := t0 + j / rate if j > k else due) <= t_end + 1e-12:
                out.append(t)
                j += 1
        return out

    # ------------------------------------------------------------------ SimBackend overrides
    def send_twist(self, robot: str, twist: Twist) -> None:
        self._commands.append(("twist", robot, twist))

    def set_mode(self, robot: str, mode: Mode) -> None:
        self._commands.append(("mode", robot, mode))

    def state(self, robot: str) -> RobotState:
        self._index(robot)
        return self._states[robot]

    def _step_to(self, t: float) -> None:
        i = bisect.bisect_right(self._keys, t + 1e-12) - 1
        if i <= self._at:
            return
        self._at = i
        f, world = self._frames[i], self.world
        world.data.qpos[:] = f.qpos
        world.data.qvel[:] = f.qvel
        world.data.time = f.time
        mujoco.mj_kinematics(world.model, world.data)
        self._states = f.states

    def _fire(self, kind: str, r: int, t: float) -> None:
        if kind not in SENSORS or SENSORS[kind].tick != "network":
            super()._fire(kind, r, t)
            return
        while self._links and self._links[0][1].stamp <= t + 1e-9:  # measured by the world
            robot, msg = self._links.pop(0)
            self._publish(self._index(robot), "link", msg)
