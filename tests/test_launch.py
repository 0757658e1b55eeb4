"""The launch manager with real subprocesses (``python -c ...``): policies, backoff, checks, stop
escalation, no orphans, and the operator's start/stop over the real TCP link."""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time

import pytest

from minequad.config import load_config
from minequad.errors import UserError
from minequad.launch import LaunchConfig, LaunchManager
from minequad.operator import OperatorClient, OperatorConfig, OperatorError, OperatorNode

FOREVER = "import time\nprint('up', flush=True)\nwhile True: time.sleep(0.05)"
IGNORE_TERM = (
    "import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\nprint('deaf', flush=True)\n"
    "while True: time.sleep(0.05)"
)
# A leader that leaves a SIGTERM-ignoring grandchild behind in its process group.
SPAWNS = (
    "import subprocess, sys, time\n"
    "c = subprocess.Popen([sys.executable, '-c', 'import signal, time\\n"
    "signal.signal(signal.SIGTERM, signal.SIG_IGN)\\nprint(1, flush=True)\\nwhile True: time.sleep(0.05)'],"
    " stdout=subprocess.PIPE)\n"
    "c.stdout.readline()\nprint('child', c.pid, flush=True)\nwhile True: time.sleep(0.05)"
)


def sub(name, code, **kw):
    kw.setdefault("backoff", {"initial_s": 0.05, "factor": 2.0, "max_s": 1.0})
    kw.setdefault("stop_timeout_s", 2.0)
    return {"name": name, "command": ["{python}", "-c", code], **kw}


@pytest.fixture
def manager(tmp_path):
    made = []

    def make(*subs, **kw):
        cfg = LaunchConfig.model_validate({"log_dir": str(tmp_path / "logs"), "subsystems": list(subs), **kw})
        m = LaunchManager(cfg)
        made.append(m)
        m.start_all()
        return m

    yield make
    for m in made:
        m.close()


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # A zombie not yet reaped by its parent counts as gone (it runs nothing).
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1].startswith("Z")
    except FileNotFoundError:
        return True


def group_gone(pgid: int) -> bool:
    pids = [int(p) for p in os.listdir("/proc") if p.isdigit()]
    members = []
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(") ", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            members.append(p)
    return not members


def running(st):
    return st["state"] == "running" and bool(st["tail"]) and st["tail"][-1] in ("up", "deaf") or (
        st["state"] == "running" and any(line.startswith("child") for line in st["tail"])
    )


def test_starts_real_processes_captures_logs_and_restarts_a_killed_one(manager):
    m = manager(sub("a", FOREVER, restart="always"), sub("b", FOREVER, restart="on-failure"))
    a = m.wait_for("a", running, 10)
    b = m.wait_for("b", running, 10)
    assert a["pid"] != b["pid"] and a["tail"][-1] == "up"
    log = open(a["log"]).read()
    assert "=== started pid" in log and "\nup\n" in log
    os.kill(a["pid"], signal.SIGKILL)
    a2 = m.wait_for("a", lambda s: running(s) and s["pid"] != a["pid"], 10)
    assert a2["restarts"] == 1 and a2["last_exit"] == "killed by SIGKILL"
    os.kill(b["pid"], signal.SIGKILL)  # a signal death is a failure: on-failure restarts too
    assert m.wait_for("b", lambda s: running(s) and s["pid"] != b["pid"], 10)["restarts"] == 1
    assert any(e[1] == "a" and "killed by SIGKILL" in e[2] for e in m.events)


def test_restart_policies_and_backoff(manager):
    m = manager(
        sub("clean", "print('bye')", restart="on-failure"),
        sub("fails", "import sys; sys.exit(3)", restart="on-failure", max_restarts=3,
            backoff={"initial_s": 0.1, "factor": 2.0, "max_s": 5.0}),
        sub("once", "import sys; sys.exit(4)", restart="never"),
        sub("again", "print('bye')", restart="always", max_restarts=2),
        sub("missing", "", command=["no-such-program-here"], max_restarts=1),
    )
    assert m.wait_for("clean", lambda s: s["state"] == "exited", 10)["restarts"] == 0
    once = m.wait_for("once", lambda s: s["state"] == "failed", 10)
    assert once["restarts"] == 0 and once["exit_code"] == 4
    t0 = time.monotonic()
    fails = m.wait_for("fails", lambda s: s["state"] == "failed", 20)
    # 3 restarts after waiting 0.1, 0.2 and 0.4 s: at least 0.7 s in all (the processes run on top).
    assert fails["restarts"] == 3 and fails["exit_code"] == 3
    assert "gave up after 3 restarts" in fails["last_error"]
    assert time.monotonic() - t0 >= 0.7 - 0.15
    assert m.wait_for("again", lambda s: s["state"] == "failed", 10)["restarts"] == 2
    missing = m.wait_for("missing", lambda s: s["state"] == "failed", 10)
    assert "cannot start no-such-program-here" in missing["last_error"]
    assert len([e for e in m.events if e[1] == "fails" and "exited with code 3" in e[2]]) == 4


def test_stop_escalates_to_sigkill_for_a_child_ignoring_sigterm(manager):
    m = manager(sub("deaf", IGNORE_TERM, stop_timeout_s=0.3), sub("polite", FOREVER))
    deaf = m.wait_for("deaf", running, 10)
    polite = m.wait_for("polite", running, 10)
    t0 = time.monotonic()
    st = m.stop("polite")
    assert st["state"] == "stopped" and st["exit_code"] == -signal.SIGTERM and time.monotonic() - t0 < 2.0
    t0 = time.monotonic()
    st = m.stop("deaf")
    took = time.monotonic() - t0
    assert st["state"] == "stopped" and st["exit_code"] == -signal.SIGKILL and took >= 0.3
    assert gone(deaf["pid"]) and gone(polite["pid"])
    assert any(e[1] == "deaf" and "SIGKILL" in e[2] for e in m.events)
    # A stopped subsystem stays stopped (no restart) until started again.
    assert m.status("deaf")["state"] == "stopped"
    assert running(m.start("deaf")) or m.wait_for("deaf", running, 10)
    assert m.restart("deaf")["restarts"] == 1


def test_shutdown_and_leader_exit_leave_no_orphans(manager):
    m = manager(sub("tree", SPAWNS, stop_timeout_s=0.3), sub("tree2", SPAWNS, restart="never"))
    st = m.wait_for("tree", lambda s: any(x.startswith("child") for x in s["tail"]), 10)
    st2 = m.wait_for("tree2", lambda s: any(x.startswith("child") for x in s["tail"]), 10)
    child = int(next(x for x in st["tail"] if x.startswith("child")).split()[1])
    child2 = int(next(x for x in st2["tail"] if x.startswith("child")).split()[1])
    # The leader of tree2 dies: its SIGTERM-ignoring child goes with its group.
    os.kill(st2["pid"], signal.SIGKILL)
    m.wait_for("tree2", lambda s: s["state"] == "failed", 10)
    end = time.monotonic() + 5
    while not gone(child2):
        assert time.monotonic() < end, "orphan left behind"
        time.sleep(0.01)
    m.close()
    assert gone(st["pid"]) and gone(child) and group_gone(st["pid"])
    assert all(s["state"] in ("stopped", "failed") for s in m.status())


def test_readiness_by_tcp_port_and_health_by_heartbeat(manager, tmp_path):
    with socket.socket() as probe:  # a free port for the child to open
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    listen = (
        "import socket, time\ns = socket.socket()\ns.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)\n"
        f"time.sleep(0.3)\ns.bind(('127.0.0.1', {port}))\ns.listen()\nprint('listening', flush=True)\n"
        "while True:\n    c, _ = s.accept()\n    c.close()"
    )
    hb = tmp_path / "hb"
    # Touches its heartbeat 10 times, then hangs (alive but no longer healthy).
    beat = (
        f"import pathlib, time\np = pathlib.Path({str(hb)!r})\nfor _ in range(10):\n    p.touch()\n"
        "    time.sleep(0.05)\nprint('hung', flush=True)\nwhile True: time.sleep(1)"
    )
    m = manager(
        sub("server", listen, check={"tcp_port": port}),
        sub("beat", beat, restart="always",
            check={"heartbeat_file": str(hb), "heartbeat_max_age_s": 0.3, "restart_after_s": 0.2}),
        poll_hz=20.0,
    )
    st = m.status("server")
    assert st["state"] in ("starting", "running")
    st = m.wait_for("server", lambda s: s["state"] == "running", 10)
    assert st["ready"] and "listening" in st["tail"]
    b = m.wait_for("beat", lambda s: s["state"] == "running", 10)
    m.wait_for("beat", lambda s: s["state"] == "unhealthy", 10)
    b2 = m.wait_for("beat", lambda s: s["restarts"] >= 1 and s["pid"] not in (None, b["pid"]), 10)
    assert gone(b["pid"]) and b2["restarts"] >= 1
    assert any(e[1] == "beat" and "restarting" in e[2] for e in m.events)


def test_the_operator_starts_and_stops_subsystems_over_tcp(manager):
    m = manager(sub("mapper", FOREVER, restart="always"), sub("planner", FOREVER, autostart=False))
    node = OperatorNode("robot1", None, None, OperatorConfig(token="k" * 24), launch=m)
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            node.wait(0.05)
            node.tick(time.monotonic())

    th = threading.Thread(target=loop)
    th.start()
    try:
        with OperatorClient(node.endpoint, "k" * 24, timeout_s=10.0) as c:
            m.wait_for("mapper", running, 10)
            subs = {s["name"]: s for s in c.subsystems()}
            assert subs["mapper"]["state"] == "running" and subs["planner"]["state"] == "stopped"
            pid = subs["mapper"]["pid"]
            st = c.stop_subsystem("mapper")
            assert st["state"] == "stopped" and gone(pid)
            assert m.status("mapper")["state"] == "stopped"  # and stays so: restart=always is not a restart
            assert c.start_subsystem("planner")["state"] in ("starting", "running")
            m.wait_for("planner", running, 10)
            assert c.restart_subsystem("planner")["restarts"] == 1
            with pytest.raises(OperatorError) as e:
                c.stop_subsystem("nope")
            assert e.value.code == "unknown_subsystem" and e.value.field == "args.name"
            assert "mapper, planner" in e.value.message
            with pytest.raises(OperatorError, match="no state machine"):
                c.go()
            assert c.status()["subsystems"] == {"mapper": "stopped", "planner": "running"}
            c.subscribe(20.0)
            tel = c.next_telemetry(5.0)
            assert tel["subsystems"]["mapper"] == "stopped" and "state" not in tel
    finally:
        stop.set()
        th.join()
        node.close()


def test_bad_launch_config_names_file_line_and_field(tmp_path):
    p = tmp_path / "launch.yaml"
    p.write_text("robot: r1\nsubsystems:\n  - name: db\n    command: [minequad]\n    restart: sometimes\n")
    with pytest.raises(UserError, match=r"launch.yaml:5: subsystems.0.restart: Input should be"):
        load_config(LaunchConfig, p)
    p.write_text("subsystems:\n  - {name: a, command: [x]}\n  - {name: a, command: [y]}\n")
    with pytest.raises(UserError, match=r"launch.yaml:1: subsystems: Value error, duplicate subsystem name"):
        load_config(LaunchConfig, p)
    p.write_text("subsystems:\n  - name: 'a b'\n    command: [x]\n")
    with pytest.raises(UserError, match=r"launch.yaml:2: subsystems.0.name"):
        load_config(LaunchConfig, p)
    p.write_text("subsystems:\n  - name: a\n    command: [x]\n    stop_timeout_s: 0\n")
    with pytest.raises(UserError, match=r"launch.yaml:4: subsystems.0.stop_timeout_s"):
        load_config(LaunchConfig, p)


def test_the_default_launch_config_loads_and_names_real_commands():
    from pathlib import Path

    from minequad.cli import SUBCOMMANDS
    from minequad.launch.manager import _resolve

    cfg = load_config(LaunchConfig, Path(__file__).parents[1] / "configs" / "launch.yaml")
    assert cfg.subsystems, "the default config lists the robot's subsystems"
    for s in cfg.subsystems:
        exe = _resolve(s.command[0])
        assert os.access(exe, os.X_OK), exe
        if s.command[0] == "minequad":
            assert s.command[1] in SUBCOMMANDS
    assert sys.executable
