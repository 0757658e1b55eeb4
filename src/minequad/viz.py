"""Rerun recordings: one helper so every subsystem writes .rrd files the same way."""

from __future__ import annotations

from pathlib import Path

import rerun as rr


def open_recording(app_id: str, rrd: Path | None, spawn: bool = False) -> rr.RecordingStream:
    """A recording stream that saves to ``rrd`` (headless) or spawns the viewer."""
    rec = rr.RecordingStream(application_id=app_id)
    if rrd is not None:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(rrd))
    elif spawn:
        rec.spawn()
    return rec
