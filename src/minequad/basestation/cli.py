"""``minequad basestation``: render the operator view of a basestation database to Rerun."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from minequad.errors import UserError

console = Console(stderr=True)


def open_basestation_db(db_dir: Path):
    """The basestation's store in a database directory (``<dir>/basestation.sqlite``, or the file)."""
    from minequad.db.store import Database

    p = Path(db_dir)
    path = p / "basestation.sqlite" if p.is_dir() else p
    if not path.is_file():
        raise UserError(f"--db: {db_dir}: no basestation.sqlite there (a team run writes it to OUT/db)")
    return Database(path, "basestation")


def command(
    db: Annotated[Path, typer.Option("--db", help="Database directory of a run (OUT/db) or a .sqlite.")],
    rrd: Annotated[Path, typer.Option("--rrd", help="Write the operator view to this .rrd.")],
    mine: Annotated[
        Path | None, typer.Option("--mine", help="Mine directory: ground truth to score.")
    ] = None,
    no_ack: Annotated[bool, typer.Option("--no-ack", help="Show without acking the reports.")] = False,
) -> None:
    """Global cloud, topological graphs, detections and statuses of every robot in the database."""
    import logging

    logging.getLogger("OpenGL").setLevel(logging.WARNING)  # its import-time INFO line is no news
    from minequad.basestation.render import Recorder
    from minequad.basestation.view import Basestation

    m = None
    if mine is not None:
        if not (Path(mine) / "mine.json").is_file():
            raise UserError(f"--mine: {mine}: no mine.json there")
        from minequad.worlds import load_mine

        m = load_mine(Path(mine))
    store = open_basestation_db(db)
    try:
        base = Basestation(store, None if m is None else m.meta)
        stamps = [
            r.stamp for t in store.tables() for r in store.list(table=t, feature="status", latest_only=True)
        ]
        snap = base.snapshot(max(stamps, default=0.0))
        if not no_ack:
            base.ack_shown(snap)
        rec = Recorder(rrd)
        if m is not None:
            rec.mine(m.meta, m.graph())
        rec.snapshot(snap, base)
        rec.close()
        print(json.dumps(snap.summary()))  # stdout: for scripts
        console.print(f"[green]wrote[/] {rrd}", highlight=False)
    finally:
        store.close()
