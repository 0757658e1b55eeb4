"""``minequad explore``: bad input is one clear line (exit 2); a short run writes its outputs."""

import json
import os
import subprocess
import sys

import pytest


def explore(*args, timeout=300):
    env = {**os.environ, "COLUMNS": "400"}  # rich wraps at the terminal width
    return subprocess.run(
        [sys.executable, "-m", "minequad.cli", "explore", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--turns", "L,Q"], "--turns: item 2 'Q' is not L or R"),
        (["--time-limit", "-5"], "--time-limit: must be positive"),
        (["--fidelity", "fast"], "--fidelity: 'fast' is not kinematic or dynamic"),
    ],
)
def test_bad_arguments_are_one_line_errors(tmp_path, extra, message):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "mine.json").write_text("{}")
    r = explore("--mine", str(tmp_path / "mine"), "--out", str(tmp_path / "run"), *extra)
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_missing_mine_and_bad_config_name_file_and_field(tmp_path):
    r = explore("--mine", str(tmp_path / "nowhere"), "--out", str(tmp_path / "run"))
    assert r.returncode == 2 and "no mine.json" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "mine.json").write_text("{}")
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("mission:\n  exploration:\n    detection:\n      threshold_m: -1\n")
    r = explore("--mine", str(tmp_path / "mine"), "--out", str(tmp_path / "run"), "--config", str(cfg))
    assert r.returncode == 2 and f"{cfg}:4: mission.exploration.detection.threshold_m" in r.stderr


@pytest.mark.slow
def test_a_short_run_writes_report_recording_and_config(tmp_path):
    mine = tmp_path / "mine"
    g = subprocess.run(
        [
            sys.executable,
            "-m",
            "minequad.cli",
            "mine",
            "generate",
            "--out",
            str(mine),
            "--seed",
            "3",
            "--length-m",
            "80",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert g.returncode == 0, g.stderr
    out = tmp_path / "run"
    r = explore(
        "--mine", str(mine), "--out", str(out), "--duration", "8", "--time-limit", "4", "--turns", "L"
    )
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    for k in (
        "distance_m",
        "explored_length_m",
        "junctions",
        "turns_requested",
        "turns_taken",
        "returned_to_base",
        "final_distance_to_start_m",
        "states",
        "falls",
        "rtf",
    ):
        assert k in rep
    assert rep["turns_requested"] == ["L"] and rep["distance_m"] > 0.5
    assert [s["state"] for s in rep["states"]][:3] == ["START", "EXPLORE", "MOVEBASE"]
    assert (out / "recording.rrd").stat().st_size > 10_000 and (out / "config.yaml").exists()
