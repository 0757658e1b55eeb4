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
from minequad.errors import UserError

console = Console(stderr=True)


def command(
    mine: Annotated[Path, typer.Option("--mine", help="Mine directory (minequad mine generate).")],
    out: Annotated[
        Path, typer.Option("--out", help="Run directory: recording.rrd, report.json, config.yaml.")
    ],
    duration: Annotated[float, typer.Option("--duration", help="Simulated seconds at most.")] = 300.0,
    time_limit: Annotated[
        float, typer.Option("--time-limit", help="Mission time (s): the robot heads home when the way "
                            "back would outlast it (time_aware_return off: exploring time before returning).")
    ] = 120.0,
    turns: Annotated[str, typer.Option("--turns", help="Turn specification, e.g. L,R,R.")] = "",
    fidelity: Annotated[
        str | None, typer.Option("--fidelity", help="kinematic or dynamic (sim.fidelity).")
    ] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Sensor noise seed (sim.seed).")] = None,
    config: Annotated[Path | None, typer.Option("--config", help="Run config YAML (any sections).")] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override, e.g. sim.lidar.columns=512.")
    ] = None,
    no_record: Annotated[bool, typer.Option("--no-record", help="Skip the Rerun recording.")] = False,
) -> None:
    """Explore a mine (tunnel detection, turn spec, terrain planning, mapping) and come back."""
    from minequad.config import save_config
    from minequad.exploration.behaviour import parse_turns
    from minequad.runconfig import load_run_config

    if not duration > 0:
        raise UserError(f"--duration: must be positive, got {duration}")
    if not time_limit > 0:
        raise UserError(f"--time-limit: must be positive, got {time_limit}")
    if fidelity is not None and fidelity not in ("kinematic", "dynamic"):
        raise UserError(f"--fidelity: {fidelity!r} is not kinematic or dynamic")
    if not (Path(mine) / "mine.json").is_file():
        raise UserError(f"--mine: {mine}: no mine.json there (make one with `minequad mine generate`)")
    spec = parse_turns(turns)
    from minequad.exploration import mission as mi

    overrides = list(set_ or [])
    overrides += [f"sim.fidelity={fidelity}"] if fidelity is not None else []
    overrides += [f"sim.seed={seed}"] if seed is not None else []
    cfg = load_run_config("explore", config, overrides)
    for name in ("minequad.robot", "minequad.planning.node", "minequad.backends.sim", "minequad.exploration",
                 "minequad.stack"):
        logging.getLogger(name).setLevel(logging.WARNING)
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out)
    t0 = time.perf_counter()
    with console.status("loading the mine and the robot"):
        ex = mi.build(Path(mine), time_limit, spec, cfg)
    rec = None if no_record else mi.Recorder(out / "recording.rrd")
    try:
        with sim_progress(console) as bar:
            task = bar.add_task("sim", total=duration, info="")

            def progress(t: float, ex: mi.Explore) -> None:
                r = ex.robot
                x, y, _, _ = ex.trace.true[-1]
                wall = time.perf_counter() - t0
                node = r.exploration
                bar.update(
                    task,
                    completed=t,
                    description=f"{node.state_label:<10}",
                    info=f"t={t:5.0f} s  ({x:6.1f}, {y:6.1f})  frontiers {len(node.frontiers_now)}  "
                    f"turns {''.join(node.explorer.taken) or '-'}  rtf {t / max(wall, 1e-9):.2f}",
                )

            mi.run(ex, duration, progress, rec)
            bar.update(task, completed=duration)
        rep = mi.explore_report(ex)
    finally:
        ex.close()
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
