"""``minequad stack run`` as a process: SIGTERM stops it cleanly; the launch manager runs the real
``database`` + ``stack`` subsystems (simulator backend) to ready, with rows flowing stack -> robot's
database server -> basestation, and stops them cleanly; ``--backend hardware`` fed a loopback OS-1
runs perception-only; user mistakes are one line."""

from __future__ import annotations

import json
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import pytest

pytest.importorskip("mujoco")

from minequad.db.channel import Channel  # noqa: E402
from minequad.db.keys import generate, load  # noqa: E402
from minequad.db.store import Database  # noqa: E402
from minequad.launch import LaunchConfig, LaunchManager  # noqa: E402
from minequad.operator import LinkError, OperatorClient  # noqa: E402

SIM = ["stack", "run", "--backend", "sim", "--terrain", "flat", "--realtime", "--set", "artifacts=false"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stored_rows(path) -> int:
    """Rows committed in the store, read by a second connection while the writer runs (WAL)."""
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1.0)
    except sqlite3.OperationalError:
        return 0
    try:
        return con.execute("SELECT count(*) FROM rows").fetchone()[0]
    except sqlite3.OperationalError:
        return 0
    finally:
        con.close()


def keyframe_rows(path) -> int:
    """Keyframe rows committed in a store, read by a second connection while its writer runs (WAL)."""
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1.0)
        try:
            return con.execute("SELECT count(*) FROM rows WHERE feature='keyframe'").fetchone()[0]
        finally:
            con.close()
    except sqlite3.OperationalError:
        return 0


def stop(p: subprocess.Popen, halt: threading.Event, th: threading.Thread | None) -> None:
    """Teardown of a test that fed a child process a replay: stop the replay, then the child if it lives."""
    halt.set()
    if th is not None:
        th.join()
    if p.poll() is None:
        p.kill()
        p.communicate()


def until(pred, timeout_s: float, what: str, step_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while not (got := pred()):
        assert time.monotonic() < deadline, what
        time.sleep(step_s)
    return got


def test_sigterm_stops_the_stack_with_its_store_intact(tmp_path):
    db = tmp_path / "robot1.sqlite"
    with open(tmp_path / "stderr.log", "w") as err:
        p = subprocess.Popen([sys.executable, "-m", "minequad.cli", *SIM, "--db", str(db)],
                             stdout=subprocess.PIPE, stderr=err, text=True)
        try:
            first = p.stdout.readline()
            assert "operator link on" in first, first + (tmp_path / "stderr.log").read_text()
            endpoint = first.split("operator link on ")[1].split(";")[0]
            with OperatorClient(endpoint, None, timeout_s=10.0) as c:
                tel = c.status()
                assert tel["robot"] == "robot1" and tel["state"] == "START"
                until(lambda: stored_rows(db) >= 4, 30.0, "no status rows written")
                p.send_signal(signal.SIGTERM)
                out, _ = p.communicate(timeout=30)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert p.returncode == 0, (tmp_path / "stderr.log").read_text()[-2000:]
    assert "Traceback" not in (tmp_path / "stderr.log").read_text()
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["stopped"] == "signal" and summary["rows"] >= 4
    with pytest.raises((LinkError, OSError)):  # the operator link's socket is closed
        OperatorClient(endpoint, None, timeout_s=2.0).status()
    store = Database(db, "robot1")  # every row verifies on load
    try:
        assert len(store) >= summary["rows"]
        assert {r.feature for r in store.list(table="robot1")} >= {"status", "mission"}
    finally:
        store.close()


def test_launch_manager_runs_database_and_stack(tmp_path):
    generate(["robot1", "basestation"], tmp_path / "keys")
    db_port, op_port = free_port(), free_port()
    server = f"tcp://127.0.0.1:{db_port}"
    py = "{python}"
    cfg = LaunchConfig.model_validate({
        "robot": "robot1",
        "log_dir": str(tmp_path / "logs"),
        "subsystems": [
            {"name": "database",
             "command": [py, "-m", "minequad.db.cli", "serve", "--set", "node_id={robot}",
                         "--set", f"path={tmp_path}/db/{{robot}}.sqlite",
                         "--set", f"keys_dir={tmp_path}/keys/{{robot}}", "--set", f"server.bind={server}"],
             "check": {"tcp_port": db_port}, "stop_timeout_s": 10.0},
            {"name": "stack",
             "command": [py, "-m", "minequad.cli", *SIM, "--robot", "{robot}",
                         "--db", f"{tmp_path}/stack/{{robot}}.sqlite", "--keys", f"{tmp_path}/keys/{{robot}}",
                         "--db-server", server, "--operator-bind", f"127.0.0.1:{op_port}"],
             "check": {"tcp_port": op_port, "ready_timeout_s": 60.0}, "stop_timeout_s": 10.0},
        ],
    })
    m = LaunchManager(cfg)
    try:
        m.start_all()
        for name in ("database", "stack"):
            m.wait_for(name, lambda s: s["ready"] and s["state"] == "running", 60.0)
        with OperatorClient(f"127.0.0.1:{op_port}", None, timeout_s=10.0) as c:
            tel = c.status()
        assert tel["state"] == "START" and tel["stack"]["forwarded"]["server"] == server
        # The basestation pulls the robot's database server and finds the stack's rows there.
        keys, ring = load(tmp_path / "keys" / "basestation", "basestation")
        base = Database(None, "basestation")
        ch = Channel(base, "robot1", server, keys, ring.public("robot1"))

        def pulled():
            ch.sync()
            return {r.feature for r in base.list(table="robot1")} >= {"status", "mission"}

        until(pulled, 30.0, "the stack's rows never reached the basestation", step_s=0.5)
        ch.close()
    finally:
        m.close()
    for name in ("database", "stack"):
        st = m.status(name)
        assert st["state"] == "stopped" and st["exit_code"] == 0 and st["restarts"] == 0, st
    log = (tmp_path / "logs" / "stack.log").read_text()
    assert "Traceback" not in log and '"stopped": "signal"' in log


def udp_bound(port: int) -> bool:
    """Whether some process on this machine has a UDP socket bound to ``port`` (Linux /proc)."""
    with open("/proc/net/udp") as f:
        return any(int(line.split()[1].split(":")[1], 16) == port for line in list(f)[1:])


def test_hardware_backend_from_the_command_line_runs_perception_only(tmp_path):
    """The switch to the real robot: the same command with --backend hardware, fed a loopback OS-1."""
    from test_stack import ouster_feed, play

    _, events = ouster_feed(tmp_path)
    lidar_port, imu_port = free_port(), free_port()
    hw = tmp_path / "hardware.yaml"
    hw.write_text(f"ouster:\n  metadata: os1.json\n  bind: 127.0.0.1\n  lidar_port: {lidar_port}\n"
                  f"  imu_port: {imu_port}\nhc05: {{enabled: false}}\nzed: {{enabled: false}}\n"
                  f"mainboard: {{enabled: false}}\n")
    db = tmp_path / "robot1.sqlite"
    ports = SimpleNamespace(lidar_port=lidar_port, imu_port=imu_port)  # what play() needs of a driver
    halt = threading.Event()
    with open(tmp_path / "stderr.log", "w") as err:
        p = subprocess.Popen([sys.executable, "-m", "minequad.cli", "stack", "run", "--backend", "hardware",
                              "--hardware-config", str(hw), "--db", str(db), "--set", "artifacts=false"],
                             stdout=subprocess.PIPE, stderr=err, text=True)
        th = None
        try:
            until(lambda: udp_bound(lidar_port) or p.poll() is not None, 60.0, "the stack never listened")
            assert p.poll() is None, (tmp_path / "stderr.log").read_text()[-2000:]
            th = play(events, ports, halt)
            first = p.stdout.readline()
            assert "operator link on" in first and "perception only" in first, first

            until(lambda: keyframe_rows(db) >= 2, 30.0, "no keyframe rows from the replayed sweeps")
            p.send_signal(signal.SIGTERM)
            out, _ = p.communicate(timeout=30)
        finally:
            stop(p, halt, th)
    log = (tmp_path / "stderr.log").read_text()
    assert p.returncode == 0 and "Traceback" not in log, log[-2000:]
    assert "'odom' comes from the t265, which is switched off" in log  # warned about, not fatal (warn)
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["actuation"]["available"] is False and "mainboard" in summary["actuation"]["reason"]
    assert summary["stopped"] == "signal" and summary["written"]["keyframe"] >= 2
    store = Database(db, "robot1")
    try:
        feats = {r.feature for r in store.list(table="robot1")}
        assert feats >= {"keyframe", "mission"} and "status" not in feats
    finally:
        store.close()


@pytest.mark.parametrize("args, match", [
    (["--backend", "sim"], "give exactly one of --mine DIR or --terrain KIND"),
    (["--backend", "sim", "--terrain", "flat", "--set", "database.store.forward_rate_hz=0"],
     "database.store.forward_rate_hz: Input should be greater than 0"),
    (["--backend", "hardware", "--terrain", "flat"], "--mine, --terrain and --realtime are for the simulat"),
])
def test_user_mistakes_are_one_line(tmp_path, monkeypatch, capsys, args, match):
    from minequad.cli import main

    monkeypatch.setattr(sys, "argv", ["minequad", "stack", "run", *args, "--db", str(tmp_path / "x.sqlite")])
    with pytest.raises(SystemExit) as e:
        main()
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip()]
    assert e.value.code == 2 and len(lines) == 1 and match in lines[0], err
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # no handler left behind
