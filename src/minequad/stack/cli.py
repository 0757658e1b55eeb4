"""``minequad stack run``: one robot's stack as one process, on the simulator or the real robot."""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path
from typing import Annotated, Literal

import typer

from minequad.errors import UserError

app = typer.Typer(
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    help="One robot's stack (mapping, planning, exploration, artifacts, database writers, operator link).",
)


@app.callback()
def _group() -> None:
    """One robot's stack as one process, on the simulator or the real robot."""


@app.command()
def run(
    backend: Annotated[Literal["sim", "hardware"], typer.Option(help="sim or hardware.")] = "sim",
    mine: Annotated[Path | None, typer.Option(help="sim: a mine from `minequad mine generate`.")] = None,
    terrain: Annotated[str | None, typer.Option(help="sim: a test terrain instead of a mine.")] = None,
    robot: Annotated[str | None, typer.Option(help="The robot's name (default: the config's).")] = None,
    duration: Annotated[float | None, typer.Option(help="Seconds to run (default: until SIGTERM).")] = None,
    realtime: Annotated[bool, typer.Option(help="sim: pace the simulation to wall time.")] = False,
    hardware_config: Annotated[Path | None, typer.Option(help="hardware: configs/hardware.yaml.")] = None,
    db: Annotated[Path | None, typer.Option(help="The stack's SQLite store (default: store.path).")] = None,
    keys: Annotated[Path | None, typer.Option(help="The robot's CurveZMQ keys dir (store.keys_dir).")] = None,
    db_server: Annotated[str | None, typer.Option(help="Forward rows to this `db serve` endpoint.")] = None,
    operator_bind: Annotated[str | None, typer.Option(help="host:port of the operator link.")] = None,
    operator_token_file: Annotated[str | None, typer.Option(help="Shared operator token file.")] = None,
    config: Annotated[
        Path | None,
        typer.Option("--config", "-c", help="Run config YAML (any sections), over configs/stack.yaml."),
    ] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a setting (key=value).")] = None,
    hw_set: Annotated[list[str] | None, typer.Option("--hw-set", help="Override a hardware setting.")] = None,
) -> None:
    """Run until --duration or SIGTERM/SIGINT; the store is flushed and closed either way."""
    from minequad.config import save_config
    from minequad.runconfig import load_run_config
    from minequad.stack import loop
    from minequad.stack.robot import sim_backend
    from minequad.stack.stack import RobotStack

    overrides = list(set_ or [])
    for key, val in (("stack.robot", robot), ("operator.bind", operator_bind),
                     ("operator.token_file", operator_token_file), ("database.store.server", db_server)):
        if val is not None:
            overrides.append(f"{key}={val}")
    cfg = load_run_config("stack", config, overrides)
    if backend == "sim" and (mine is None) == (terrain is None):
        raise UserError("--backend sim: give exactly one of --mine DIR or --terrain KIND")
    if backend == "hardware" and (mine is not None or terrain is not None or realtime):
        raise UserError("--backend hardware: --mine, --terrain and --realtime are for the simulator")
    # From here on SIGTERM (the launch manager's stop) and SIGINT end the run loop, not the process.
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    extra: dict = {}
    if backend == "sim":
        from minequad.worlds import load_mine

        be = sim_backend(cfg, [cfg.stack.robot], None if mine is None else load_mine(mine), terrain)
    else:
        from minequad.backends.hardware import HardwareBackend

        # Perception-only nodes cope without the streams that have no driver (T265, pico flexx):
        # warn, do not stop (a later --hw-set missing_streams=error still wins).
        hw = ["missing_streams=warn", f"robot={cfg.stack.robot}", *(hw_set or [])]
        be = HardwareBackend.from_config(hardware_config, hw)
        extra["hardware"] = be.cfg
    try:
        stack = RobotStack(be, cfg, db, keys)
    except BaseException:
        be.close()
        raise
    # the config it ran with, every section, next to its store
    store = Path(db) if db is not None else Path(cfg.database.store.path.format(robot=cfg.stack.robot))
    save_config(cfg, store.parent, f"{store.stem}.config.yaml", extra)
    s = stack.summary()
    print(f"stack {cfg.stack.robot} on {backend}: operator link on {stack.operator.endpoint}; "
          f"{'; '.join(s['notes'])}", flush=True)
    t = 0.0
    try:
        t = loop.run(stack.executor, [stack.nodes], duration, cfg.stack.step_s, stop=stop, realtime=realtime)
    finally:
        summary = stack.summary()
        stack.close()
        summary["t"] = round(t, 3)
        summary["stopped"] = "signal" if stop.is_set() else "duration"
        print(json.dumps(summary), flush=True)
