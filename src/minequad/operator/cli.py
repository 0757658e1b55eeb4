"""``minequad operator``: the basestation's commands to one robot, and a live view of every robot."""

from __future__ import annotations

import os
import secrets
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.live import Live
from rich.table import Table

from minequad.config import load_config
from minequad.errors import UserError
from minequad.resources import config_path

app = typer.Typer(
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    help="Command robots and watch their telemetry over the operator link (TCP).",
)
out = Console()
DEFAULT_CONFIG = config_path("operator.yaml")


class _Ctx:
    def __init__(
        self,
        config: Path | None,
        robot: str | None,
        endpoint: str | None,
        token_file: Path | None,
        timeout: float | None,
    ) -> None:
        from minequad.operator.config import OperatorFile

        path = config if config is not None else (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
        self.cfg = load_config(OperatorFile, path).basestation
        self.robot, self.endpoint = robot, endpoint
        self.token_file = str(token_file) if token_file is not None else self.cfg.token_file
        self.timeout = timeout if timeout is not None else self.cfg.timeout_s
        if not self.timeout > 0:
            raise UserError(f"--timeout: must be positive, got {timeout}")

    def token(self):
        from minequad.operator.protocol import load_token

        return load_token(token_file=self.token_file) if self.token_file else None

    def targets(self) -> dict[str, str]:
        """robot -> endpoint: --endpoint, else --robot from the config, else every configured robot."""
        if self.endpoint:
            return {self.robot or self.endpoint: self.endpoint}
        robots = self.cfg.robots
        if self.robot:
            if self.robot not in robots:
                known = ", ".join(robots) or "none configured"
                raise UserError(
                    f"--robot {self.robot!r}: not in basestation.robots ({known}); pass --endpoint"
                )
            return {self.robot: robots[self.robot]}
        if not robots:
            raise UserError(
                "give --endpoint HOST:PORT or --robot NAME (basestation.robots in configs/operator.yaml)"
            )
        return dict(robots)

    def one(self) -> str:
        t = self.targets()
        if len(t) > 1:
            raise UserError(f"several robots configured ({', '.join(t)}): pick one with --robot")
        return next(iter(t.values()))

    def client(self, endpoint: str | None = None):
        from minequad.operator.client import LinkError, OperatorClient

        try:
            return OperatorClient(endpoint or self.one(), self.token(), self.timeout)
        except LinkError as e:
            raise UserError(str(e)) from None


_ctx: _Ctx | None = None


@app.callback()
def _options(
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="configs/operator.yaml or a copy.")
    ] = None,
    robot: Annotated[
        str | None, typer.Option("--robot", "-r", help="Robot name in basestation.robots.")
    ] = None,
    endpoint: Annotated[
        str | None, typer.Option("--endpoint", "-e", help="HOST:PORT of a robot's link.")
    ] = None,
    token_file: Annotated[Path | None, typer.Option("--token-file", help="Shared token file.")] = None,
    timeout: Annotated[float | None, typer.Option("--timeout", help="Connect/reply timeout (s).")] = None,
) -> None:
    global _ctx
    _ctx = _Ctx(config, robot, endpoint, token_file, timeout)


def _call(method: str, *args, **kwargs):
    from minequad.operator.client import LinkError, OperatorError

    c = _ctx.client()
    try:
        return getattr(c, method)(*args, **kwargs)
    except OperatorError as e:
        named = f" (field {e.field})" if e.field and e.code != "refused" else ""
        raise UserError(f"{c.robot}: {e.message}{named}") from None
    except LinkError as e:
        raise UserError(str(e)) from None
    finally:
        c.close()


def _show_state(res: dict) -> None:
    tel = res.get("telemetry", res)
    lim = tel.get("time_limit_s")
    out.print(
        f"{tel.get('robot', '')}: {tel.get('state')}  elapsed {tel.get('elapsed_s', 0):.1f} s"
        f" / limit {lim:.0f} s  turns left {''.join(tel.get('turns_left', [])) or '-'}"
        if lim is not None
        else f"{tel.get('robot', '')}: no mission state on this endpoint (a launch-manager link)"
    )


@app.command()
def status() -> None:
    """The robot's state, elapsed time, limit, turns left, pose, mode and subsystems."""
    tel = _call("status")
    _show_state(tel)
    if "pose" in tel:
        p = tel["pose"]
        out.print(f"pose {p['position']} yaw {p['yaw']:+.2f}  (age {p['age_s']} s)")
    if "mode" in tel:
        out.print(f"mode {tel['mode']}  fallen {tel['fallen']}")
    for k, v in tel.get("subsystems", {}).items():
        out.print(f"  {k}: {v}")


def _turns(text: str | None) -> list[str] | None:
    from minequad.operator.protocol import ProtocolError, parse_turns

    if text is None:
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    try:
        return parse_turns(items, "--turns")
    except ProtocolError as e:
        raise UserError(f"--turns {text!r}: {e.message} (e.g. --turns L,R,R)") from None


def _positive(v: float | None, flag: str) -> float | None:
    if v is not None and not (v > 0 and v < float("inf")):
        raise UserError(f"{flag}: must be a positive number of seconds, got {v}")
    return v


@app.command()
def go(
    time_limit: Annotated[
        float | None, typer.Option("--time-limit", help="Exploration time limit (s).")
    ] = None,
    turns: Annotated[str | None, typer.Option("--turns", help="Turn specification, e.g. L,R,R.")] = None,
) -> None:
    """Leave START and explore (optionally setting the time limit and turns first)."""
    _show_state(_call("go", _positive(time_limit, "--time-limit"), _turns(turns)))


@app.command(name="stop")
def stop_(
    name: Annotated[str | None, typer.Argument(help="A subsystem to stop (none: STOP the robot).")] = None,
) -> None:
    """STOP the robot (stand still), or stop one subsystem by NAME."""
    if name is None:
        _show_state(_call("stop"))
    else:
        _show_subsystem(_call("stop_subsystem", name, timeout=_ctx.timeout + 60))


@app.command()
def estop() -> None:
    """ESTOP: sit the robot down."""
    _show_state(_call("estop"))


@app.command()
def resume() -> None:
    """Leave STOP/ESTOP for the state they interrupted."""
    _show_state(_call("resume"))


@app.command()
def limit(seconds: Annotated[float, typer.Argument(help="New exploration time limit (s).")]) -> None:
    """Change the time limit (in START, or later while in contact)."""
    _show_state(_call("set_time_limit", _positive(seconds, "SECONDS")))


@app.command(name="turns")
def turns_(spec: Annotated[str, typer.Argument(help="Turn specification, e.g. L,R,R.")]) -> None:
    """Set the turn specification (in START)."""
    _show_state(_call("set_turns", _turns(spec)))


@app.command()
def rtb() -> None:
    """Return to base now (from EXPLORE)."""
    _show_state(_call("return_to_base"))


def _show_subsystem(s: dict) -> None:
    out.print(
        f"{s['name']}: {s['state']}  pid {s['pid']}  restarts {s['restarts']}"
        + (f"  ({s['last_error']})" if s.get("last_error") else "")
    )


@app.command()
def subsystems() -> None:
    """The launch manager's subsystems: state, pid, restarts, uptime, last log line."""
    t = Table()
    for col in ("name", "state", "pid", "restarts", "uptime", "last exit", "last line"):
        t.add_column(col)
    for s in _call("subsystems"):
        t.add_row(
            s["name"],
            s["state"],
            str(s["pid"] or "-"),
            str(s["restarts"]),
            f"{s['uptime_s']:.0f} s",
            s.get("last_exit") or "-",
            (s["tail"][-1] if s["tail"] else "")[:60],
        )
    out.print(t)


@app.command()
def start(name: Annotated[str, typer.Argument(help="Subsystem name.")]) -> None:
    """Start one subsystem."""
    _show_subsystem(_call("start_subsystem", name))


@app.command()
def restart(name: Annotated[str, typer.Argument(help="Subsystem name.")]) -> None:
    """Restart one subsystem (stop, then start)."""
    _show_subsystem(_call("restart_subsystem", name, timeout=_ctx.timeout + 60))


def _row(t: Table, robot: str, tel: dict | None, why: str, age: float | None) -> None:
    if tel is None:
        t.add_row(robot, f"[red]{why}[/]", *[""] * 7)
        return
    link = tel.get("link", {})
    lim, el = tel.get("time_limit_s"), tel.get("elapsed_s")
    pose = tel.get("pose")
    subs = tel.get("subsystems", {})
    bad = [k for k, v in subs.items() if v not in ("running",)]
    t.add_row(
        robot,
        tel.get("label", tel.get("state", "-")),
        "-" if lim is None else f"{el:.0f} / {lim:.0f} s",
        "".join(tel.get("turns_left", [])) or "-",
        "-" if pose is None else f"{pose['position'][0]:.1f}, {pose['position'][1]:.1f}",
        f"{tel.get('mode', '-')}{' FALLEN' if tel.get('fallen') else ''}",
        "-"
        if not link
        else f"{link.get('rssi_dbm', 0):.0f} dBm"
        if link.get("connected")
        else "[red]down[/]",
        "-"
        if not subs
        else ("ok" if not bad else "[yellow]" + ", ".join(f"{k} {subs[k]}" for k in bad) + "[/]"),
        f"{age:.1f} s" if age is not None else "-",
    )


@app.command()
def watch(
    count: Annotated[int, typer.Option("--count", help="Refreshes before exiting (0: until Ctrl-C).")] = 0,
) -> None:
    """A live table of every robot's telemetry (reconnecting to robots that drop out)."""
    from minequad.operator.client import LinkError, OperatorClient

    targets = _ctx.targets()
    token = _ctx.token()
    clients: dict[str, OperatorClient | None] = dict.fromkeys(targets)
    last: dict[str, tuple[dict, float]] = {}
    why: dict[str, str] = dict.fromkeys(targets, "connecting")
    names: dict[str, str] = {r: r for r in targets}  # the robot's own name once connected
    period = 1.0 / _ctx.cfg.watch_hz
    n = 0

    def table() -> Table:
        t = Table(title="minequad robots")
        for col in (
            "robot",
            "state",
            "elapsed / limit",
            "turns",
            "x, y",
            "mode",
            "link",
            "subsystems",
            "age",
        ):
            t.add_column(col)
        now = time.monotonic()
        for r in targets:
            tel, at = last.get(r, (None, None))
            _row(t, names[r], tel, why[r], None if at is None else now - at)
        return t

    try:
        with Live(table(), console=out, auto_refresh=False) as live:
            while True:
                for r, ep in targets.items():
                    c = clients[r]
                    if c is None:
                        try:
                            c = clients[r] = OperatorClient(ep, token, _ctx.timeout)
                            c.subscribe(_ctx.cfg.watch_hz)
                            why[r] = "connected"
                            names[r] = c.robot or r
                        except (LinkError, OSError) as e:
                            why[r] = str(e).split(": ", 1)[-1]
                            continue
                    got = c.poll_telemetry()
                    if got:
                        last[r] = (got[-1], time.monotonic())
                    if c.closed:
                        why[r] = c.closed
                        clients[r] = None
                        last.pop(r, None)
                live.update(table(), refresh=True)
                n += 1
                if count and n >= count:
                    break
                time.sleep(period)
    except KeyboardInterrupt:
        pass
    finally:
        for c in clients.values():
            if c is not None:
                c.close()


@app.command()
def token(
    out_: Annotated[Path, typer.Option("--out", help="Token file to write (mode 0600).")] = Path(
        "out/keys/operator.token"
    ),
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing token file.")] = False,
) -> None:
    """Make a shared token: copy the same file to the basestation and every robot."""
    if out_.exists() and not force:
        raise UserError(
            f"--out {out_}: exists (pass --force to replace it; every robot then needs the new one)"
        )
    out_.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(out_, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    out.print(f"wrote {out_} (set token_file to it on the basestation and the robots)")
