"""Scenario: production bring-up of the robot with its shipped configs.

The deployment the systemd unit starts (`minequad launch run --config configs/launch.yaml` in
/opt/minequad): the shipped launch.yaml, stack.yaml, hardware.yaml and database.yaml, copied into a
deployment directory with only their addresses changed (loopback and free ports instead of 0.0.0.0,
5600 and 7301; the token file beside them instead of /etc/minequad) and the hardware config pointed at
the emulated devices: an OS-1 on loopback replaying a ray-cast tunnel traverse (the HC-05 and the ZED
are not emulated, so they are switched off). The launch manager must bring the database and the stack
up with no restart loop, say truthfully what runs (perception only: the mainboard switched off here), and the
stack's keyframes must reach the robot's database server; SIGTERM stops it all cleanly.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

pytest.importorskip("mujoco")

from minequad.db.keys import generate  # noqa: E402
from minequad.operator import OperatorClient  # noqa: E402
from test_stack import ouster_feed, play  # noqa: E402
from test_stack_process import free_port, keyframe_rows, stop, udp_bound, until  # noqa: E402

pytestmark = pytest.mark.scenario

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "bring-up-token-0123456789abcdef"


def deployment(tmp_path: Path) -> tuple[Path, dict]:
    """/opt/minequad as the robot would have it, with loopback addresses and the emulated OS-1."""
    d = tmp_path / "opt-minequad"
    shutil.copytree(ROOT / "configs", d / "configs")
    db_port, op_port = free_port(), free_port()
    launch = (d / "configs" / "launch.yaml").read_text()
    for shipped, here in (("0.0.0.0:5600", f"127.0.0.1:{db_port}"),
                          ("127.0.0.1:5600", f"127.0.0.1:{db_port}"),
                          ("tcp_port: 5600", f"tcp_port: {db_port}"),
                          ("0.0.0.0:7301", f"127.0.0.1:{op_port}"),
                          ("tcp_port: 7301", f"tcp_port: {op_port}"),
                          ("/etc/minequad/operator.token", str(d / "operator.token"))):
        assert shipped in launch, f"configs/launch.yaml no longer has {shipped!r}"
        launch = launch.replace(shipped, here)
    (d / "configs" / "launch.yaml").write_text(launch)
    _, events = ouster_feed(tmp_path)
    lidar_port, imu_port = free_port(), free_port()
    hw = yaml.safe_load((d / "configs" / "hardware.yaml").read_text())
    hw["ouster"].update(metadata=str(tmp_path / "os1.json"), bind="127.0.0.1", lidar_port=lidar_port,
                        imu_port=imu_port)
    hw["hc05"]["enabled"] = hw["zed"]["enabled"] = hw["mainboard"]["enabled"] = False
    (d / "configs" / "hardware.yaml").write_text(yaml.safe_dump(hw))
    (d / "operator.token").write_text(TOKEN + "\n")
    generate(["basestation", "robot1"], d / "out" / "keys")
    return d, {"op_port": op_port, "lidar_port": lidar_port, "imu_port": imu_port, "events": events}


def test_the_shipped_launch_config_brings_the_robot_up_against_emulated_devices(tmp_path):
    d, dev = deployment(tmp_path)
    halt = threading.Event()
    err = open(tmp_path / "launch.stderr", "w")  # noqa: SIM115 - the manager's log, read at the end
    p = subprocess.Popen([sys.executable, "-m", "minequad.cli", "launch", "run", "--config",
                          "configs/launch.yaml", "--set", "robot=robot1"], cwd=d, stdout=subprocess.PIPE,
                         stderr=err, text=True)
    th = None
    try:
        first = p.stdout.readline()
        assert "operator link on" in first, first
        manager = first.split("operator link on ")[1].split(";")[0]
        until(lambda: udp_bound(dev["lidar_port"]) or p.poll() is not None, 90.0, "the stack never listened")
        assert p.poll() is None, (tmp_path / "launch.stderr").read_text()[-3000:]
        ports = SimpleNamespace(lidar_port=dev["lidar_port"], imu_port=dev["imu_port"])  # what play() needs
        th = play(dev["events"], ports, halt)
        with OperatorClient(manager, None, timeout_s=10.0) as c:
            def up() -> bool:
                subs = {s["name"]: s for s in c.subsystems()}
                return all(subs[n]["state"] == "running" and subs[n]["ready"] for n in ("database", "stack"))

            until(up, 90.0, "the database and the stack never both came up", step_s=0.5)
            # the stack's keyframes reach the robot's database server (through the forwarder's PUTs)
            until(lambda: keyframe_rows(d / "out" / "db" / "robot1.sqlite") >= 2, 60.0,
                  "no keyframe reached the robot's database", step_s=0.5)
            subs = {s["name"]: s for s in c.subsystems()}
            for n in ("database", "stack"):
                assert subs[n]["restarts"] == 0 and subs[n]["state"] == "running", subs[n]  # no restart loop
        with OperatorClient(f"127.0.0.1:{dev['op_port']}", TOKEN, timeout_s=10.0) as c:
            tel = c.status()
        # truthful status: what runs, and why it does not walk
        stack = tel["stack"]
        assert stack["forwarded"]["up"] and stack["forwarded"]["rows_sent"] > 0
        assert tel["state"] == "PERCEPTION_ONLY" and "mainboard" in stack["actuation"]["reason"]
        assert stack["actuation"]["available"] is False and stack["mapping"] and stack["keyframes"] >= 2
        # the emulated robot has no camera and no HC-05: detection is off, and it says so
        assert not stack["artifacts"] and "artifacts: off (no stereo camera and no Bluetooth" in " ".join(
            stack["notes"]), stack["notes"]
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=60)
    finally:
        stop(p, halt, th)
        err.close()
    manager_log = (tmp_path / "launch.stderr").read_text()
    assert p.returncode == 0 and "Traceback" not in manager_log, manager_log[-3000:]
    assert "stopped" in out.strip().splitlines()[-1]
    for name in ("database", "stack"):
        log = (d / "out" / "launch" / "robot1" / f"{name}.log").read_text()
        assert "Traceback" not in log, log[-3000:]
