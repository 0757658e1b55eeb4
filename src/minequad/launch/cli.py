"""``minequad launch``: run the launch manager in the foreground, or check its config."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from minequad.config import load_config
from minequad.resources import config_path

app = typer.Typer(
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    help="The launch manager: start, watch and stop the robot's subsystems.",
)
console = Console(stderr=True)
DEFAULT_CONFIG = config_path("launch.yaml")

Config = Annotated[Path | None, typer.Option("--config", "-c", help="configs/launch.yaml or a copy of it.")]
Sets = Annotated[list[str] | None, typer.Option("--set", help="Override a setting, e.g. robot=robot2.")]


def _cfg(config: Path | None, overrides: list[str] | None):
    from minequad.launch.config import LaunchConfig

    path = config if config is not None else (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
    return load_config(LaunchConfig, path, list(overrides or []))


@app.command()
def check(config: Config = None, set_: Sets = None) -> None:
    """Validate the config and show what would run."""
    from minequad.launch.manager import _resolve

    cfg = _cfg(config, set_)
    t = Table(title=f"{cfg.robot}: {len(cfg.subsystems)} subsystems")
    for col in ("name", "command", "restart", "check", "autostart"):
        t.add_column(col)
    for s in cfg.subsystems:
        c = s.check
        checks = ", ".join(
            x
            for x in (
                f"tcp {c.tcp_host}:{c.tcp_port}" if c.tcp_port else "",
                f"heartbeat {c.heartbeat_file}" if c.heartbeat_file else "",
            )
            if x
        )
        argv = [a.replace("{robot}", cfg.robot) for a in s.command]
        t.add_row(s.name, " ".join([_resolve(argv[0]), *argv[1:]]), s.restart, checks or "alive",
                  str(s.autostart))
    Console().print(t)


@app.command()
def run(config: Config = None, set_: Sets = None) -> None:
    """Start every subsystem, supervise them and serve the operator link until SIGTERM or Ctrl-C."""
    from minequad.launch.manager import LaunchManager
    from minequad.operator.node import OperatorNode

    cfg = _cfg(config, set_)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, lambda *_: stop.set())
    manager = LaunchManager(cfg)
    node = None
    try:
        node = OperatorNode(cfg.robot, None, None, cfg.operator, launch=manager)
        manager.start_all()
        print(
            f"launch manager for {cfg.robot}: {len(cfg.subsystems)} subsystems; "
            f"operator link on {node.endpoint}; logs in {manager.log_dir}",
            flush=True,
        )
        node.serve(stop)
    finally:
        if node is not None:
            node.close()
        manager.close()
        print(f"launch manager for {cfg.robot}: stopped", flush=True)
