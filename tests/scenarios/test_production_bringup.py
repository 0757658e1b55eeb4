"""Scenario: production bring-up of the robot with its shipped configs, against emulated devices.

The deployment the systemd unit starts (`minequad launch run --config configs/launch.yaml` in
/opt/minequad): the shipped launch.yaml, stack.yaml, hardware.yaml and database.yaml, copied into a
deployment directory with only their addresses changed (loopback and free ports instead of 0.0.0.0,
5600 and 7301; the token file beside them instead of /etc/minequad) and the hardware config pointed at
`minequad hardware emulate` (a simulated Vision 60 in a mine behind its mainboard's MBLink, an OS-1 on
firmware 1.x, an HC-05, a ZED Mini and a Boson; the RGB + IR detector runs). The launch manager must
bring the database and the stack up with no restart loop and say truthfully what runs; on the
operator's go the robot walks, and its keyframes reach the robot's database server; SIGTERM stops it
all cleanly.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("mujoco")

from emulated import EmulatedRobot, emulate, generate_mine  # noqa: E402
from minequad.db.keys import generate  # noqa: E402
from minequad.operator import OperatorClient  # noqa: E402
from test_stack_process import free_port, keyframe_rows, until  # noqa: E402

pytestmark = pytest.mark.scenario

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "bring-up-token-0123456789abcdef"


def deployment(tmp_path: Path, emu: EmulatedRobot) -> tuple[Path, int]:
    """/opt/minequad as the robot would have it, with loopback addresses and the emulated devices."""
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
    hw = yaml.safe_load((d / "configs" / "hardware.yaml").read_text())
    shipped_missing = hw["missing_streams"]
    hw = emu.point(hw)
    hw["missing_streams"] = shipped_missing  # launch.yaml's stack command decides this, as on the robot
    (d / "configs" / "hardware.yaml").write_text(yaml.safe_dump(hw))
    (d / "operator.token").write_text(TOKEN + "\n")
    generate(["basestation", "robot1"], d / "out" / "keys")
    return d, op_port


def test_the_shipped_launch_config_brings_the_robot_up_and_it_walks_against_emulated_devices(tmp_path):
    emu = emulate(generate_mine(tmp_path / "mine"), tmp_path / "devices")
    d, op_port = deployment(tmp_path, emu)
    err = open(tmp_path / "launch.stderr", "w")  # noqa: SIM115 - the manager's log, read at the end
    p = subprocess.Popen([sys.executable, "-m", "minequad.cli", "launch", "run", "--config",
                          "configs/launch.yaml", "--set", "robot=robot1"], cwd=d, stdout=subprocess.PIPE,
                         stderr=err, text=True)
    try:
        first = p.stdout.readline()
        assert "operator link on" in first, first
        manager = first.split("operator link on ")[1].split(";")[0]
        with OperatorClient(manager, None, timeout_s=10.0) as c:
            def up() -> bool:
                assert p.poll() is None, (tmp_path / "launch.stderr").read_text()[-3000:]
                subs = {s["name"]: s for s in c.subsystems()}
                return all(subs[n]["state"] == "running" and subs[n]["ready"] for n in ("database", "stack"))

            until(up, 120.0, "the database and the stack never both came up", step_s=0.5)
            with OperatorClient(f"127.0.0.1:{op_port}", TOKEN, timeout_s=60.0) as robot:  # see above
                tel = robot.status()
                # truthful status: it can walk, on the mapper's odometry, detecting with the RGB + IR model
                stack = tel["stack"]
                assert tel["state"] == "START" and stack["actuation"]["available"] is True, tel
                notes = " ".join(stack["notes"])
                assert "odometry: the mapper's" in notes, notes
                assert "artifacts: on (artifact_segmenter.pt, RGB + IR" in notes, notes
                assert robot.go(time_limit_s=300)["state"] == "EXPLORE"
                # the stack's keyframes reach the robot's database server (through the forwarder's PUTs)
                # (on a fresh clone the planner's numba kernels compile first: about 30 s)
                until(lambda: keyframe_rows(d / "out" / "db" / "robot1.sqlite") >= 4, 180.0,
                      "no keyframes reached the robot's database", step_s=0.5)
                tel = robot.status()
                assert tel["state"] == "EXPLORE" and tel["mode"] == "walk" and not tel["fallen"], tel
                assert tel["stack"]["forwarded"]["up"] and tel["stack"]["forwarded"]["rows_sent"] > 0
            subs = {s["name"]: s for s in c.subsystems()}
            for n in ("database", "stack"):
                assert subs[n]["restarts"] == 0 and subs[n]["state"] == "running", subs[n]  # no restart loop
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=60)
        summary = emu.stop()
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
        emu.kill()
        err.close()
    manager_log = (tmp_path / "launch.stderr").read_text()
    assert p.returncode == 0 and "Traceback" not in manager_log, manager_log[-3000:]
    assert "stopped" in out.strip().splitlines()[-1]
    for name in ("database", "stack"):
        log = (d / "out" / "launch" / "robot1" / f"{name}.log").read_text()
        assert "Traceback" not in log, log[-3000:]
    assert summary["distance_m"] > 3.0 and summary["falls"] == 0 and summary["refused"] == 0, summary
