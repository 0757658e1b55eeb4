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
from rich.console import Console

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
}

for _name, (_module, _help) in SUBCOMMANDS.items():
    _mod = importlib.import_module(_module)
    if hasattr(_mod, "app"):
        app.add_typer(_mod.app, name=_name, help=_help)
    else:
        app.command(name=_name, help=_help)(_mod.command)


@app.callback()
def _root(verbose: bool = typer.Option(False, "--verbose", "-v", help="Debug logging.")) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")


def main() -> None:
    """Entry point: user errors print one red line and exit 2, never a traceback."""
    try:
        app(standalone_mode=False)
    except UserError as e:
        Console(stderr=True).print(f"[bold red]error:[/] {e}", highlight=False, markup=True)
        sys.exit(2)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.Abort:
        Console(stderr=True).print("aborted")
        sys.exit(130)
    except Exception as e:  # click usage errors arrive here in non-standalone mode
        import click

        if isinstance(e, click.ClickException):
            e.show()
            sys.exit(e.exit_code)
        raise


if __name__ == "__main__":
    main()
