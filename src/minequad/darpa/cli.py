"""``minequad darpa``: serve a mine's command post surrogate; report to or query a command post."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Annotated

import typer

from minequad.errors import UserError, where

app = typer.Typer(
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    help="DARPA command post surrogate: serve the artifact report API for a mine.",
)

TokenFile = Annotated[Path, typer.Option("--token-file", help="File holding the bearer token.")]


def load_truth(mine: Path) -> list[tuple[str, list[float]]]:
    """The ground truth of ``mine/mine.json``: [(our type name, xyz)]; UserError naming the file."""
    from minequad.darpa import rules

    path = mine / "mine.json"
    if not mine.is_dir():
        raise UserError(f"--mine {mine}: no such directory")
    try:
        meta = json.loads(path.read_text())
    except OSError as e:
        raise UserError(f"{path}: cannot read it ({e.strerror or e}); "
                        "make one with `minequad mine generate`") from None
    except ValueError as e:
        line = getattr(e, "lineno", None)
        raise UserError(f"{where(path, line)}: invalid JSON") from None
    arts = meta.get("artifacts") if isinstance(meta, dict) else None
    if not isinstance(arts, list):
        raise UserError(f"{where(path, field='artifacts')}: expected a list")
    truth = []
    for i, a in enumerate(arts):
        typ, pos = (a.get("type"), a.get("position")) if isinstance(a, dict) else (None, None)
        if typ not in rules.DARPA_TYPES:
            raise UserError(f"{where(path, field=f'artifacts.{i}.type')}: unknown artifact type {typ!r}")
        if not (isinstance(pos, list) and len(pos) == 3
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in pos)):
            raise UserError(f"{where(path, field=f'artifacts.{i}.position')}: expected [x, y, z]")
        truth.append((typ, [float(v) for v in pos]))
    return truth


@app.command()
def serve(
    mine: Annotated[Path, typer.Option("--mine", help="Mine directory (its mine.json is the truth).")],
    token_file: TokenFile,
    host: Annotated[str, typer.Option(help="Address to bind.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port (0: any free one).")] = 8000,
    budget: Annotated[int | None, typer.Option(help="Reports allowed (default: 2 per artifact).")] = None,
    duration: Annotated[float | None, typer.Option(help="Run length, s (default 3600).")] = 3600.0,
    log: Annotated[Path | None, typer.Option("--log", help="Append each report to this JSONL file.")] = None,
) -> None:
    """Serve GET /api/status/ and POST /api/artifact_reports/ until Ctrl-C; the clock is wall time."""
    from minequad.darpa.client import read_token
    from minequad.darpa.post import CommandPost
    from minequad.darpa.server import serve as start

    truth = load_truth(mine)
    token = read_token(token_file)
    post = CommandPost(truth, budget=budget, duration_s=duration, log_path=log)
    try:
        server = start(post, token, host, port)
    except OSError as e:
        raise UserError(f"--host {host} --port {port}: cannot bind ({e.strerror or e})") from None
    typer.echo(f"command post for {mine} ({len(truth)} artifacts, {post.budget} reports): {server.url}")
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        s = post.status()
        typer.echo(f"final score {s['score']}/{len(truth)} with {post.reports} reports "
                   f"({s['remaining_reports']} left) at {s['run_clock']:.1f} s")


Url = Annotated[str, typer.Option("--url", help="Command post, e.g. http://127.0.0.1:8000.")]


@app.command()
def status(url: Url, token_file: TokenFile) -> None:
    """Print a command post's status as JSON."""
    from minequad.darpa.client import CommandPostClient, CommandPostError, read_token

    with CommandPostClient(url, read_token(token_file)) as c:
        try:
            typer.echo(json.dumps(c.status()))
        except CommandPostError as e:
            raise UserError(str(e)) from None


@app.command()
def report(
    url: Url,
    token_file: TokenFile,
    type: Annotated[str, typer.Option("--type", help="Artifact type, e.g. survivor or 'Cell Phone'.")],
    xyz: Annotated[str, typer.Option("--xyz", help="Position x,y,z in the mine frame, m.")],
) -> None:
    """Report one artifact and print the command post's answer as JSON."""
    from minequad.darpa import rules
    from minequad.darpa.client import CommandPostClient, CommandPostError, read_token

    try:
        rules.to_darpa(type)
    except ValueError as e:
        raise UserError(f"--type: {e}") from None
    try:
        pos = [float(v) for v in xyz.split(",")]
    except ValueError:
        pos = []
    if len(pos) != 3:
        raise UserError(f"--xyz {xyz}: expected three numbers x,y,z")
    with CommandPostClient(url, read_token(token_file)) as c:
        try:
            typer.echo(json.dumps(c.report(type, pos).raw))
        except CommandPostError as e:
            raise UserError(str(e)) from None
