"""``minequad sensors``: a short walk on a test terrain writes a Rerun file; bad input is one line."""

from __future__ import annotations

import subprocess
import sys

import pytest


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "minequad.cli", "sensors", *args], capture_output=True,
                          text=True, timeout=300)


def test_cli_records_every_stream(tmp_path):
    rrd = tmp_path / "walk.rrd"
    p = run("--terrain", "flat", "--duration", "0.6", "--set", "lidar.columns=512", "--rrd", str(rrd))
    assert p.returncode == 0, p.stderr
    assert rrd.stat().st_size > 100_000
    assert (tmp_path / "walk.sensors.yaml").is_file()  # the config the run used
    for stream in ("lidar 6", "imu 119", "stereo 3", "thermal 3", "tof_left 3", "odom 120"):
        assert stream in p.stdout.replace("\n", " "), p.stdout


def test_cli_bad_input_is_one_line(tmp_path, monkeypatch, capsys):
    from minequad.cli import main

    for args, words in [(("--terrain", "flat", "--twist", "1,2"), "--twist"),
                        (("--mine", str(tmp_path), ), "mine.json"),
                        (("--terrain", "flat", "--set", "lidar.columns=99"), "lidar.columns"),
                        (("--terrain", "flat", "--duration", "-1"), "--duration"),
                        ((), "exactly one of")]:
        monkeypatch.setattr(sys, "argv", ["minequad", "sensors", *args, "--rrd", str(tmp_path / "x.rrd")])
        with pytest.raises(SystemExit) as exit_:
            main()
        err = capsys.readouterr().err
        assert exit_.value.code == 2, (args, err)
        assert err.count("error") == 1 and words in " ".join(err.split()), err
    assert not (tmp_path / "x.rrd").exists()
