"""The database node as deployed: DatabaseNode with link monitors, and the `minequad db` CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from minequad.cli import app
from minequad.db import Database, LinkQualityMonitor
from minequad.db import keys as dbkeys
from minequad.db.config import DatabaseConfig, LinkConfig, PeerConfig
from minequad.db.node import DatabaseNode
from minequad.errors import UserError
from minequad.messages import LinkQuality

runner = CliRunner()


@pytest.fixture
def keydir(tmp_path):
    dbkeys.generate(["basestation", "robot1"], tmp_path / "keys")
    return tmp_path / "keys"


def _cfg(tmp_path, keydir, node, **kw):
    return DatabaseConfig(node_id=node, path=str(tmp_path / "{node_id}.sqlite"), keys_dir=str(keydir / node),
                          **kw)


@pytest.mark.parametrize("kind", ["heartbeat", "link_quality"])
def test_database_node_syncs_when_its_link_monitor_says_so(tmp_path, keydir, kind):
    robot = DatabaseNode(_cfg(tmp_path, keydir, "robot1")).start()
    try:
        robot.db.put("artifact", b'{"type":"survivor"}', key="s1", priority=200)
        link = LinkConfig(kind=kind, up_after=2, down_after=1, max_rtt_s=1.0)
        base = DatabaseNode(_cfg(tmp_path, keydir, "basestation", link=link,
                                 peers=[PeerConfig(id="robot1", endpoint=robot.server.endpoint)])).start()
        try:
            if kind == "link_quality":
                mon = base.channels["robot1"].monitor
                assert isinstance(mon, LinkQualityMonitor)
                base.on_link(LinkQuality(0.0, "robot1", True, -50.0, 5e6))
            base.tick(0.0)
            assert len(base.db) == 0  # one good sample is not enough (hysteresis)
            if kind == "link_quality":
                base.on_link(LinkQuality(1.0, "robot1", True, -50.0, 5e6))
            base.tick(1.0)
            assert len(base.db) == 1 and base.last["robot1"].completed
        finally:
            base.close()
    finally:
        robot.close()


def _yaml(tmp_path, keydir, node):
    p = tmp_path / f"{node}.yaml"
    p.write_text(f"node_id: {node}\npath: {tmp_path}/{{node_id}}.sqlite\nkeys_dir: {keydir}/{node}\n"
                 "link: {kind: always}\n")
    return str(p)


def test_cli_put_list_get_locally(tmp_path, keydir):
    cfg = _yaml(tmp_path, keydir, "robot1")
    for text in ('{"n":1}', '{"n":2}'):
        r = runner.invoke(app, ["db", "put", "-c", cfg, "--feature", "status", "--data", text,
                                "--dtype", "1"])
        assert r.exit_code == 0, r.output
    h = r.output.split()[0]
    r = runner.invoke(app, ["db", "list", "-c", cfg])
    assert r.exit_code == 0 and h in r.output and r.output.count("status") == 2
    r = runner.invoke(app, ["db", "get", "-c", cfg, h])
    meta = json.loads(r.output)
    assert meta["version"] == 2 and meta["data"] == {"n": 2} and meta["priority"] == 150


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, keydir):
    cfg = _yaml(tmp_path, keydir, "robot1")
    r = subprocess.run([sys.executable, "-m", "minequad.cli", "db", "put", "-c", cfg, "--feature", "x",
                        "--data", "y", "--priority", "300"], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "0..255" in r.stderr
    r = subprocess.run([sys.executable, "-m", "minequad.db.cli", "get", "-c", cfg, "00ff00ff00ff"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "robot1.sqlite: no database (node 'robot1' never ran here)" in " ".join(
        r.stderr.split())  # rich wraps long lines at the terminal width


def test_cli_put_through_a_server_then_sync(tmp_path, keydir):
    robot_cfg, base_cfg = _yaml(tmp_path, keydir, "robot1"), _yaml(tmp_path, keydir, "basestation")
    proc = subprocess.Popen([sys.executable, "-m", "minequad.db.cli", "serve", "-c", robot_cfg],
                            stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        endpoint = proc.stdout.readline().split(" on ")[1].strip()
        r = runner.invoke(app, ["db", "put", "-c", robot_cfg, "--feature", "artifact", "--key", "a1",
                                "--data", "{}", "--endpoint", endpoint])
        assert r.exit_code == 0, r.output
        h = r.output.split()[0]
        r = runner.invoke(app, ["db", "sync", "-c", base_cfg, "--peer", "robot1", "--endpoint", endpoint])
        assert r.exit_code == 0 and "1 new rows" in r.output, r.output
        # The server holds robot1's store: a second writer is refused in one line, a reader is served.
        r = runner.invoke(app, ["db", "put", "-c", robot_cfg, "--feature", "note", "--data", "{}"])
        assert isinstance(r.exception, UserError) and "in use by another writer" in str(r.exception)
        r = runner.invoke(app, ["db", "list", "-c", robot_cfg])
        assert r.exit_code == 0 and h in r.output, r.output
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
    db = Database(tmp_path / "basestation.sqlite", "basestation")
    assert db.get(bytes.fromhex(h)).table == "robot1"
    db.close()
    r = runner.invoke(app, ["db", "ack", "-c", base_cfg, h])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["db", "ack", "-c", robot_cfg, h])
    assert isinstance(r.exception, UserError) and "only the basestation" in str(r.exception)
    r = runner.invoke(app, ["db", "get", "-c", base_cfg, h])
    assert json.loads(r.output)["acked"] is True


def test_cli_ack_through_the_running_basestation(tmp_path, keydir):
    base = DatabaseNode(_cfg(tmp_path, keydir, "basestation")).start()
    try:
        robot = Database(None, "robot1")
        row = robot.put("artifact", b"{}", key="a1")
        base.db.insert([row], source="robot1")
        cfg = _yaml(tmp_path, keydir, "basestation")
        for _ in range(2):  # acking twice writes one ack row
            r = runner.invoke(app, ["db", "ack", "-c", cfg, row.hex, "--endpoint", base.server.endpoint])
            assert r.exit_code == 0, r.output
        assert base.db.is_acked(row.hash) and len(base.db.list(feature="ack")) == 1
        r = runner.invoke(app, ["db", "ack", "-c", cfg, "0123456789ab", "--endpoint", base.server.endpoint])
        assert isinstance(r.exception, UserError) and "cannot ack unknown row" in str(r.exception)
        assert len(base.db.list(feature="ack")) == 1
    finally:
        base.close()


@pytest.mark.parametrize(("args", "says"), [
    (["put", "--feature", "", "--data", "x"], "feature name must be 1..255 bytes"),
    (["put", "--feature", "f" * 300, "--data", "x"], "feature name must be 1..255 bytes, got 300"),
    (["put", "--feature", "f", "--key", "k" * 70_000, "--data", "x"], "key longer than 65535"),
    (["put", "--feature", "f", "--dtype", "1", "--data", "not json"], "the data is not JSON"),
    (["put", "--feature", "f", "--data", "x", "--endpoint", "notanendpoint"], "expected tcp://HOST:PORT"),
    (["sync", "--peer", "basestation", "--endpoint", "tcp://127.0.0.1:1"], "no answer"),
    (["serve", "--set", "server.bind=garbage"], "cannot serve there"),
    (["list"], "no database"),
])
def test_bad_db_commands_say_what_is_wrong_and_write_nothing(tmp_path, keydir, args, says):
    cfg = _yaml(tmp_path, keydir, "robot1")
    extra = ["--set", "channel.timeout_s=0.2", "--set", "channel.retries=1"] if args[0] == "sync" else []
    r = runner.invoke(app, ["db", *args, "-c", cfg, *extra])
    assert isinstance(r.exception, UserError) and says in str(r.exception), (r.output, r.exception)
    assert not list(tmp_path.glob("*.sqlite*"))
