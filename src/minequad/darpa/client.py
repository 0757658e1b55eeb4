"""The basestation's end of the command post: report artifacts and read the run's status over HTTP.

Every failure (refusal, HTTP error, no connection, a reply that is not JSON) is a
``CommandPostError`` naming the URL and what went wrong, so a caller handles one exception type.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import httpx

from minequad.darpa import rules
from minequad.errors import UserError


class CommandPostError(Exception):
    """``status``: the HTTP status (None: no answer); ``detail``: what the server or transport said."""

    def __init__(self, url: str, status: int | None, detail: str) -> None:
        where = f"HTTP {status}" if status is not None else "no answer"
        super().__init__(f"command post {url}: {where}: {detail}")
        self.url, self.status, self.detail = url, status, detail


@dataclass(frozen=True)
class ReportResult:
    scored: bool
    score_change: int
    remaining: int | None  # reports left; None when the server does not say (DARPA's does not)
    run_clock: float
    raw: dict


def read_token(path: str | Path) -> str:
    """The bearer token in ``path`` (surrounding whitespace dropped)."""
    p = Path(path)
    try:
        token = p.read_text().strip()
    except OSError as e:
        raise UserError(f"{p}: cannot read the token file ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise UserError(f"{p}: the token file is not text") from None
    if not token:
        raise UserError(f"{p}: the token file is empty")
    return token


class CommandPostClient:
    def __init__(self, url: str, token: str, timeout_s: float = 5.0) -> None:
        self.url = url.rstrip("/")
        self._http = httpx.Client(base_url=self.url, timeout=timeout_s,
                                  headers={"Authorization": f"Bearer {token}"})

    def status(self) -> dict:
        """The run's status: ``score``, ``remaining_reports``, ``current_team``, ``run_clock``."""
        return self._request("GET", "/api/status/")

    def report(self, type: str, xyz) -> ReportResult:
        """Report an artifact of ``type`` (our class name or a DARPA type string) at ``xyz``."""
        x, y, z = (float(v) for v in xyz)
        raw = self._request("POST", "/api/artifact_reports/",
                            json={"x": x, "y": y, "z": z, "type": rules.to_darpa(type)})
        try:
            change = int(raw["score_change"])
            clock = float(raw["run_clock"])
        except (KeyError, TypeError, ValueError) as e:
            raise CommandPostError(self.url + "/api/artifact_reports/", 201,
                                   f"the reply lacks a field: {e}") from None
        remaining = raw.get("remaining_reports")
        return ReportResult(change > 0, change, int(remaining) if remaining is not None else None,
                            clock, raw)

    def _request(self, method: str, path: str, **kw) -> dict:
        url = self.url + path
        try:
            r = self._http.request(method, path, **kw)
        except httpx.HTTPError as e:  # refused, timed out, reset ...
            raise CommandPostError(url, None, f"{type(e).__name__}: {e}") from None
        try:
            body = r.json()
        except ValueError:
            body = None
        if not r.is_success:
            detail = body.get("detail") if isinstance(body, dict) else None
            raise CommandPostError(url, r.status_code, str(detail or r.reason_phrase))
        if not isinstance(body, dict):
            raise CommandPostError(url, r.status_code, "the reply is not a JSON object")
        return body

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> CommandPostClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
