"""Team benchmark: three robots with distinct turn specifications against three with the same (empty)
one, in a mine whose first junction is a crossing (left, straight, right) 14 m from the staging area.

Both runs are the whole `minequad team` mission (kinematic fidelity, each robot's full stack, a
database node per robot and the basestation over CurveZMQ on loopback, sync gated by the simulated
radio), deployed one by one with decreasing time limits, for the same simulated time:

- ours: turns "L", "R" and none (straight) - the paper's way of sending robots down different drifts;
- baseline: no turns for anyone: every robot follows the drift ahead.

Figures per run: unique drift length explored (``explored_union_m``: drift centreline within 30 m and in
sight of some robot's path), the sum over robots, redundancy (sum / union), the same for the
drift centreline each robot walked (within 3 m of its path: ``walked_*``, where following one
another adds nothing), turns taken, the fraction of the keyframes written on the robots that the
basestation holds at the end, bytes moved by every sync channel, the SubT score of the basestation,
and rtf (simulated / wall seconds). The two runs go in parallel (``--workers``). The mine is
generated once under ``--cache``. Prints one JSON object last. Run it as
``python -P benchmarks/team.py`` while another file in ``benchmarks/`` shadows a standard-library
module name (``-P``: the script's directory does not go first on ``sys.path``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

# staging 1 -> entrance 2 -> crossing 3 -> three drifts (two of them going on)
TOPOLOGY = "FROM,TO,LENGTH,NOTES\n1,2,6,\n2,3,8,\n3,4,30,\n3,5,30,\n3,6,30,\n4,7,20,\n6,8,20,\n"


def cli(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "200", "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "minequad.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def mine(cache: Path, seed: int) -> Path:
    d = cache / f"cross-{seed}"
    if (d / "mine.json").is_file():
        return d
    cache.mkdir(parents=True, exist_ok=True)
    topo = cache / "cross.csv"
    topo.write_text(TOPOLOGY)
    r = cli(
        "mine",
        "generate",
        "--topology",
        str(topo),
        "--out",
        str(d),
        "--seed",
        str(seed),
        "--set",
        "voxel_m=0.45",
        "--set",
        "n_artifacts=6",
    )
    if r.returncode:
        sys.exit(f"mine generation failed: {r.stderr.strip()[-400:]}")
    return d


def run(mine_dir: Path, out: Path, turns: str, args) -> dict:
    r = cli(
        "team",
        "--mine",
        str(mine_dir),
        "--out",
        str(out),
        "--robots",
        "3",
        "--duration",
        str(args.duration),
        "--turns",
        turns,
        "--start-delays",
        args.start_delays,
        "--time-limits",
        args.time_limits,
        # the two runs go in parallel, one process each; exploration and sync are measured, not detection
        "--workers",
        "0",
        "--set",
        "artifacts=false",
    )
    if r.returncode:
        sys.exit(f"team run {out.name} failed: {r.stderr.strip()[-800:]}")
    rep = json.loads((out / "report.json").read_text())
    return {
        "turns": turns,
        "explored_union_m": rep["explored_union_m"],
        "explored_sum_m": rep["explored_sum_m"],
        "redundancy": rep["redundancy"],
        "walked_union_m": rep["walked_union_m"],
        "walked_redundancy": rep["walked_redundancy"],
        "turns_taken": {k: "".join(v["turns_taken"]) for k, v in rep["robots"].items()},
        "distance_m": {k: v["distance_m"] for k, v in rep["robots"].items()},
        "falls": sum(v["falls"] for v in rep["robots"].values()),
        "keyframes_delivered": rep["keyframes_delivered"],
        "keyframes_written": sum(v["written"]["keyframe"] for v in rep["robots"].values()),
        "sync_bytes": rep["sync_bytes"]["sent"] + rep["sync_bytes"]["received"],
        "sync_payload_bytes": rep["sync_bytes"]["payload"],
        "score": (rep["basestation"] or {}).get("score", 0),
        "rtf": rep["rtf"],
        "wall_s": rep["wall_s"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=50.0, help="simulated seconds per run")
    ap.add_argument("--start-delays", default="0,5,10")
    ap.add_argument("--time-limits", default="60,50,40")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/minequad-bench-team"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    m = mine(args.cache, args.seed)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    runs = {"ours": "L;R;", "baseline": ";;"}
    with ThreadPoolExecutor(args.workers) as pool:
        futs = {k: pool.submit(run, m, args.cache / f"run-{stamp}-{k}", t, args) for k, t in runs.items()}
        res = {k: f.result() for k, f in futs.items()}
    o, b = res["ours"], res["baseline"]
    print(
        json.dumps(
            {
                "benchmark": "team",
                "mine": str(m),
                "robots": 3,
                "duration_s": args.duration,
                "start_delays_s": args.start_delays,
                "time_limits_s": args.time_limits,
                "explored_union_m": o["explored_union_m"],
                "explored_union_m_baseline": b["explored_union_m"],
                "redundancy": o["redundancy"],
                "redundancy_baseline": b["redundancy"],
                "keyframes_delivered": o["keyframes_delivered"],
                "keyframes_delivered_baseline": b["keyframes_delivered"],
                "sync_bytes": o["sync_bytes"],
                "sync_bytes_baseline": b["sync_bytes"],
                "rtf": o["rtf"],
                "rtf_baseline": b["rtf"],
                "ours": o,
                "baseline": b,
                "bench_wall_s": round(time.perf_counter() - t0, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
