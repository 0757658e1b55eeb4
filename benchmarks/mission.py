"""Mission benchmark: the team mission at its real load, in robot worker processes against one process.

NIOSH EX (generated under ``--cache``), kinematic robots, artifact detection on and so every sensor the
stack reads: LiDAR, both ToF cameras, T265, IMU, the ZED pair with SGBM, the Boson, Bluetooth and the
radio. The robots leave 5 s apart; every run simulates ``--warmup`` seconds (until all robots are out)
and then the measured window of ``--window`` seconds. In one run:

- 1 robot in a worker (``rtf_1_full``);
- 3 robots in worker processes, one per robot (``rtf_3_full``: the default), and where the machine
  has more than one core in one and in two worker processes (``rtf_3_one_worker``,
  ``rtf_3_two_workers``: how rtf scales with processes on these cores);
- 3 robots in this one process (``--workers 0``, ``rtf_3_single_process``): the baseline.

rtf is simulated over wall seconds in the window; ``speedup_3 = rtf_3_full / rtf_3_single_process``.
``cpu_s_per_robot_sim_s`` is the robots' CPU seconds in the window (every process) per robot and
simulated second, with its breakdown by part (measuring each stream, each node, each stream's
subscribers). ``deterministic``: the single-process run and the workers' run (same seed, same
duration) give the same report figures and the same rows in every database. ``--window-single``
shortens the baseline's window (rtf is per simulated second), but then ``deterministic`` is not
measured. Prints one JSON object last.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

# report keys that measure the machine, not the mission
_MACHINE = {"wall_s", "rtf", "cpu_s", "cpu_by_part", "workers"}


def mine(cache: Path) -> Path:
    d = cache / "niosh-ex"
    if not (d / "mine.json").is_file():
        subprocess.run([sys.executable, "-m", "minequad.cli", "mine", "generate", "--preset", "niosh-ex",
                        "--out", str(d)], check=True, capture_output=True)
    return d


def _figures(x):
    """The report without the machine's figures (wall time, rtf, CPU, worker count)."""
    if isinstance(x, dict):
        return {k: _figures(v) for k, v in x.items() if k not in _MACHINE}
    if isinstance(x, list):
        return [_figures(v) for v in x]
    return x


def run(mine_dir: Path, n: int, workers: int, warmup: float, window: float, out: Path) -> dict:
    from minequad.db.store import Database
    from minequad.runconfig import load_run_config
    from minequad.team import mission as tm
    from minequad.team.cli import apply_cli

    cfg = load_run_config("team", None, ["artifacts=true"])
    cfg = apply_cli(cfg, n, None, None, ",".join(str(5.0 * i) for i in range(n)))
    t_build = time.perf_counter()
    team = tm.build(mine_dir, cfg, out, n, workers=workers)
    build_s = time.perf_counter() - t_build
    try:
        tm.run(team, warmup)
        c0, w0 = tm.cpu(team), time.perf_counter()
        tm.run(team, window)
        wall, c1 = time.perf_counter() - w0, tm.cpu(team)
        rep = tm.report(team)
    finally:
        team.close()
    parts: dict[str, float] = {}
    for r in c1:
        for k, v in c1[r].items():
            parts[k] = parts.get(k, 0.0) + v - c0[r].get(k, 0.0)
    robot_s = n * window
    total = parts.pop("total")
    prints = {}
    for name in [*rep["robots"], "basestation"]:
        db = Database(out / "db" / f"{name}.sqlite", name)
        prints[name] = db.fingerprint()
        db.close()
    base = rep["basestation"] or {}
    return {
        "robots": n,
        "workers": workers,
        "build_s": round(build_s, 1),
        "window_s": window,
        "wall_s": round(wall, 1),
        "rtf": round(window / wall, 3),
        "cpu_s_per_robot_sim_s": round(total / robot_s, 3),
        "cpu_by_part_per_robot_sim_s": {k: round(v / robot_s, 3) for k, v in
                                        sorted(parts.items(), key=lambda kv: -kv[1]) if v / robot_s >= 0.005},
        "mission_process_cpu_s_per_sim_s": round(rep["cpu_s"]["mission"] / team.sim_s, 3),
        "score": base.get("score", 0),
        "reports": base.get("reports", 0),
        "explored_union_m": rep["explored_union_m"],
        "figures": _figures(rep),
        "db": prints,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "minequad-bench")
    ap.add_argument("--warmup", type=float, default=12.0, help="simulated s before the window")
    ap.add_argument("--window", type=float, default=20.0, help="measured simulated s")
    ap.add_argument("--window-single", type=float, default=None,
                    help="the single-process baseline's window (default: --window)")
    a = ap.parse_args()
    mine_dir = mine(a.cache)
    cores = len(os.sched_getaffinity(0))
    work = Path(tempfile.mkdtemp(prefix="mission-", dir=a.cache))
    runs = {}
    runs["1_full"] = run(mine_dir, 1, 1, a.warmup, a.window, work / "1")
    runs["3_full"] = run(mine_dir, 3, 3, a.warmup, a.window, work / "3")
    if cores > 1:  # scaling with cores: the three robots in one worker process, and in two
        runs["3_one_worker"] = run(mine_dir, 3, 1, a.warmup, a.window, work / "3w1")
        runs["3_two_workers"] = run(mine_dir, 3, 2, a.warmup, a.window, work / "3w2")
    single_window = a.window_single or a.window
    runs["3_single_process"] = run(mine_dir, 3, 0, a.warmup, single_window, work / "3w0")
    for k, v in runs.items():
        print(k, json.dumps({x: y for x, y in v.items() if x not in ("figures", "db")}), file=sys.stderr)
    same_length = single_window == a.window
    deterministic = (runs["3_full"]["figures"] == runs["3_single_process"]["figures"]
                     and runs["3_full"]["db"] == runs["3_single_process"]["db"]) if same_length else None
    full, single = runs["3_full"], runs["3_single_process"]
    print(json.dumps({
        "mine": "niosh-ex",
        "cores": cores,
        "warmup_s": a.warmup,
        "window_s": a.window,
        "rtf_1_full": runs["1_full"]["rtf"],
        "rtf_3_full": full["rtf"],
        "rtf_3_one_worker": runs.get("3_one_worker", {}).get("rtf"),
        "rtf_3_two_workers": runs.get("3_two_workers", {}).get("rtf"),
        "rtf_3_single_process": single["rtf"],
        "speedup_3": round(full["rtf"] / single["rtf"], 3),
        "cpu_s_per_robot_sim_s": full["cpu_s_per_robot_sim_s"],
        "cpu_by_part_per_robot_sim_s": full["cpu_by_part_per_robot_sim_s"],
        "cpu_s_per_robot_sim_s_single_process": single["cpu_s_per_robot_sim_s"],
        "mission_process_cpu_s_per_sim_s": full["mission_process_cpu_s_per_sim_s"],
        "score_3": full["score"],
        "reports_3": full["reports"],
        "explored_union_m_3": full["explored_union_m"],
        "deterministic": deterministic,
    }))


if __name__ == "__main__":
    main()
