"""``minequad walk``: walk Vision 60s on a test terrain or in a mine and report how well they tracked."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from minequad import topics
from minequad.config import parse_floats
from minequad.errors import UserError
from minequad.geometry import wrap_angle

console = Console()
_MINE_HELP = "Mine directory from `minequad mine generate`."
_SET_HELP = "Config override key=value (repeatable)."


def command(
    mine: Annotated[Path | None, typer.Option("--mine", help=_MINE_HELP)] = None,
    terrain: Annotated[str | None, typer.Option("--terrain", help="flat, slope, gravel, rails, ruts or mud "
                                                "(default flat).")] = None,
    twist: Annotated[str | None, typer.Option("--twist", help="Body twist vx,vy,wz (m/s, m/s, rad/s); "
                                              "default 0.5,0,0.")] = None,
    duration: Annotated[float, typer.Option("--duration", help="Seconds of simulated time.")] = 10.0,
    fidelity: Annotated[str, typer.Option("--fidelity", help="dynamic (physics) or kinematic.")] = "dynamic",
    robots: Annotated[int, typer.Option("--robots", help="How many robots, all given the same twist.")] = 1,
    seed: Annotated[int, typer.Option("--seed", help="Terrain and slip-noise seed.")] = 0,
    rrd: Annotated[Path | None, typer.Option("--rrd", help="Write a Rerun recording here.")] = None,
    viewer: Annotated[bool, typer.Option("--viewer", help="Open MuJoCo's viewer (needs a display).")] = False,
    config: Annotated[Path | None, typer.Option("--config", help="Robot config YAML "
                                                "(default configs/robot.yaml).")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help=_SET_HELP)] = None,
    planner: Annotated[bool, typer.Option("--planner", help="Walk under the terrain planner (paper Sec. V) "
                                          "instead of a constant twist.")] = False,
    direction: Annotated[str | None, typer.Option(
        "--direction", help="With --planner: desired direction dx,dy in the robot's starting frame "
        "(1,0 = ahead).")] = None,
) -> None:
    """Walk one or more Vision 60s with a constant body twist (or under the terrain planner);
    print commanded vs achieved."""
    if mine is not None and terrain is not None:
        raise UserError("give either --mine or --terrain, not both")
    if not duration > 0:
        raise UserError(f"--duration {duration}: must be positive")
    if robots < 1:
        raise UserError(f"--robots {robots}: need at least one")
    if planner and twist is not None:
        raise UserError("--planner chooses the twist itself: drop --twist")
    if direction is not None and not planner:
        raise UserError("--direction steers the planner: add --planner")
    d_des = parse_direction(direction or "1,0") if planner else None
    vx, vy, wz = parse_floats(twist or "0.5,0,0", 3, "--twist", "vx,vy,wz")
    if viewer:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise UserError("--viewer needs a display (DISPLAY is not set); record headless with --rrd FILE")
        os.environ["MUJOCO_GL"] = "glfw"

    from minequad.config import load_config
    from minequad.messages import Mode, Twist
    from minequad.robot.config import CONFIG_YAML, RobotConfig
    from minequad.robot.world import FIDELITIES, World

    if fidelity not in FIDELITIES:
        raise UserError(f"--fidelity {fidelity!r}: choose one of {', '.join(FIDELITIES)}")
    cfg_path = config if config is not None else (CONFIG_YAML if CONFIG_YAML.exists() else None)
    cfg = load_config(RobotConfig, cfg_path, list(set_ or []))
    if mine is not None:
        if not (Path(mine) / "mine.json").is_file():
            raise UserError(f"--mine {mine}: no mine.json there (make one with `minequad mine generate`)")
        world = World.mine(Path(mine), robots, fidelity, seed, cfg)
    else:
        world = World.terrain(terrain or "flat", robots, fidelity, seed, cfg)

    rec = None
    if rrd is not None:
        from minequad.robot.recording import log_ground, log_robots
        from minequad.viz import open_recording

        rec = open_recording("minequad_walk", rrd)
        log_ground(rec, world)
    cmd = Twist(vx, vy, wz)
    accepted = {}
    for name, r in world.robots.items():
        r.set_mode(Mode.WALK)
        accepted[name] = r.command(cmd)
    if d_des is not None:
        executor, statuses = _planner_stack(world, d_des, seed)
        accepted = {name: None for name in world.robots}
    stats = {name: _Stats(r.body_pose()) for name, r in world.robots.items()}
    dt = 0.05
    handle = _open_viewer(world) if viewer else None
    t_wall = time.perf_counter()
    steps = int(round(duration / dt))
    for i in range(steps):
        if d_des is not None:
            executor.run_until(world.time + dt)
        else:
            world.step(dt)
        for name, r in world.robots.items():
            stats[name].update(r, dt, steady=i >= steps // 2)
        if rec is not None:
            log_robots(rec, world)
        if handle is not None:
            if not handle.is_running():
                break
            handle.sync()
            time.sleep(max(0.0, t_wall + world.time - time.perf_counter()))
    wall = time.perf_counter() - t_wall

    what = (f"planner toward ({d_des[0]:.2f}, {d_des[1]:.2f})" if d_des is not None
            else f"twist ({vx:g}, {vy:g}, {wz:g})")
    table = Table(title=f"{fidelity} walk, {duration:g} s, {what}")
    for col in ("robot", "commanded vx vy wz", "achieved vx vy wz", "distance m", "falls"):
        table.add_column(col)
    for name, s in stats.items():
        a = accepted[name]
        ach = s.achieved()
        falls = str(s.falls) + (f" (first at {s.first_fall:.1f} s)" if s.falls else "")
        commanded = "planner" if a is None else f"{a.vx:.2f} {a.vy:.2f} {a.wz:.2f}"
        table.add_row(name, commanded, f"{ach[0]:.2f} {ach[1]:.2f} {ach[2]:.2f}", f"{s.distance:.2f}", falls)
    console.print(table)
    if d_des is not None:
        counts = {}
        for st in statuses:
            counts[st.status.name] = counts.get(st.status.name, 0) + 1
        console.print("planner cycles: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())),
                      highlight=False)
    console.print(f"real-time factor {world.time / wall:.1f} ({wall:.1f} s wall)"
                  + (f"; recording {rrd}" if rrd is not None else ""), highlight=False)


def parse_direction(text: str) -> np.ndarray:
    d = np.array(parse_floats(text, 2, "--direction", "dx,dy"))
    if np.hypot(*d) < 1e-9:
        raise UserError(f"--direction {text!r}: must not be zero")
    return d / np.hypot(*d)


def _planner_stack(world, d_des, seed: int):
    """Every robot under its own PlannerNode + ControllerNode on a SimBackend (LiDAR, ToF, T265)."""
    from minequad.backends.sim import SimBackend, SimBackendConfig
    from minequad.planning.node import PLANNER_STREAMS, add_planner
    from minequad.runtime import Bus, Executor

    backend = SimBackend(world, SimBackendConfig(seed=seed).only(list(PLANNER_STREAMS)))
    executor, bus, statuses = Executor(backend), Bus(), []
    for name in world.robots:
        bus.subscribe(topics.PLANNER_STATUS.of(name), statuses.append)
        add_planner(executor, backend, name, bus, d_des)
    return executor, statuses


class _Stats:
    """Distance, falls, and the steady-state twist from displacements over the second half."""

    def __init__(self, pose):
        self.prev = pose
        self.distance = 0.0
        self.falls = 0
        self.first_fall: float | None = None
        self.was_fallen = False
        self.acc = [0.0, 0.0, 0.0]
        self.t = 0.0

    def update(self, robot, dt: float, steady: bool) -> None:
        pose = robot.body_pose()
        dx, dy = pose.position[0] - self.prev.position[0], pose.position[1] - self.prev.position[1]
        self.distance += math.hypot(dx, dy)
        if steady:
            c, s = math.cos(self.prev.yaw), math.sin(self.prev.yaw)
            dyaw = wrap_angle(pose.yaw - self.prev.yaw)
            for i, v in enumerate((c * dx + s * dy, -s * dx + c * dy, dyaw)):
                self.acc[i] += v
            self.t += dt
        if robot.fallen and not self.was_fallen:
            self.falls += 1
            if self.first_fall is None:
                self.first_fall = robot.world.time
        self.was_fallen = robot.fallen
        self.prev = pose

    def achieved(self) -> list[float]:
        return [a / self.t if self.t > 0 else 0.0 for a in self.acc]


def _open_viewer(world):
    import mujoco.viewer

    return mujoco.viewer.launch_passive(world.model, world.data)
