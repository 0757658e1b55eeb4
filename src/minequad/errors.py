"""Errors a user can cause (bad file, bad flag): printed as one line by the CLI."""

from __future__ import annotations


class UserError(Exception):
    """Bad input from a user. The message names the file, line and field when it can.

    The CLI prints it without a traceback and exits with status 2.
    """


def where(path: object, line: int | None = None, field: str | None = None) -> str:
    """Format a location prefix such as ``mine.csv:12: LENGTH``."""
    out = str(path)
    if line is not None:
        out += f":{line}"
    if field:
        out += f": {field}"
    return out
