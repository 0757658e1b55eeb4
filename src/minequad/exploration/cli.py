"""``minequad explore``: one robot explores a mine on its own and returns to base."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from minequad.cli import sim_progress
from minequad.config import load_config, save_config
from minequad.errors import UserError
from minequad.resources import config_path

console = Console(stderr=True)
DEFAULT_CONFIG = config_path("exploration.yaml")


def command(
    mine: Annotated[Path, typer.Option("--mine", help="Mine directory (minequad mine generate).")],
    out: Annotated[
        Path, typer.Option("--out", help="Run directory: recording.rrd, report.json, config.yaml.")
    ],
    duration: Annotated[float, typer.Option("--duration", help="Simulated seconds at most.")] = 300.0,
    time_limit: Annotated[
        float, typer.Option("--time-limit", help="Exploration time before returning (s).")
    ] = 120.0,
    turns: Annotated[str, typer.Option("--turns", help="Turn specification, e.g. L,R,R.")] = "",
    fidelity: Annotated[str, typer.Option("--fidelity", help="kinematic or dynamic.")] = "kinematic",
    seed: Annotated[int, typer.Option("--seed", help="Sensor noise seed.")] = 0,
    config: Annotated[Path | None, typer.Option("--config", help="Mission config YAML.")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Config override key=value.")] = None,
    no_record: Annotated[bool, typer.Option("--no-record", help="Skip the Rerun recording.")] = False,
    kill_mapper_at: Annotated[
        float | None, typer.Option("--kill-mapper-at", help="Stop the mapper at this time (robustness demo).")
    ] = None,
) -> None:
    """Explore a mine (tunnel detection, turn spec, terrain planning, mapping) and come back."""
    from minequad.exploration.behaviour import parse_turns

    if not duration > 0:
        raise UserError(f"--duration: must be positive, got {duration}")
    if not time_limit > 0:
        raise UserError(f"--time-limit: must be positive, got {time_limit}")
    if fidelity not in ("kinematic", "dynamic"):
        raise UserError(f"--fidelity: {fidelity!r} is not kinematic or dynamic")
    if not (Path(mine) / "mine.json").is_file():
        raise UserError(f"--mine: {mine}: no mine.json there (make one with `minequad mine generate`)")
    spec = parse_turns(turns)
    from minequad.exploration import mission as mi

    cfg_path = config if config is not None else (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
    cfg = load_config(mi.MissionConfig, cfg_path, list(set_ or []))
    for name in ("minequad.robot", "minequad.planning.node", "minequad.backends.sim", "minequad.exploration"):
        logging.getLogger(name).setLevel(logging.WARNING)
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out)
    t0 = time.perf_counter()
    with console.status("loading the mine and the robot"):
        m = mi.build(Path(mine), time_limit, spec, fidelity, seed, cfg)
    rec = None if no_record else mi.Recorder(out / "recording.rrd")
    with sim_progress(console) as bar:
        task = bar.add_task("sim", total=duration, info="")

        def progress(t: float, m: mi.Mission) -> None:
            x, y, _, _ = m.trace.true[-1]
            wall = time.perf_counter() - t0
            bar.update(
                task,
                completed=t,
                description=f"{m.node.state_label:<10}",
                info=f"t={t:5.0f} s  ({x:6.1f}, {y:6.1f})  frontiers {len(m.node.frontiers_now)}  "
                f"turns {''.join(m.node.explorer.taken) or '-'}  rtf {t / max(wall, 1e-9):.2f}",
            )

        mi.run(m, duration, progress, rec, kill_mapper_at=kill_mapper_at)
        bar.update(task, completed=duration)
    rep = mi.report(m)
    path = mi.write_report(rep, out)
    keys = (
        "distance_m",
        "explored_length_m",
        "turns_requested",
        "turns_taken",
        "returned_to_base",
        "final_distance_to_start_m",
        "falls",
        "rtf",
    )
    console.print(json.dumps({k: rep[k] for k in keys}), highlight=False)
    console.print(
        f"[green]wrote[/] {path}" + ("" if rec is None else f", {out / 'recording.rrd'}"), highlight=False
    )
