"""``minequad plan``: one cycle in a generated mine written to a Rerun file; bad input is one line."""

import subprocess
import sys

import pytest

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def mine_dir(tmp_path_factory):
    from minequad.worlds.mine import MineConfig, generate, write_mine

    out = tmp_path_factory.mktemp("mine")
    write_mine(generate(MineConfig(seed=1, length_m=60.0)), out)
    return out


def run(capsys, monkeypatch, *args):
    """``minequad plan ARGS`` in this process: (exit code, stderr)."""
    from minequad.cli import main

    monkeypatch.setattr(sys, "argv", ["minequad", "plan", *args])
    try:
        main()
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


def test_plan_writes_a_recording_with_the_maps_and_the_path(mine_dir, tmp_path, capsys, monkeypatch):
    rrd = tmp_path / "plan.rrd"
    code, err = run(capsys, monkeypatch, "--mine", str(mine_dir), "--pose", "5,0,0", "--direction", "1,0",
                    "--rrd", str(rrd))
    assert code == 0, err
    assert "ok at (5.00, 0.00, 0.00)" in err
    assert rrd.stat().st_size > 10_000
    # the recording holds the three maps, the paths and the robot, and Rerun reads it back
    printed = subprocess.run([sys.executable, "-m", "rerun", "rrd", "print", str(rrd)], capture_output=True,
                             text=True, timeout=120).stdout
    for entity in ("images/height_map", "images/costmap", "images/cspace_heading0", "world/path_pruned",
                   "world/path_dijkstra", "world/robot", "status"):
        assert f"/planner/{entity}" in printed, entity


@pytest.mark.parametrize("args, needle", [
    (["--pose", "1,2"], "--pose '1,2': expected 3 comma-separated numbers"),
    (["--direction", "0,0"], "--direction '0,0': must not be zero"),
    (["--set", "T_d=-1"], "T_d"),
])
def test_bad_input_is_one_line_naming_the_option(mine_dir, args, needle, capsys, monkeypatch):
    code, err = run(capsys, monkeypatch, "--mine", str(mine_dir), *args)
    assert code == 2
    assert needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_missing_mine_is_a_user_error(tmp_path, capsys, monkeypatch):
    code, err = run(capsys, monkeypatch, "--mine", str(tmp_path / "nope"))
    assert code == 2 and "no such directory" in " ".join(err.split()) and err.count("error:") == 1
    assert "Traceback" not in err
