"""Scenario: the robot's unchanged hardware code path walks a mine, against the device emulator.

`minequad hardware emulate --mine DIR` (a simulated Vision 60 behind MBLink, an OS-1 on firmware 1.x, an
HC-05, a ZED Mini and a Boson) and `minequad stack run --backend hardware` with the shipped
`configs/hardware-emulated.yaml`
(only its ports moved to free ones), each its own process, on loopback: the robot stands up, walks the
drift at least 10 m on the mapper's odometry, its keyframes reach its database, and an operator ESTOP
sits it within half a second.
"""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

pytest.importorskip("mujoco")

from emulated import CLI, emulate, generate_mine  # noqa: E402
from minequad.operator import OperatorClient  # noqa: E402
from test_stack_process import keyframe_rows, until  # noqa: E402

pytestmark = pytest.mark.scenario
ROOT = Path(__file__).resolve().parents[2]
WALK_S = 30.0


def moved_m(tel: dict) -> float:
    """How far the robot's own (mapper) pose is from the start."""
    return float(sum(v * v for v in tel["pose"]["position"][:2]) ** 0.5) if "pose" in tel else 0.0


def test_the_hardware_stack_walks_the_emulated_robot_and_an_operator_estop_sits_it(tmp_path):
    emu = emulate(generate_mine(tmp_path / "mine"), tmp_path / "devices")
    hw = yaml.safe_load((ROOT / "configs" / "hardware-emulated.yaml").read_text())
    hw_shipped = {k: dict(v) if isinstance(v, dict) else v for k, v in hw.items()}
    (tmp_path / "hardware.yaml").write_text(yaml.safe_dump(emu.point(hw)))
    for dev in ("ouster", "mainboard"):  # the shipped file already points at loopback: only ports move
        assert hw_shipped[dev]["host"] == "127.0.0.1", dev
    stack = None
    db = tmp_path / "robot1.sqlite"
    try:
        stack = subprocess.Popen(
            [*CLI, "stack", "run", "--backend", "hardware", "--hardware-config",
             str(tmp_path / "hardware.yaml"), "--db", str(db), "--set", "stack.auto_go_s=1",
             "--set", "artifacts.enabled=false"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        first = stack.stdout.readline()
        assert "operator link on" in first, first + stack.stderr.read()[-3000:]
        assert "odometry: the mapper's" in first and "planner: no ToF cameras" in first, first
        endpoint = first.split("operator link on ")[1].split(";")[0]
        # a fresh clone: the stack answers nothing while the first planner cycle compiles (about 30 s)
        with OperatorClient(endpoint, None, timeout_s=60.0) as c:
            until(lambda: c.status()["state"] == "EXPLORE", 120.0, "the robot never set off", step_s=0.5)
            # on a fresh clone the planner's first cycle compiles its numba kernels (about 30 s) first
            until(lambda: moved_m(c.status()) > 1.0, 120.0, "the robot never walked", step_s=0.5)
            time.sleep(WALK_S)
            tel = c.status()
            assert tel["mode"] == "walk" and not tel["fallen"], tel
            assert 45.0 < tel["battery_v"] <= 50.4  # the mainboard's SYS_STATUS, through the stack
            t0 = time.monotonic()
            res = c.estop()
            assert res["state"] == "ESTOP", res
            until(lambda: c.status()["mode"] == "estop", 2.0, "the mainboard never sat", step_s=0.02)
            sat_s = time.monotonic() - t0
        assert sat_s < 0.5, sat_s
        assert keyframe_rows(db) >= 5
        stack.send_signal(signal.SIGTERM)
        out, err = stack.communicate(timeout=60)
        assert stack.returncode == 0 and "Traceback" not in err, err[-3000:]
        summary = emu.stop()
    finally:
        if stack is not None and stack.poll() is None:
            stack.kill()
            stack.communicate()
        emu.kill()
    assert summary["distance_m"] >= 10.0, summary
    assert summary["modes"]["stand"] >= 1 and summary["modes"]["walk"] >= 1 and summary["refused"] == 0
    assert summary["modes"]["sit"] >= 1 and summary["falls"] == 0  # the ESTOP, held by the driver: SIT
    assert summary["params"] >= 2 and summary["os1"]["tcp get_beam_intrinsics"] == 1
    assert summary["hc05"]["AT+INQ"] >= 1  # the Bluetooth inquiries went over the pty
    assert summary["zed"]["readers"] == 1 and summary["zed"]["frames"] >= 100  # 5 Hz into the ZED driver
    assert summary["boson"]["frames_written"] >= 100 and summary["boson"]["ffc"] == 1  # video + control
