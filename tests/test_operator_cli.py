"""``minequad operator`` and ``minequad launch run`` as the operator uses them: real processes, real TCP."""

from __future__ import annotations

import itertools
import os
import selectors
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from minequad.exploration.state_machine import State, StateMachine
from minequad.operator import OperatorClient, OperatorConfig, OperatorNode

MINEQUAD = str(Path(sys.executable).with_name("minequad"))
TOKEN = "feedfacecafebeef" * 2


def cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([MINEQUAD, *args], capture_output=True, text=True, timeout=timeout)


def one_line_error(r: subprocess.CompletedProcess, *words: str) -> None:
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture
def robot(tmp_path):
    """A robot's operator link on its own ticking thread, and the token file the basestation uses."""
    tok = tmp_path / "operator.token"
    tok.write_text(TOKEN + "\n")
    sm = StateMachine(300.0)
    node = OperatorNode("robot1", sm, None, OperatorConfig(token_file=str(tok)))
    stop = threading.Event()
    ticks = itertools.count(1)
    th = threading.Thread(target=node.serve, args=(stop, lambda: 0.05 * next(ticks)))  # 0.05 s a tick
    th.start()
    yield node, sm, tok
    stop.set()
    th.join()
    node.close()


def test_bad_input_and_connection_errors_are_one_line_exit_2(tmp_path, robot):
    node, sm, tok = robot
    one_line_error(cli("operator", "--endpoint", "127.0.0.1:1", "status"), "cannot connect")
    one_line_error(cli("operator", "--endpoint", "nowhere", "status"), "expected host:port")
    one_line_error(cli("operator", "--endpoint", node.endpoint, "go", "--turns", "L,up"), "--turns", "'up'")
    one_line_error(cli("operator", "--endpoint", node.endpoint, "limit", "--", "-5"), "positive")
    one_line_error(cli("operator", "status"), "--endpoint")
    bad = tmp_path / "bad.token"
    bad.write_text("0" * 32)
    one_line_error(
        cli("operator", "--endpoint", node.endpoint, "--token-file", str(bad), "status"),
        "authentication refused",
    )
    one_line_error(cli("operator", "--endpoint", node.endpoint, "status"), "requires a token")
    cfg = tmp_path / "operator.yaml"
    cfg.write_text("basestation:\n  robots: {robot1: 127.0.0.1:1}\n  timeout_s: -1\n")
    one_line_error(
        cli("operator", "--config", str(cfg), "status"), "operator.yaml:3", "basestation.timeout_s"
    )
    assert sm.state is State.START  # none of it reached the state machine


def test_cli_commands_reach_the_robot(tmp_path, robot):
    node, sm, tok = robot
    cfg = tmp_path / "operator.yaml"
    cfg.write_text(
        yaml.safe_dump({"basestation": {"robots": {"robot1": node.endpoint}, "token_file": str(tok)}})
    )
    base = ["operator", "--config", str(cfg)]
    r = cli(*base, "go", "--time-limit", "60", "--turns", "L,right")
    assert r.returncode == 0, r.stderr
    assert (
        "EXPLORE" in r.stdout and sm.state is State.EXPLORE and sm.time_limit == 60 and sm.turns == ["L", "R"]
    )
    r = cli(*base, "go")
    one_line_error(r, "refused", "START")
    assert cli(*base, "--robot", "robot1", "limit", "90").returncode == 0 and sm.time_limit == 90
    assert cli(*base, "stop").returncode == 0 and sm.state is State.STOP
    assert cli(*base, "resume").returncode == 0 and sm.state is State.EXPLORE
    r = cli(*base, "status")
    assert r.returncode == 0 and "robot1: EXPLORE" in r.stdout and "limit 90 s" in r.stdout
    r = cli(*base, "watch", "--count", "3")
    assert r.returncode == 0 and "robot1" in r.stdout and "EXPLORE" in r.stdout, r.stdout
    assert cli(*base, "rtb").returncode == 0 and sm.state is State.MOVEBASE
    assert cli(*base, "estop").returncode == 0 and sm.state is State.ESTOP
    one_line_error(cli(*base, "subsystems"), "no launch manager")


def test_token_command_writes_a_private_token(tmp_path):
    p = tmp_path / "keys" / "op.token"
    assert cli("operator", "token", "--out", str(p)).returncode == 0
    assert len(p.read_text().strip()) == 64 and (p.stat().st_mode & 0o777) == 0o600
    one_line_error(cli("operator", "token", "--out", str(p)), "exists")


def read_line(proc: subprocess.Popen, timeout: float) -> str:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if sel.select(timeout=end - time.monotonic()):
            return proc.stdout.readline()
    raise TimeoutError("no output from the launch manager")


def test_launch_run_serves_the_operator_and_sigterm_stops_every_child(tmp_path):
    tok = tmp_path / "operator.token"
    tok.write_text(TOKEN)
    forever = "import time\nprint('up', flush=True)\nwhile True: time.sleep(0.05)"
    deaf = "import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\nwhile True: time.sleep(0.05)"
    cfg = tmp_path / "launch.yaml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "robot": "robot7",
                "log_dir": str(tmp_path / "logs"),
                "operator": {"bind": "127.0.0.1:0", "token_file": str(tok)},
                "subsystems": [
                    {"name": "mapper", "command": ["{python}", "-c", forever], "restart": "always"},
                    {"name": "deaf", "command": ["{python}", "-c", deaf], "stop_timeout_s": 0.3},
                ],
            }
        )
    )
    proc = subprocess.Popen(
        [MINEQUAD, "launch", "run", "--config", str(cfg)], stdout=subprocess.PIPE, text=True
    )
    try:
        line = read_line(proc, 30)
        assert "launch manager for robot7" in line, line
        endpoint = line.split("operator link on ")[1].split(";")[0]
        with OperatorClient(endpoint, TOKEN, timeout_s=10) as c:
            assert c.robot == "robot7"
            end = time.monotonic() + 10
            while {s["state"] for s in c.subsystems()} != {"running"}:
                assert time.monotonic() < end
                time.sleep(0.02)
            pids = [s["pid"] for s in c.subsystems()]
            assert c.stop_subsystem("mapper")["state"] == "stopped"
            assert c.start_subsystem("mapper")["state"] in ("starting", "running")
            end = time.monotonic() + 10
            while c.subsystems()[0]["state"] != "running":
                assert time.monotonic() < end
                time.sleep(0.02)
            pids.append(c.subsystems()[0]["pid"])
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        assert "stopped" in proc.stdout.read()
        for pid in pids:
            assert (
                not os.path.exists(f"/proc/{pid}")
                or open(f"/proc/{pid}/stat").read().split(") ")[1][0] == "Z"
            )
        assert (tmp_path / "logs" / "mapper.log").read_text().count("=== started pid") == 2
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_launch_check_reports_a_bad_config_in_one_line(tmp_path):
    p = tmp_path / "launch.yaml"
    p.write_text("subsystems:\n  - name: db\n    command: minequad\n")
    one_line_error(cli("launch", "check", "--config", str(p)), "launch.yaml:3", "subsystems.0.command")
    r = cli("launch", "check")
    assert r.returncode == 0 and "database" in r.stdout
