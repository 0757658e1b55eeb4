"""The ``minequad`` command line.

Each subsystem owns a ``cli.py`` exposing either ``app`` (a typer.Typer group,
e.g. ``minequad mine generate``) or ``command`` (a single function, e.g.
``minequad walk``); they are registered here by name.
"""

from __future__ import annotations

import importlib
import logging
import sys

import typer
import typer.core
import typer.main
from rich.console import Console
from rich.markup import escape

from minequad.errors import UserError

app = typer.Typer(
    name="minequad",
    help="Autonomy stack and MuJoCo simulation for legged robots exploring underground mines.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

# name -> (module, help). Groups expose `app`, single commands expose `command`.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "mine": ("minequad.worlds.cli", "Generate, check and view mine worlds."),
    "db": ("minequad.db.cli", "Distributed database: serve, put, get, list, sync, keys."),
    "sensors": ("minequad.sensors.cli", "Walk a robot and record every sensor stream to Rerun."),
    "walk": ("minequad.robot.cli", "Walk a Vision 60 on a terrain or in a mine."),
    "explore": ("minequad.exploration.cli", "Run one robot end to end: explore a mine and return to base."),
    "map": ("minequad.mapping.cli", "Map a simulated traverse or recorded scans."),
    "plan": ("minequad.planning.cli", "One planning cycle at a pose in a mine, shown in Rerun."),
    "hardware": ("minequad.backends.hardware.cli", "The real robot: probe, record and replay its devices."),
    "team": ("minequad.team.cli", "Multi-robot mission with a basestation, headless."),
    "basestation": ("minequad.basestation.cli", "Render a basestation database's operator view to Rerun."),
    "operator": ("minequad.operator.cli", "Operator link: command robots and watch their telemetry (TCP)."),
    "launch": ("minequad.launch.cli", "Launch manager: run, supervise and check the robot's subsystems."),
    "artifacts": ("minequad.artifacts.cli", "Artifact detection: render a dataset, train ERFNet, detect."),
    "stack": ("minequad.stack.cli", "One robot's stack as one process, on the simulator or the robot."),
    "darpa": ("minequad.darpa.cli",
              "DARPA command post surrogate: serve the artifact report API for a mine."),
}

def sim_progress(console):
    """The progress bar of a simulated run: a description, the bar over simulated seconds, an ``info``
    field, the wall time elapsed and the time left at the pace so far."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                    TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=console)


def _load(name: str):
    """Import a sub-command's module on first use, so `minequad db ...` does not load MuJoCo."""
    module, help_text = SUBCOMMANDS[name]
    mod = importlib.import_module(module)
    if hasattr(mod, "app"):
        cmd = typer.main.get_command(mod.app)
    else:
        single = typer.Typer(pretty_exceptions_enable=False, add_completion=False)
        single.command(name=name, help=help_text)(mod.command)
        cmd = typer.main.get_command(single)
    cmd.name = name
    cmd.help = cmd.help or help_text
    return cmd


class _LazyGroup(typer.core.TyperGroup):
    def list_commands(self, ctx):
        return sorted(SUBCOMMANDS)

    def get_command(self, ctx, name):
        return _load(name) if name in SUBCOMMANDS else None

    def format_help(self, ctx, formatter):
        # Plain click help for the root: rich help would import every sub-command to list it.
        super(typer.core.TyperGroup, self).format_help(ctx, formatter)

    def format_commands(self, ctx, formatter):
        rows = [(name, SUBCOMMANDS[name][1]) for name in self.list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


app.info.cls = _LazyGroup


@app.callback()
def _root(verbose: bool = typer.Option(False, "--verbose", "-v", help="Debug logging.")) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    if not verbose:  # PyOpenGL's and absl's import-time INFO lines (MuJoCo's renderer), httpx's line
        for name in ("OpenGL", "absl", "httpx"):  # per request (the command post client) are no news
            logging.getLogger(name).setLevel(logging.WARNING)


def main() -> None:
    """Entry point: user errors print one red line and exit 2, never a traceback."""
    try:
        app()  # standalone: click reports usage errors itself (exit 2)
    except UserError as e:
        Console(stderr=True, soft_wrap=True).print(f"[bold red]error:[/] {escape(str(e))}", highlight=False)
        sys.exit(2)


if __name__ == "__main__":
    main()
