"""The DARPA command post surrogate: rules, game, HTTP server and client, CLI (loopback, ephemeral ports)."""

from __future__ import annotations

import json
import socket
import sys
import threading

import httpx
import numpy as np
import pytest

from minequad import cli
from minequad.darpa import rules
from minequad.darpa.cli import load_truth
from minequad.darpa.client import CommandPostClient, CommandPostError, read_token
from minequad.darpa.post import CommandPost, Refused
from minequad.darpa.server import MAX_BODY_BYTES, serve
from minequad.errors import UserError
from minequad.messages import ARTIFACT_CLASSES

TOKEN = "subttesttoken123"
TRUTH = [("survivor", [0.0, 0.0, 0.0]), ("drill", [20.0, 0.0, 0.0]), ("survivor", [40.0, 0.0, 0.0])]
REPORTS = "/api/artifact_reports/"


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def post(tmp_path):
    return CommandPost(TRUTH, clock=Clock(), log_path=tmp_path / "reports.jsonl")


@pytest.fixture
def server(post):
    s = serve(post, TOKEN)
    yield s
    s.close()


@pytest.fixture
def client(server):
    with CommandPostClient(server.url, TOKEN) as c:
        yield c


@pytest.fixture
def http(server):
    with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"}) as h:
        yield h


def raw(server, data: bytes) -> bytes:
    """Send bytes on a fresh connection, read the answer until the server closes it."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
        s.sendall(data)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
    return out


# ---------------------------------------------------------------- rules

def test_type_names_both_ways():
    for ours in ARTIFACT_CLASSES[1:]:
        assert rules.from_darpa(rules.to_darpa(ours)) == ours
    assert rules.to_darpa("cell_phone") == "Cell Phone" and rules.to_darpa("Cell Phone") == "Cell Phone"
    with pytest.raises(ValueError, match="background"):
        rules.to_darpa("background")
    with pytest.raises(ValueError, match="Fire Extinguisher"):
        rules.from_darpa("rock")
    assert rules.default_budget(20) == 40


def test_judge_nearest_same_type_strictly_within_5m():
    types = np.array(["survivor", "drill", "survivor"], object)
    xyz = np.array([[0, 0, 0], [3, 0, 0], [8, 0, 0]], float)
    found = np.zeros(3, bool)
    assert rules.judge([-4.9, 0, 0], "survivor", types, xyz, found)[::2] == (0, True)
    assert rules.judge([-5.0, 0, 0], "survivor", types, xyz, found)[2] is False  # distToArtifact < 5
    i, d, scores = rules.judge([3, 0, 0], "backpack", types, xyz, found)
    assert (i, d, scores) == (None, float("inf"), False)
    found[0] = True  # the nearest already scored: no point, even with another one in range (testbed)
    assert rules.judge([3.9, 0, 0], "survivor", types, xyz, found) == (0, pytest.approx(3.9), False)


# ---------------------------------------------------------------- game, over HTTP

def test_status_fields(client):
    assert client.status() == {"score": 0, "remaining_reports": 6, "current_team": "minequad",
                               "run_clock": 0.0}


def test_scores_within_5m_not_at_5_5m_and_once(client, post, tmp_path):
    r = client.report("survivor", (3.0, 4.0 - 1e-6, 0.0))  # 5 m less a hair
    assert r.scored and r.score_change == 1 and r.remaining == 5 and r.run_clock == 0.0
    for k in ("id", "x", "y", "z", "type", "submitted_datetime", "run_clock", "team", "run",
              "report_status", "score_change"):
        assert k in r.raw
    assert r.raw["type"] == "Survivor" and r.raw["report_status"] == "scored"
    assert "error_m" not in r.raw and "artifact" not in r.raw  # no hint where artifacts are
    again = client.report("survivor", (3.0, 4.0 - 1e-6, 0.0))
    assert not again.scored and again.score_change == 0
    far = client.report("survivor", (45.5, 0.0, 0.0))
    assert not far.scored
    assert client.status()["score"] == 1 and client.status()["remaining_reports"] == 3
    lines = [json.loads(s) for s in (tmp_path / "reports.jsonl").read_text().splitlines()]
    assert lines == post.log and len(lines) == 3
    assert [(e["scored"], e["artifact"]) for e in lines] == [(True, 0), (False, 0), (False, 2)]
    assert lines[2]["error_m"] == pytest.approx(5.5) and lines[2]["type"] == "Survivor"
    assert lines[2]["xyz"] == [45.5, 0.0, 0.0] and lines[2]["time"] == 0.0


def test_wrong_type_does_not_score(client, post):
    r = client.report("backpack", (0.0, 0.0, 0.0))
    assert not r.scored and post.log[-1]["error_m"] is None and post.log[-1]["artifact"] is None
    assert not client.report("drill", (0.0, 0.0, 0.0)).scored
    assert client.report("Drill", (20.0, 1.0, 0.0)).scored


def test_budget_spent_is_refused(client, post):
    for _ in range(post.budget):
        client.report("drill", (0.0, 0.0, 0.0))
    with pytest.raises(CommandPostError) as e:
        client.report("drill", (20.0, 0.0, 0.0))
    assert e.value.status == 409 and "spent" in e.value.detail
    assert client.status()["remaining_reports"] == 0 and post.reports == post.budget


def test_budget_never_exceeded_under_concurrent_posts(post, server):
    post.budget, n = 4, 24
    go, codes = threading.Barrier(n), []
    # one client shared by the threads (httpx's is thread-safe), a connection each
    h = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"},
                     limits=httpx.Limits(max_connections=n))

    def one(k):
        go.wait()
        codes.append(h.post(REPORTS, json={"x": 0, "y": 0, "z": k % 4, "type": "Survivor"}).status_code)

    threads = [threading.Thread(target=one, args=(k,)) for k in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    h.close()
    assert sorted(codes) == [201] * 4 + [409] * (n - 4)
    assert post.reports == 4 and post.score == 1 and [e["id"] for e in post.log] == [1, 2, 3, 4]


def test_run_over_is_refused(client, post, http):
    post.clock.t = 3599.0
    assert client.report("drill", (20.0, 0.0, 0.0)).run_clock == 3599.0
    post.clock.t = 3600.0
    r = http.post(REPORTS, json={"x": 0, "y": 0, "z": 0, "type": "Survivor"})
    assert r.status_code == 409 and r.json()["report_status"] == "time limit exceeded"
    assert post.reports == 1


def test_no_time_limit():
    p = CommandPost(TRUTH, duration_s=None, clock=lambda: 1e9)
    assert p.submit(0, 0, 0, "Survivor")["score_change"] == 1
    p.budget = 1
    with pytest.raises(Refused) as e:
        p.submit(0, 0, 0, "Survivor")
    assert e.value.status == 409 and e.value.report_status == "report limit exceeded"


# ---------------------------------------------------------------- HTTP errors

@pytest.mark.parametrize("auth", [None, "Bearer wrong", f"Basic {TOKEN}", "Bearer", f"Bearer {TOKEN}x"])
def test_401_bad_or_missing_token(server, auth):
    headers = {"Authorization": auth} if auth else {}
    for method, path in (("GET", "/api/status/"), ("POST", REPORTS)):
        r = httpx.request(method, server.url + path, headers=headers, json={})
        assert r.status_code == 401 and "token" in r.json()["detail"]
        assert r.headers["WWW-Authenticate"] == "Bearer"


@pytest.mark.parametrize("body,field,words", [
    ({"y": 0, "z": 0, "type": "Drill"}, "x", "missing"),
    ({"x": 0, "z": 0, "type": "Drill"}, "y", "missing"),
    ({"x": 0, "y": 0, "type": "Drill"}, "z", "missing"),
    ({"x": 0, "y": 0, "z": 0}, "type", "missing"),
    ({"x": "1", "y": 0, "z": 0, "type": "Drill"}, "x", "number"),
    ({"x": 0, "y": True, "z": 0, "type": "Drill"}, "y", "number"),
    ({"x": 0, "y": 0, "z": [1], "type": "Drill"}, "z", "number"),
    ({"x": 0, "y": 0, "z": 10**400, "type": "Drill"}, "z", "finite"),
    ({"x": 0, "y": 0, "z": 0, "type": "rock"}, "type", "Backpack, Cell Phone, Drill, Fire Extinguisher"),
    ({"x": 0, "y": 0, "z": 0, "type": "drill"}, "type", "unknown artifact type"),
    ({"x": 0, "y": 0, "z": 0, "type": ["Drill"]}, "type", "unknown artifact type"),
    ({"x": 0, "y": 0, "z": 0, "type": {"a": 1}}, "type", "unknown artifact type"),
    ([1, 2, 3], "body", "JSON object"),
])
def test_422_names_the_field(http, post, body, field, words):
    r = http.post(REPORTS, json=body)
    assert r.status_code == 422 and r.json()["field"] == field, r.text
    assert r.json()["detail"].startswith(f"{field}:") and words in r.json()["detail"]
    assert post.reports == 0


@pytest.mark.parametrize("text", ['{"x": NaN, "y": 0, "z": 0, "type": "Drill"}',
                                  '{"x": 0, "y": -Infinity, "z": 0, "type": "Drill"}'])
def test_422_non_finite(http, text):
    r = http.post(REPORTS, content=text)
    assert r.status_code == 422 and r.json()["field"] in ("x", "y") and "finite" in r.json()["detail"]


def test_413_body_too_large(server, http):
    head = (f"POST {REPORTS} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
            f"Content-Length: {MAX_BODY_BYTES + 1}\r\n\r\n").encode()
    out = raw(server, head)  # the server answers without reading the body, and closes
    assert out.startswith(b"HTTP/1.1 413") and b'"detail"' in out
    assert http.get("/api/status/").status_code == 200


def test_404_and_405(http):
    r = http.get("/api/nothing/")
    assert r.status_code == 404 and "/api/nothing/" in r.json()["detail"]
    r = http.get(REPORTS)
    assert r.status_code == 405 and "POST" in r.json()["detail"]
    assert http.post("/api/status/", json={}).status_code == 405
    assert http.delete(REPORTS).status_code == 405
    assert http.put(REPORTS, json={"x": 1}).status_code == 405  # its body drained: the connection goes on
    assert http.get("/api/status").status_code == 200  # without the trailing slash


def test_garbage_does_not_kill_the_server(server, http, post, monkeypatch):
    assert raw(server, b"\x00\xff\xfegarbage\r\n\r\n").startswith(b"HTTP/1.1 400")
    assert raw(server, b"GET / HTTP/1.1\r\n" + b"X: y\r\n" * 200 + b"\r\n")[:12] == b"HTTP/1.1 431"
    assert http.post(REPORTS, content=b"{not json").status_code == 422
    assert http.post(REPORTS, content=b"[" * 32000).json()["detail"] == "body: not valid JSON"
    assert http.post(REPORTS, content=b"\xff\xfe\x00").status_code == 422
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
        s.sendall(b"POST /api/artifact_reports/ HTTP/1.1\r\nContent-Length: 50\r\n\r\n{")  # hangs up early
    monkeypatch.setattr(post, "status", lambda: 1 / 0)
    r = http.get("/api/status/")
    assert r.status_code == 500 and r.json() == {"detail": "internal error"}
    monkeypatch.undo()
    assert http.get("/api/status/").json()["score"] == 0
    assert http.post(REPORTS, json={"x": 0, "y": 0, "z": 0, "type": "Survivor"}).status_code == 201


@pytest.mark.parametrize("data,status", [
    (b"\x00\xff\xfegarbage\r\n\r\n", 400),
    (b"GET /api/status/ HTTP/9.9\r\n\r\n", 505),
    (b"BREW /api/status/ HTTP/1.1\r\n\r\n", 501),
    (f"POST {REPORTS} HTTP/1.1\r\nAuthorization: Bearer {TOKEN}\r\nContent-Length: lots\r\n\r\n".encode(),
     400),
])
def test_raw_garbage_gets_a_json_error(server, data, status):
    head, _, body = raw(server, data).partition(b"\r\n\r\n")
    assert head.startswith(f"HTTP/1.1 {status} ".encode()) and "detail" in json.loads(body)


# ---------------------------------------------------------------- client

def test_client_on_a_closed_port_names_the_url():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"http://127.0.0.1:{port}"
    with CommandPostClient(url, TOKEN, timeout_s=2) as c, pytest.raises(CommandPostError) as e:
        c.status()
    assert e.value.status is None and f"{url}/api/status/" in str(e.value)


def test_client_http_errors(server):
    with CommandPostClient(server.url, "wrong") as c, pytest.raises(CommandPostError) as e:
        c.report("survivor", (0, 0, 0))
    assert e.value.status == 401 and server.url in str(e.value) and "token" in str(e.value)
    with CommandPostClient(server.url, TOKEN) as c, pytest.raises(ValueError, match="toaster"):
        c.report("toaster", (0, 0, 0))


def test_read_token(tmp_path):
    p = tmp_path / "token"
    with pytest.raises(UserError, match=str(p)):
        read_token(p)
    p.write_text("  \n")
    with pytest.raises(UserError, match=f"{p}: the token file is empty"):
        read_token(p)
    p.write_text(f"{TOKEN}\n")
    assert read_token(p) == TOKEN


# ---------------------------------------------------------------- CLI

def _run(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["minequad", "darpa", *args])
    with pytest.raises(SystemExit) as e:
        cli.main()
    out = capsys.readouterr()
    return e.value.code, out.out, " ".join(out.err.split())


def test_cli_serve_bad_mine_dir_exits_2(tmp_path, monkeypatch, capsys):
    tok = tmp_path / "token"
    tok.write_text(TOKEN)
    missing = tmp_path / "nope"
    code, _, err = _run(monkeypatch, capsys, "serve", "--mine", str(missing), "--token-file", str(tok))
    assert code == 2 and str(missing) in err and "Traceback" not in err
    (tmp_path / "mine.json").write_text('{"artifacts": [\n')
    code, _, err = _run(monkeypatch, capsys, "serve", "--mine", str(tmp_path), "--token-file", str(tok))
    assert code == 2 and f"{tmp_path / 'mine.json'}:2: invalid JSON" in err
    bad = {"artifacts": [{"type": "toaster", "position": [0, 0, 0]}]}
    (tmp_path / "mine.json").write_text(json.dumps(bad))
    code, _, err = _run(monkeypatch, capsys, "serve", "--mine", str(tmp_path), "--token-file", str(tok))
    assert code == 2 and "artifacts.0.type" in err


def test_cli_serve_missing_token_file_exits_2(tmp_path, monkeypatch, capsys):
    (tmp_path / "mine.json").write_text(json.dumps({"artifacts": []}))
    code, _, err = _run(monkeypatch, capsys, "serve", "--mine", str(tmp_path),
                        "--token-file", str(tmp_path / "tok"))
    assert code == 2 and str(tmp_path / "tok") in err


def test_load_truth(tmp_path):
    meta = {"artifacts": [{"type": t, "position": p} for t, p in TRUTH], "start": {"position": [0, 0, 0]}}
    (tmp_path / "mine.json").write_text(json.dumps(meta))
    assert load_truth(tmp_path) == TRUTH


def test_cli_report_and_status(server, tmp_path, monkeypatch, capsys):
    tok = tmp_path / "token"
    tok.write_text(TOKEN + "\n")
    code, out, _ = _run(monkeypatch, capsys, "report", "--url", server.url, "--token-file", str(tok),
                        "--type", "survivor", "--xyz", "1,2,3")
    assert code == 0 and json.loads(out)["score_change"] == 1
    code, out, _ = _run(monkeypatch, capsys, "status", "--url", server.url, "--token-file", str(tok))
    assert code == 0 and json.loads(out)["score"] == 1
    code, _, err = _run(monkeypatch, capsys, "report", "--url", server.url, "--token-file", str(tok),
                        "--type", "survivor", "--xyz", "1,2")
    assert code == 2 and "--xyz 1,2" in err
