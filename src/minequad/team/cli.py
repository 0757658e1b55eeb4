"""``minequad team``: a headless multi-robot mission with a basestation, on simulated time."""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from minequad.cli import sim_progress
from minequad.config import parse_floats
from minequad.errors import UserError

console = Console(stderr=True)


def parse_team_turns(text: str, n: int) -> list[list[str]]:
    """ "L,R;R,L;" -> one turn specification per robot (``;`` between robots, empty = none)."""
    from minequad.exploration.behaviour import parse_turns

    groups = text.split(";")
    if len(groups) != n:
        raise UserError(
            f"--turns {text!r}: {len(groups)} specifications for {n} robots "
            f"(one per robot, separated by ';', e.g. \"L,R;R,L;\")"
        )
    out = []
    for i, g in enumerate(groups):
        try:
            out.append(parse_turns(g))
        except UserError as e:
            raise UserError(f"--turns: robot {i + 1}: {e}") from None
    return out


def apply_cli(cfg, n: int, turns: str | None, time_limits: str | None, start_delays: str | None):
    """The config's deployments for ``n`` robots with the CLI's per-robot lists laid over them."""
    from minequad.team.mission import deployments

    deps = [d.model_copy() for d in deployments(cfg, n)]
    if turns is not None:
        for d, t in zip(deps, parse_team_turns(turns, n), strict=True):
            d.turns = t
    for flag, text, attr in (
        ("--time-limits", time_limits, "time_limit_s"),
        ("--start-delays", start_delays, "start_delay_s"),
    ):
        if text is None:
            continue
        vals = parse_floats(text, n, flag, "one per robot")
        for i, (d, v) in enumerate(zip(deps, vals, strict=True)):
            if v < 0 or (attr == "time_limit_s" and v == 0):
                need = "positive" if attr == "time_limit_s" else "non-negative"
                raise UserError(f"{flag}: robot {i + 1}: {v:g} must be {need}")
            setattr(d, attr, v)
    return cfg.model_copy(update={"team": cfg.team.model_copy(update={"robots": deps})})


def command(
    mine: Annotated[Path, typer.Option("--mine", help="Mine directory (minequad mine generate).")],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", help="Run directory: report.json, config.yaml, db/, keys/ (default out/team/<time>)."
        ),
    ] = None,
    robots: Annotated[
        int | None, typer.Option("--robots", help="Number of robots (default: the config's).")
    ] = None,
    duration: Annotated[float, typer.Option("--duration", help="Simulated seconds at most.")] = 300.0,
    turns: Annotated[
        str | None, typer.Option("--turns", help='Per robot, ";"-separated: "L,R;R,L;".')
    ] = None,
    time_limits: Annotated[
        str | None, typer.Option("--time-limits", help="Per robot (s): 240,200,160.")
    ] = None,
    start_delays: Annotated[
        str | None, typer.Option("--start-delays", help="Per robot (s): 0,30,60.")
    ] = None,
    rrd: Annotated[Path | None, typer.Option("--rrd", help="Write the operator view to this .rrd.")] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="Run config YAML (any sections), over configs/team.yaml.")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override, e.g. artifacts=true, sim.lidar.columns=512.")
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option("--workers", help="Robot worker processes: one per robot (default); fewer: robots "
                                       "share them; 0: every robot in this process. Same run either way."),
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option("--ray", help="Run the robots as actors on the Ray cluster at this address (auto: "
                                   "this machine's cluster, local: start one here; pip install "
                                   "'minequad\\[cluster]').", metavar="ADDRESS"),
    ] = None,
    darpa: Annotated[
        str | None,
        typer.Option("--darpa", help="Report to the command post at this URL (default: DARPA's surrogate on "
                                     "loopback, scored against the mine).", metavar="URL"),
    ] = None,
    darpa_token_file: Annotated[
        Path | None,
        typer.Option("--darpa-token-file", help="The command post's bearer token (with --darpa)."),
    ] = None,
) -> None:
    """Deploy robots one by one into a mine; their databases sync to the basestation over the radio, and
    the basestation reports artifacts to a DARPA command post."""
    if not duration > 0:
        raise UserError(f"--duration: must be positive, got {duration}")
    if robots is not None and not 1 <= robots <= 8:
        raise UserError(f"--robots: between 1 and 8, got {robots}")
    if not (Path(mine) / "mine.json").is_file():
        raise UserError(f"--mine: {mine}: no mine.json there (make one with `minequad mine generate`)")
    if out is None:
        out = Path("out/team") / time.strftime("%Y%m%d-%H%M%S")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a directory")
    for sub in ("db", "keys"):
        if (out / sub).exists():
            raise UserError(f"--out: {out / sub} exists (an earlier run); choose a new run directory")
    from minequad.config import save_config
    from minequad.runconfig import load_run_config
    from minequad.team import mission as tm

    cfg = load_run_config("team", config, list(set_ or []))
    n = robots or len(cfg.team.robots)
    cfg = apply_cli(cfg, n, turns, time_limits, start_delays)
    if darpa is not None or darpa_token_file is not None:
        if darpa is None or darpa_token_file is None:
            raise UserError("--darpa and --darpa-token-file go together "
                            "(the command post's URL and its token)")
        pc = cfg.basestation.command_post.model_copy(update={"url": darpa, "token_file": darpa_token_file})
        cfg = cfg.model_copy(update={"basestation": cfg.basestation.model_copy(update={"command_post": pc})})
    for name in (
        "minequad.robot",
        "minequad.planning.node",
        "minequad.backends.sim",
        "minequad.exploration",
        "minequad.db",
        "minequad.mapping",
        "minequad.stack",
    ):
        logging.getLogger(name).setLevel(logging.WARNING)
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out)
    rec = None
    if rrd is not None:
        from minequad.basestation.render import Recorder

        rec = Recorder(rrd)
    with console.status(f"loading the mine and {n} robots"):
        team = tm.build(Path(mine), cfg, out, n, rec, workers=workers, ray=ray, run_s=duration)
    stop = threading.Event()

    def interrupt(signum, frame):  # the first Ctrl-C ends the run with its report; a second one aborts
        stop.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)
        console.print("[yellow]interrupted[/]: finishing the step, flushing and writing the report "
                      "(Ctrl-C again to abort)")

    previous = signal.signal(signal.SIGINT, interrupt)
    try:
        with sim_progress(console) as bar:
            task = bar.add_task("sim", total=duration, info="")

            logged = [0.0]

            def progress(t: float, team: tm.Team) -> None:
                snap = team.base.snapshot.summary() if team.base.snapshot else None
                kf = sum(v["keyframes"] for v in snap["robots"].values()) if snap else 0
                clusters = snap["reports"] if snap else 0
                m = team.base.reports
                posted = "" if m is None else f" posted {m.budget - m.left}/{m.budget} score {m.score}"
                states = " ".join(f"{r.name[5:]}:{(r.state or '-')[:4]}" for r in team.robots)
                wall = max(time.perf_counter() - t_run, 1e-9)
                info = f"{states}  base: {kf} keyframes {clusters} clusters{posted}  rtf {t / wall:.2f}"
                bar.update(task, completed=t, description=f"t={t:5.0f} s", info=info)
                if not console.is_terminal and wall - logged[0] >= 60.0:  # a log file: a line a minute
                    logged[0] = wall
                    eta = (duration - t) * wall / max(t, 1e-9)
                    console.print(f"t={t:.0f}/{duration:.0f} s  {info}  wall {wall / 60:.1f} min  "
                                  f"ETA {eta / 60:.0f} min", highlight=False)

            t_run = time.perf_counter()
            tm.run(team, duration, progress, stop)
            bar.update(task, completed=team.sim_s)
        rep = tm.report(team)
        if stop.is_set():
            rep["interrupted_at_s"] = rep["sim_s"]
    finally:
        signal.signal(signal.SIGINT, previous)
        team.close()
    (out / "report.json").write_text(json.dumps(rep, indent=1, default=float))
    base = rep["basestation"] or {}
    short = {
        "explored_union_m": rep["explored_union_m"],
        "redundancy": rep["redundancy"],
        "keyframes_delivered": rep["keyframes_delivered"],
        "score": rep["score"],
        "reports_submitted": rep["reports_submitted"],
        "budget": rep["budget"],
        "precision": rep.get("precision"),
        "clusters": base.get("reports", 0),
        "robots": {
            k: {
                "distance_m": v["distance_m"],
                "explored_length_m": v["explored_length_m"],
                "falls": v["falls"],
                "turns_taken": v["turns_taken"],
            }
            for k, v in rep["robots"].items()
        },
        "sim_s": rep["sim_s"],
        "rtf": rep["rtf"],
        "workers": rep["workers"],
    }
    console.print(json.dumps(short), highlight=False)
    for sub in (rep.get("report_manager") or {}).get("submissions", []):
        x, y, z = sub["position"]
        console.print(f"  report at {sub['stamp']:.0f} s: {sub['type']} ({x:.1f}, {y:.1f}, {z:.1f}) "
                      f"confidence {sub['confidence']:.2f}: "
                      f"{'scored' if sub['scored'] else sub['status'] or 'no point'}",
                      highlight=False)
    console.print(
        f"[green]wrote[/] {out / 'report.json'}" + ("" if rrd is None else f", {rrd}"), highlight=False
    )
