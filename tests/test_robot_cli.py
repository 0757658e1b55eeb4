"""``minequad walk`` end to end: output table, Rerun recording, one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

RERUN = Path(sys.executable).parent / "rerun"


def walk(*args: str) -> subprocess.CompletedProcess:
    env = {"MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin", "COLUMNS": "120"}
    return subprocess.run([sys.executable, "-m", "minequad.cli", "walk", *args], capture_output=True,
                          text=True, timeout=120, env=env)


def test_walk_prints_commanded_and_achieved_and_writes_a_recording(tmp_path):
    rrd = tmp_path / "walk.rrd"
    out = walk("--terrain", "flat", "--twist", "0.5,0,0", "--duration", "4", "--fidelity", "kinematic",
               "--rrd", str(rrd))
    assert out.returncode == 0, out.stderr
    row = next(line for line in out.stdout.splitlines() if "robot1" in line)
    cells = [c.strip() for c in row.strip("│┃ ").split("│")]
    assert cells[1] == "0.50 0.00 0.00"
    achieved = [float(v) for v in cells[2].split()]
    assert abs(achieved[0] - 0.5) < 0.05
    assert 1.2 < float(cells[3]) < 2.2 and cells[4] == "0"
    assert rrd.stat().st_size > 10_000
    printed = subprocess.run([str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True,
                             timeout=60)
    assert printed.returncode == 0
    for entity in ("/world/robot1/feet", "/world/robot1/trunk/box", "/world/robot1/legs", "/world/ground/0"):
        assert entity in printed.stdout


@pytest.mark.parametrize("args, message", [
    (("--twist", "1,2"), "--twist"),
    (("--terrain", "lava"), "unknown terrain"),
    (("--fidelity", "magic"), "--fidelity"),
    (("--mine", "/nonexistent", "--fidelity", "kinematic"), "mine.json"),
    (("--set", "gait.period=5"), "gait.period"),
    (("--viewer",), "display"),
    (("--planner", "--twist", "1,0,0"), "--planner"),
    (("--direction", "1,0"), "--planner"),
    (("--planner", "--direction", "0,0"), "--direction"),
])
def test_walk_bad_input_is_one_clear_line(args, message):
    out = walk(*args, "--duration", "1")
    assert out.returncode == 2
    assert message in out.stderr and "Traceback" not in out.stderr


def test_walk_under_the_planner_moves_and_plans():
    out = walk("--terrain", "flat", "--planner", "--direction", "1,1", "--duration", "6",
               "--fidelity", "kinematic")
    assert out.returncode == 0, out.stderr
    assert "planner toward (0.71, 0.71)" in out.stdout
    row = next(line for line in out.stdout.splitlines() if "robot1" in line)
    cells = [c.strip() for c in row.strip("│┃ ").split("│")]
    assert cells[1] == "planner" and float(cells[3]) > 1.5 and cells[4] == "0"
    cycles = dict(part.rsplit(" ", 1) for part in out.stdout.split("planner cycles: ")[1].splitlines()[0]
                  .split(", "))
    assert int(cycles["OK"]) > 40
