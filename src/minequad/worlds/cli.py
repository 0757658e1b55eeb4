"""``minequad mine generate | check | view``."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Annotated

import pydantic
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from minequad.config import load_config, save_config
from minequad.errors import UserError
from minequad.resources import config_path
from minequad.worlds.mine import MAX_SEED, MIN_LENGTH_M, MineConfig, load_preset, write_mine
from minequad.worlds.mine import generate as gen
from minequad.worlds.topology import (
    MAX_ARTIFACTS,
    MAX_DRIFTS,
    MAX_POSITION_M,
    MAX_TOTAL_LENGTH_M,
    read_artifacts,
    read_edgelist,
)

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
console = Console(stderr=True)
DEFAULT_CONFIG = config_path("mine.yaml")
SEED_RANGE = f"an integer from 0 to {MAX_SEED}"
LENGTH_RANGE = f"more than {MIN_LENGTH_M:.0f} and at most {MAX_TOTAL_LENGTH_M:.0f} m"


def _set_flag(cfg, name: str, value, flag: str, allowed: str) -> None:
    """Apply a flag to the config; a bad value is blamed on the flag the user typed."""
    try:
        setattr(cfg, name, value)  # validated: BaseConfig has validate_assignment
    except pydantic.ValidationError:
        shown = f"{value:g}" if isinstance(value, float) else value
        raise UserError(f"{flag} {shown}: must be {allowed}") from None


def _check_out(out: Path) -> None:
    """Refuse an output location that cannot become a directory of ours, before any work; create nothing."""
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a directory")
    base = out
    while not base.exists():
        base = base.parent
    if not base.is_dir():
        raise UserError(f"--out {out}: {base} is a file, not a directory")
    try:  # the one sure test of writability (root passes os.access everywhere): a directory made and removed
        Path(tempfile.mkdtemp(prefix=".minequad-", dir=base)).rmdir()
    except OSError as e:
        raise UserError(f"--out {out}: cannot write in {base}: {e.strerror}") from None


@app.command()
def generate(
    out: Annotated[Path, typer.Option("--out", help="Directory for mine.json, mesh.npz and world.xml.")],
    seed: Annotated[int | None, typer.Option("--seed", help=f"Random seed, {SEED_RANGE} (default from the "
                                                         "config).")] = None,
    topology: Annotated[Path | None, typer.Option(
        "--topology", help=f"Edge list CSV (FROM,TO,LENGTH,NOTES), UTF-8; at most {MAX_DRIFTS} drifts, "
        f"{MAX_TOTAL_LENGTH_M:.0f} m in total.")] = None,
    artifacts: Annotated[Path | None, typer.Option(
        "--artifacts", help=f"DARPA artifact list YAML, UTF-8; at most {MAX_ARTIFACTS} artifacts, within "
        f"{MAX_POSITION_M:.0f} m of the course origin.")] = None,
    length_m: Annotated[float | None, typer.Option("--length-m", help=f"Random mine total length, "
                                                                   f"{LENGTH_RANGE}.")] = None,
    preset: Annotated[str | None, typer.Option("--preset", help="assets/mines/presets/NAME.yaml")]
    = None,
    config: Annotated[Path | None, typer.Option("--config", help="Config (default configs/mine.yaml).")]
    = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Config override key=value (repeatable).")]
    = None,
) -> None:
    """Generate a mine: random (--length-m) or laid out from an edge list (--topology / --preset)."""
    cfg_path = config if config is not None else (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
    overrides = []
    if preset is not None:
        p_topo, p_arts, p_cfg = load_preset(preset)
        topology = topology or p_topo
        artifacts = artifacts or p_arts
        overrides += [f"{k}={json.dumps(v)}" for k, v in p_cfg.items()]
    overrides += list(set_ or [])
    cfg = load_config(MineConfig, cfg_path, overrides)
    # the flags win over --set and the config file
    if seed is not None:
        _set_flag(cfg, "seed", seed, "--seed", SEED_RANGE)
    if length_m is not None:
        _set_flag(cfg, "length_m", length_m, "--length-m", LENGTH_RANGE)
    for p, flag in ((topology, "--topology"), (artifacts, "--artifacts")):
        if p is not None and not Path(p).is_file():
            raise UserError(f"{flag}: {p}: no such file")
    # read the inputs now, so a mistake in them is one line, not one after a progress bar
    if topology is not None:
        read_edgelist(topology)
    if artifacts is not None:
        read_artifacts(artifacts)
    _check_out(out)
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
        try:
            write_mine(built, out)
            save_config(cfg, out, "mine_config.yaml")
        except OSError as e:  # checked above, but the place can still change (or fill up) meanwhile
            raise UserError(f"--out {out}: cannot write: {e.strerror or e}") from None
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
            console.print(f"[red]problem:[/] {escape(p)}", highlight=False, soft_wrap=True)  # one line each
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
