"""``minequad mine generate | check | view``."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from minequad.config import load_config, save_config
from minequad.errors import UserError
from minequad.resources import config_path

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
console = Console(stderr=True)
DEFAULT_CONFIG = config_path("mine.yaml")


@app.command()
def generate(
    out: Annotated[Path, typer.Option("--out", help="Directory for mine.json, mesh.npz and world.xml.")],
    seed: Annotated[int | None, typer.Option("--seed", help="Random seed (default from the config).")] = None,
    topology: Annotated[Path | None, typer.Option("--topology", help="Edge list CSV (FROM,TO,LENGTH,NOTES).")]
    = None,
    artifacts: Annotated[Path | None, typer.Option("--artifacts", help="DARPA artifact list YAML.")] = None,
    length_m: Annotated[float | None, typer.Option("--length-m", help="Random mine total length (m).")]
    = None,
    preset: Annotated[str | None, typer.Option("--preset", help="assets/mines/presets/NAME.yaml")]
    = None,
    config: Annotated[Path | None, typer.Option("--config", help="Config (default configs/mine.yaml).")]
    = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Config override key=value (repeatable).")]
    = None,
) -> None:
    """Generate a mine: random (--length-m) or laid out from an edge list (--topology / --preset)."""
    from minequad.worlds.mine import MineConfig, load_preset, write_mine
    from minequad.worlds.mine import generate as gen

    cfg_path = config if config is not None else (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
    overrides = []
    if preset is not None:
        p_topo, p_arts, p_cfg = load_preset(preset)
        topology = topology or p_topo
        artifacts = artifacts or p_arts
        overrides += [f"{k}={json.dumps(v)}" for k, v in p_cfg.items()]
    overrides += list(set_ or [])
    if seed is not None:
        overrides.append(f"seed={seed}")
    if length_m is not None:
        overrides.append(f"length_m={length_m}")
    cfg = load_config(MineConfig, cfg_path, overrides)
    for p, flag in ((topology, "--topology"), (artifacts, "--artifacts")):
        if p is not None and not Path(p).is_file():
            raise UserError(f"{flag}: {p}: no such file")
    t0 = time.perf_counter()
    with Progress(TextColumn("{task.description:<12}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), console=console, transient=False) as bar:
        tasks: dict[str, int] = {}

        def tick(stage: str, frac: float) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=1.0)
            bar.update(tasks[stage], completed=frac)

        built = gen(cfg, topology, artifacts, progress=tick)
        tick("write", 0.0)
        write_mine(built, out)
        save_config(cfg, out, "mine_config.yaml")
        tick("write", 1.0)
    m = built.meta
    err = m["layout"]["edge_length_error"]
    nconf = len(m["layout"]["clearance_conflicts"])
    console.print(f"[green]wrote[/] {out}: {len(m['nodes'])} nodes, {len(m['edges'])} drifts, "
                  f"{m['total_length_m']:.0f} m, {len(built.faces)} triangles, "
                  f"{len(m['artifacts'])} artifacts, length error p50 {100 * err['p50']:.1f} % "
                  f"p90 {100 * err['p90']:.1f} % max {100 * err['max']:.1f} %, {nconf} clearance conflicts "
                  f"({time.perf_counter() - t0:.1f} s)", highlight=False)


@app.command()
def check(mine_dir: Annotated[Path, typer.Argument(help="A mine directory.")]) -> None:
    """Check a mine: closed tunnels, artifacts inside drifts and reachable, MuJoCo world compiles."""
    from minequad.worlds.check import check_mine

    problems = check_mine(mine_dir)
    if problems:
        for p in problems:
            console.print(f"[red]problem:[/] {p}", highlight=False)
        raise typer.Exit(1)
    console.print(f"[green]ok[/] {mine_dir}")


@app.command()
def view(mine_dir: Annotated[Path, typer.Argument(help="A mine directory.")],
         rrd: Annotated[Path | None, typer.Option("--rrd", help="Write a .rrd file, no viewer.")]
         = None) -> None:
    """Show the mesh (by material), topology, floor types and artifacts in Rerun."""
    from minequad.worlds.view import log_mine

    path = log_mine(mine_dir, rrd)
    if path is not None:
        console.print(f"[green]wrote[/] {path}")
