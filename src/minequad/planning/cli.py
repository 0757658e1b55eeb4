"""``minequad plan``: one planning cycle at a pose in a mine, shown in Rerun."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console

from minequad.config import load_config, parse_floats
from minequad.errors import UserError
from minequad.resources import config_path

console = Console(stderr=True)
DEFAULT_CONFIG = config_path("planner.yaml")


def command(
    mine: Annotated[Path, typer.Option("--mine", help="Mine directory (minequad mine generate --out DIR).")],
    pose: Annotated[str | None, typer.Option(
        "--pose", help="x,y,yaw of the robot in the mine frame (default: the mine's start).")] = None,
    direction: Annotated[str, typer.Option(
        "--direction", help="dx,dy: the desired direction d_des, mine frame.")] = "1,0",
    rrd: Annotated[Path | None, typer.Option(
        "--rrd", help="Write the Rerun recording here (default: spawn the viewer).")] = None,
    config: Annotated[Path | None, typer.Option(
        "--config", help="Planner config YAML (default configs/planner.yaml).")] = None,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Planner config override key=value (repeatable).")] = None,
    settle: Annotated[float, typer.Option(
        "--settle", help="Seconds of sensor data before the cycle.")] = 0.35,
) -> None:
    """One planning cycle at a pose in a mine: height map, costmap, a C-space slice, the pruned path."""
    # check the user's input before loading the simulator
    from minequad.planning.config import PlannerConfig
    from minequad.worlds import load_mine

    cfg_path = config if config is not None else (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
    cfg = load_config(PlannerConfig, cfg_path, list(set_ or []))
    d = np.array(parse_floats(direction, 2, "--direction"))
    if not np.hypot(*d) > 0:
        raise UserError(f"--direction {direction!r}: must not be zero")
    xyyaw = parse_floats(pose, 3, "--pose", "x,y,yaw") if pose is not None else None
    if not mine.is_dir():
        raise UserError(f"--mine {mine}: no such directory")
    m = load_mine(mine)

    os.environ.setdefault("MUJOCO_GL", "egl")
    from minequad.backends.sim import SimBackend, SimBackendConfig
    from minequad.planning.costmap import se2
    from minequad.planning.node import PlannerNode
    from minequad.planning.viz import log_cycle
    from minequad.robot.arena import load_mine_arena
    from minequad.robot.world import RobotSpec, World
    from minequad.viz import open_recording

    arena = load_mine_arena(mine)
    xyyaw = xyyaw if xyyaw is not None else arena.start_xy_yaw
    world = World(arena, [RobotSpec("robot1", "kinematic", pose=tuple(xyyaw))])
    be = SimBackend(world, SimBackendConfig().only(["lidar", "tof_left", "tof_right", "odom"]), m)
    planner = PlannerNode(be, "robot1", None, cfg, None, d_des=None)
    be.advance(settle)
    body = be.state("robot1").pose  # the simulator's true pose: d_des is given in the mine frame
    # d_des is given in the mine frame; the planner works in the T265's odometry frame
    odom_body = planner.poses.latest()
    if odom_body is None or "lidar" not in planner.latest:
        raise UserError(f"--settle {settle}: no LiDAR scan or odometry yet; settle longer")
    rot = odom_body.yaw - body.yaw
    planner.set_direction(np.array([np.cos(rot) * d[0] - np.sin(rot) * d[1],
                                    np.sin(rot) * d[0] + np.cos(rot) * d[1]]))
    planner.tick(settle)
    cyc = planner.cycle
    assert cyc is not None
    rec = open_recording("minequad_plan", rrd, spawn=rrd is None)
    lidar = planner.latest["lidar"]
    from minequad.geometry import transform_points
    from minequad.planning import cloud

    pts = transform_points(body.matrix() @ planner.ext["lidar"].matrix(), cloud.lidar_points(lidar, 30.0))
    import rerun as rr

    rec.log("world/lidar", rr.Points3D(pts, colors=[[180, 180, 180]], radii=0.01))
    z_floor = float(body.position[2] - 0.47)
    log_cycle(rec, cyc, se2(body.position[0], body.position[1], body.yaw), cfg, z_floor)
    s = cyc.plan
    colour = "green" if s.ok else "red"
    console.print(f"[{colour}]{s.status.value}[/] at ({xyyaw[0]:.2f}, {xyyaw[1]:.2f}, {xyyaw[2]:.2f}) "
                  f"towards "
                  f"({d[0]:.2f}, {d[1]:.2f}): L = {s.cost:.3f}, D = {s.direction_cost:.3f}, "
                  f"{len(s.path)} nodes -> {len(cyc.waypoints)} waypoints, {s.expanded} settled; "
                  + ", ".join(f"{k} {v:.1f} ms" for k, v in cyc.ms.items()), highlight=False)
    if rrd is not None:
        console.print(f"wrote {rrd}")
    be.close()
