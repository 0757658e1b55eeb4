"""Exploration benchmark: the whole single-robot stack, closed loop, in seeded random mines and the
NIOSH Experimental course.

Each mission is one robot from the staging area (kinematic fidelity, LiDAR + IMU + both ToF + T265 at
their default rates, the atlas mapper every sweep, the terrain planner at 10 Hz, exploration every
sweep), with a seeded random turn specification: explore for ``--time-limit`` seconds, then return to
base. Scored against the mine's ground-truth topology (minequad.exploration.groundtruth):

- branch detection precision / recall: the frontiers at a junction against its real branches (all but
  the one the robot came by), 25 deg tolerance, pooled over (a) open-loop approaches: the LiDAR model
  walked 12 m down a drift centreline into every junction of every mine (``--approaches`` incoming
  drifts each, one on NIOSH EX; every second sweep of a 1 m/s walk: 0.2 m, 0.2 s apart), scored at the
  junction centre, and (b) the closed-loop missions' junctions, at the moment of closest approach.
  The baseline is the untracked per-sweep centroids (no EKF, no backtrack suppression) scored the
  same way at the same instants;
- turn compliance, over the open-loop approaches: each approach queues one turn (L and R alternating)
  and runs the exploration behaviour (minequad.exploration.behaviour.Explorer) on the tracked
  frontiers as the LiDAR walks in; at the junction centre the turn must have been popped and the
  tunnel followed must be a real branch on that side (relative to the way in, from the ground-truth
  topology). Approaches with no branch on the queued side do not count, but a turn popped there is a
  false pop. The baseline is the same behaviour without junction evidence (no persistence, no
  separation: the pop rule before it). ``turn_compliance_closed_loop``: the missions' turn spec
  replayed on the true topology against the drift the robot left by;
- return to base: within 3 m of the start before the time limit plus the walk-back allowance
  (``--walkback-factor`` x time limit) runs out, having gone at least 5 m (a robot that never left the
  staging area is not a success; such missions are listed, with whether the mine's ray-cast mesh has
  a floor under the staging area at all);
- metres explored per minute (drift centreline within 30 m and in line of sight of the trajectory);
- rtf: simulated over wall-clock seconds of the whole stack (rtf_cpu: over process CPU seconds, for
  a machine shared with other work).

Closed-loop coverage (``--parts coverage,team``), beyond the paper: the robot keeps a global frontier
memory and walks to the nearest remembered frontier when its local choice runs out, returns when the
way home would outlast its time limit, and a team shares frontiers, claims and trails through the
database (minequad.exploration.frontiers, .team):

- single robot, ``--coverage-mines`` unseen random mines (seeds 5001..; loops and dead ends) plus
  NIOSH EX, ``--coverage-limit`` seconds, ours against the paper's behaviour (``global_frontiers`` and
  ``time_aware_return`` off) in the same run, same mines, same seeds and turn specs:
  ``coverage_fraction`` (drift centreline walked within ``--coverage-radius`` m, over the mine's
  total), ``time_used_fraction`` (from the go until back at base, or the run's end, over the limit,
  at most 1: the time put to work rather than spent standing at base; ``explore_fraction`` is the time until
  heading home), ``rtb_success_rate`` (at base within the limit + ``--coverage-slack`` s);
  ``coverage_ratio`` (walked metres, ours over the paper's) over all mines and
  ``coverage_ratio_dead_end_mines`` over those where the paper's robot gave up at a dead end (on the
  others it explores up to its limit and walks home after it, late; ours must be back by then);
- team: 3 robots (the paper's staggered deployment and turn specs), ``--team-duration`` seconds on
  ``--team-mines`` random mines (seeds 5101..), ours against the same robots without shared
  frontiers (``team_frontiers`` off): union walked coverage and redundancy (sum over robots / union).

Sizing, to run in minutes on 2 cores: small mines (``--length-m``, default 200 m, generated once
and cached under ``--cache``), a short time limit (default 30 s: enough to reach and pass the first
junction, which the generator puts ~12 m from the staging area), missions two at a time
(``--workers``). Prints one JSON object as the last line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def ensure_mine(cache: Path, name: str, args: list[str]) -> Path:
    out = cache / name
    if not (out / "mine.json").exists():
        subprocess.run(
            [sys.executable, "-m", "minequad.cli", "mine", "generate", "--out", str(out), *args],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    return out


def mission(job: dict) -> dict:
    import logging

    logging.basicConfig(level=logging.ERROR)
    import numpy as np

    from minequad.exploration import mission as mi
    from minequad.runconfig import RunConfig

    cfg = RunConfig.model_validate({"sim": {"seed": job["seed"], "fidelity": "kinematic"}})
    m = mi.build(Path(job["mine"]), job["time_limit"], job["turns"], cfg)
    mi.run(m, job["duration"])
    rep = mi.explore_report(m)
    m.close()
    rep["name"] = job["name"]
    # Diagnostic: is there rock under the staging area in the ray-cast mesh (what LiDAR and ToF see)?
    start = np.asarray(m.mine.meta["start"]["position"], float)
    o = np.array([start + [dx, 0.0, 1.0] for dx in (1.0, 3.0, 5.0)])
    down, _ = m.mine.rock_scene.cast(o, np.tile([0.0, 0.0, -1.0], (3, 1)))
    rep["floor_in_ray_mesh_at_start"] = bool(np.isfinite(down).all())
    return rep


def drift_length(graph) -> float:
    import numpy as np

    return float(sum(np.linalg.norm(np.diff(np.asarray(e["polyline"], float)[:, :2], axis=0), axis=1).sum()
                     for _, _, e in graph.edges(data=True)))


def coverage_job(job: dict) -> dict:
    """One robot, ours or the paper's behaviour, until back at base or the run's end."""
    import logging

    logging.basicConfig(level=logging.ERROR)
    import numpy as np

    from minequad.exploration import groundtruth as gt
    from minequad.exploration import mission as mi
    from minequad.runconfig import RunConfig

    ours = job["variant"] == "ours"
    cfg = RunConfig.model_validate({
        "sim": {"seed": job["seed"], "fidelity": "kinematic"},
        "mission": {"exploration": {"global_frontiers": ours, "time_aware_return": ours}},
    })
    m = mi.build(Path(job["mine"]), job["time_limit"], job["turns"], cfg)
    mi.run(m, job["duration"])
    rep = mi.explore_report(m)
    m.close()
    g = m.mine.graph()
    true = np.array(m.trace.true, float).reshape(-1, 4)[:, :3]
    walked, _ = gt.walked(g, [true], job["radius"])
    total = drift_length(g)
    go = rep["explore_started_s"] or 0.0
    t_end = m.trace.t[-1] if m.trace.t else go
    first = {}
    for s in rep["states"]:
        first.setdefault(s["state"], s)
    home_at = first["MOVEBASE"]["t"] if "MOVEBASE" in first else t_end
    base_at = first["ATBASE"]["t"] if "ATBASE" in first else None
    limit = job["time_limit"]
    events = [e["event"] for e in rep["events"]]
    return {
        "name": job["name"],
        "variant": job["variant"],
        "turns": job["turns"],
        "coverage_fraction": round(walked / total, 3),
        "walked_m": round(walked, 1),
        "total_m": round(total, 1),
        "explore_fraction": round((home_at - go) / limit, 3),
        "time_used_fraction": round(min(((base_at if base_at is not None else t_end) - go) / limit, 1.0), 3),
        "returned": bool(rep["returned_to_base"] and base_at is not None
                         and base_at - go <= limit + job["slack"]),
        "back_at_s": None if base_at is None else round(base_at - go, 1),
        "return_reason": first["MOVEBASE"]["reason"] if "MOVEBASE" in first else None,
        "frontiers_visited": sum(e.startswith("at frontier") for e in events),
        "frontier_walks": sum("heading for frontier" in e for e in events),
        "dead_ends": sum("untraversable" in e or "no traversable" in e for e in events),
        "falls": rep["falls"],
        "rtf": rep["rtf"],
        "sim_s": rep["sim_s"],
    }


def team_job(job: dict) -> dict:
    """One `minequad team` run (3 robots, their own processes' worth of stack in one), ours or without
    shared frontiers."""
    env = {**os.environ, "COLUMNS": "200", "OPENBLAS_NUM_THREADS": "1"}
    out = Path(job["out"])
    r = subprocess.run(
        [sys.executable, "-m", "minequad.cli", "team", "--mine", job["mine"], "--out", str(out),
         "--robots", "3", "--duration", str(job["duration"]), "--turns", job["turns"],
         "--start-delays", job["delays"], "--time-limits", job["limits"], "--workers", "0",
         "--set", "artifacts=false",
         "--set", f"mission.exploration.team_frontiers={str(job['variant'] == 'ours').lower()}"],
        capture_output=True, text=True, env=env, timeout=job["duration"] * 20,
    )
    if r.returncode:
        sys.exit(f"team run {out} failed: {r.stderr.strip()[-800:]}")
    from minequad.worlds import load_mine

    rep = json.loads((out / "report.json").read_text())
    total = drift_length(load_mine(Path(job["mine"])).graph())
    return {
        "name": job["name"],
        "variant": job["variant"],
        "team_coverage_fraction": round(rep["walked_union_m"] / total, 3),
        "walked_union_m": rep["walked_union_m"],
        "walked_redundancy": rep["walked_redundancy"],
        "total_m": round(total, 1),
        "returned": {k: v["returned_to_base"] for k, v in rep["robots"].items()},
        "turns_taken": {k: "".join(v["turns_taken"]) for k, v in rep["robots"].items()},
        "rtf": rep["rtf"],
        "wall_s": rep["wall_s"],
    }


def coverage_summary(res: list[dict]) -> dict:
    """The single-robot figures over the missions of both variants (same mines, same order)."""
    import numpy as np

    ours = [r for r in res if r["variant"] == "ours"]
    paper = [r for r in res if r["variant"] == "paper"]
    mean = lambda rs, k: round(float(np.mean([r[k] for r in rs])), 3) if rs else None  # noqa: E731
    unfinished = [r for r in ours if r["coverage_fraction"] < 0.95]
    # the mines where the paper's robot gave up at a dead end (the case) ...
    dead = [(o, p) for o, p in zip(ours, paper, strict=True)
            if p["return_reason"] == "no traversable frontier left"]
    # ... and the others: it explored up to its limit and then walked home (late), ours had to be home
    return {
        "coverage_fraction": mean(ours, "coverage_fraction"),
        "baseline_coverage_fraction": mean(paper, "coverage_fraction"),
        "coverage_ratio": ratio(sum(r["walked_m"] for r in ours), sum(r["walked_m"] for r in paper)),
        "coverage_ratio_dead_end_mines": ratio(sum(o["walked_m"] for o, _ in dead),
                                               sum(p["walked_m"] for _, p in dead)),
        "dead_end_mines": [o["name"] for o, _ in dead],
        "coverage_ratio_per_mine": {o["name"]: ratio(o["walked_m"], p["walked_m"])
                                    for o, p in zip(ours, paper, strict=True)},
        "time_used_fraction": mean(unfinished or ours, "time_used_fraction"),
        "baseline_time_used_fraction": mean(paper, "time_used_fraction"),
        "explore_fraction": mean(ours, "explore_fraction"),
        "baseline_explore_fraction": mean(paper, "explore_fraction"),
        "rtb_success_rate": ratio(sum(r["returned"] for r in ours), len(ours)),
        "baseline_rtb_success_rate": ratio(sum(r["returned"] for r in paper), len(paper)),
        "coverage_missions": len(ours),
    }


def coverage_parts(args, parts: set[str]) -> dict:
    """The closed-loop coverage figures (single robot and team), ours against the baselines."""
    import numpy as np

    rng = np.random.default_rng(args.seed + 17)
    out: dict = {}
    t0 = time.perf_counter()
    if "coverage" in parts:
        jobs = []
        mines = [(f"random_{int(args.coverage_length_m)}_{5001 + i}",
                  ["--seed", str(5001 + i), "--length-m", str(args.coverage_length_m)], 5001 + i)
                 for i in range(args.coverage_mines)]
        if not args.no_niosh:
            mines.append(("niosh-ex", ["--preset", "niosh-ex"], args.seed))
        for name, gen, seed in mines:
            d = ensure_mine(args.cache, name, gen)
            turns = [str(t) for t in rng.choice(["L", "R"], 2)]
            for variant in ("ours", "paper"):
                jobs.append({"name": name, "mine": str(d), "seed": seed, "turns": turns, "variant": variant,
                             "time_limit": args.coverage_limit, "slack": args.coverage_slack,
                             "radius": args.coverage_radius,
                             "duration": args.go_at + args.coverage_limit * args.coverage_run_factor})
        with ProcessPoolExecutor(args.workers) as pool:
            res = list(pool.map(coverage_job, jobs))
        for r in res:
            print(json.dumps({"coverage_mission": r}), file=sys.stderr)
        out.update(coverage_summary(res))
        out.update({
            "coverage_limit_s": args.coverage_limit,
            "coverage_wall_s": round(time.perf_counter() - t0, 1),
        })
    if "team" in parts:
        t1 = time.perf_counter()
        stamp = time.strftime("%Y%m%d-%H%M%S")
        jobs = []
        for i in range(args.team_mines):
            s = 5101 + i
            d = ensure_mine(args.cache, f"random_{int(args.coverage_length_m)}_{s}",
                            ["--seed", str(s), "--length-m", str(args.coverage_length_m)])
            for variant in ("ours", "unshared"):
                jobs.append({"name": d.name, "mine": str(d), "variant": variant, "turns": args.team_turns,
                             "delays": args.team_delays, "limits": args.team_limits,
                             "duration": args.team_duration,
                             "out": str(args.cache / f"team-{stamp}-{s}-{variant}")})
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(args.workers) as pool:
            res = list(pool.map(team_job, jobs))
        for r in res:
            print(json.dumps({"team_mission": r}), file=sys.stderr)
        ours = [r for r in res if r["variant"] == "ours"]
        base = [r for r in res if r["variant"] == "unshared"]
        out.update({
            "team_coverage_fraction": round(float(np.mean([r["team_coverage_fraction"] for r in ours])), 3),
            "team_baseline_coverage_fraction": round(float(np.mean([r["team_coverage_fraction"]
                                                                    for r in base])), 3),
            "team_coverage_ratio": ratio(sum(r["walked_union_m"] for r in ours),
                                         sum(r["walked_union_m"] for r in base)),
            "team_redundancy": round(float(np.mean([r["walked_redundancy"] or 0 for r in ours])), 3),
            "team_baseline_redundancy": round(float(np.mean([r["walked_redundancy"] or 0 for r in base])), 3),
            "team_returned": f"{sum(sum(r['returned'].values()) for r in ours)}/{3 * len(ours)}",
            "team_duration_s": args.team_duration,
            "team_wall_s": round(time.perf_counter() - t1, 1),
        })
    return out


def approach_scores(
    mine_dir: Path, rng, approaches: int, step_m: float, dt_s: float, lead_m: float, cfg
) -> dict:
    """Open loop: walk the LiDAR along a drift centreline into each junction (every junction of the
    mine, ``approaches`` incoming drifts each), detect + track + suppress the way back, and score the
    frontiers at the junction against the real branches; the untracked per-sweep centroids likewise."""
    import networkx as nx
    import numpy as np

    from minequad.exploration import groundtruth as gt
    from minequad.exploration import tunnels as tu
    from minequad.exploration.behaviour import Explorer
    from minequad.exploration.ekf import BearingTracker
    from minequad.geometry import wrap_angle
    from minequad.mapping.synthetic import caster_for, follow_floor
    from minequad.sensors.lidar import LidarConfig, lidar_scan
    from minequad.worlds import load_mine

    mine = load_mine(mine_dir)
    g: nx.Graph = mine.graph()
    caster, refl = caster_for(mine.vertices, mine.faces)
    lc = LidarConfig()
    d, bt = cfg.detection, cfg.backtrack
    lo, hi = np.radians(d.elevation_deg)
    gate = np.radians(bt.gate_deg)
    totals = {"tp": 0, "fp": 0, "fn": 0, "rtp": 0, "rfp": 0, "rfn": 0, "approaches": 0, "scans": 0}
    totals.update({"turn_ok": 0, "turn_asked": 0, "turn_false_pop": 0})
    totals.update({"bturn_ok": 0, "bturn_false_pop": 0})
    # Decisions are not held back near the approach's start (that rule is for the open staging area).
    bp = cfg.behaviour.model_copy(update={"start_radius_m": 0.0})
    base_bp = bp.model_copy(update={"junction_persist_s": 0.0, "junction_sep_deg": 0.0})
    turn_min = np.radians(bp.turn_min_deg)
    n_turn = 0
    misses = []
    for n in sorted(v for v in g.nodes if g.degree[v] >= 3):
        others = list(g.neighbors(n))
        for came in rng.permutation(others)[:approaches]:
            came = int(came)
            start = gt.point_along(g, n, came, lead_m)
            poly = np.asarray(g.edges[n, came]["polyline"], float)
            if np.linalg.norm(poly[0, :2] - g.nodes[n]["position"][:2]) < np.linalg.norm(
                poly[-1, :2] - g.nodes[n]["position"][:2]
            ):
                poly = poly[::-1]  # from the far end into the junction
            k0 = int(np.argmin(np.hypot(*(poly[:, :2] - start).T)))
            route = follow_floor(caster, poly[k0:], step_m) + np.array([0.0, 0.0, 0.6])
            tr = BearingTracker(cfg.tracking)
            turn = "LR"[n_turn % 2]
            n_turn += 1
            ex, base = Explorer([turn], bp), Explorer([turn], base_bp)
            hist = []
            frontiers, raw = [], []
            for i, p in enumerate(route):
                ahead = route[min(i + 1, len(route) - 1)] - route[max(i - 1, 0)]
                yaw = float(np.arctan2(ahead[1], ahead[0]))
                c, sn = np.cos(yaw), np.sin(yaw)
                R = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]])
                scan = lidar_scan(
                    caster,
                    np.repeat(p[None], lc.columns, 0),
                    np.repeat(R[None], lc.columns, 0),
                    i * dt_s,
                    lc,
                    refl,
                    rng,
                )
                _, cands = tu.detect_scan(
                    scan, d.threshold_m, d.min_area_px, np.radians(d.min_width_deg), (lo, hi)
                )
                b = wrap_angle(np.array([q.azimuth for q in cands]) + yaw)
                back = tu.backtrack_bearings(
                    np.array(hist).reshape(-1, 2), p[:2], bt.min_dist_m, bt.max_dist_m
                )
                keep = tu.suppress_backtrack(b, back, gate)
                depth = np.array([q.depth for q in cands])
                motion = None if i == 0 else p[:2] - route[i - 1, :2]
                up = tr.update(i * dt_s, b[keep], depths=depth[keep], motion=motion)
                live = [
                    t for t in tr.frontiers() if tu.suppress_backtrack(np.array([t.bearing]), back, gate)[0]
                ]
                frontiers = [t.bearing for t in live]
                ids = {t.id for t in live}
                new = [t for t in up.new_frontiers if t.id in ids]
                came_by = next(
                    (
                        float(np.arctan2(p[1] - q[1], p[0] - q[0]))
                        for q in reversed(hist)
                        if np.hypot(*(p[:2] - q)) >= 4.0
                    ),
                    None,
                )
                if came_by is not None:  # as on a robot that walked here: its way in is known
                    for e in (ex, base):
                        e.step(i * dt_s, live, new, yaw, p[:2], came_by)
                raw = [float(v) for v in b]
                hist.append(p[:2].copy())
                totals["scans"] += 1
            k = len(route) - 1
            xy = route[:, :2]
            yaw_arr = np.zeros(len(route))
            fr_all = [[] for _ in route]
            raw_all = [[] for _ in route]
            fr_all[k], raw_all[k] = frontiers, raw
            passes = [{"node": int(n), "index": k, "came_from": came}]
            a = gt.branch_matches(g, passes, xy, yaw_arr, yaw_arr, fr_all)
            r = gt.branch_matches(g, passes, xy, yaw_arr, yaw_arr, raw_all)
            for key, v in zip(("tp", "fp", "fn", "rtp", "rfp", "rfn"), (*a, *r), strict=True):
                totals[key] += v
            totals["approaches"] += 1
            # Turn selection: the branch followed at the junction centre against the real ones.
            into = float(wrap_angle(gt.leaving_bearing(g, n, came) + np.pi))
            side = [
                int(o)
                for o in g.neighbors(n)
                if o != came
                and gt.classify(float(wrap_angle(gt.leaving_bearing(g, n, o) - into)), turn_min) == turn
            ]
            if side:
                totals["turn_asked"] += 1
            here = xy[k]
            want = {
                int(o): float(np.arctan2(*(gt.point_along(g, n, o, 10.0) - here)[::-1]))
                for o in g.neighbors(n)
                if o != came
            }
            for e, pre in ((ex, "turn_"), (base, "bturn_")):
                popped = e.taken == [turn]
                if not side:
                    verdict = "false pop" if popped else "ok"
                    totals[pre + "false_pop"] += int(popped)
                elif not popped or e.bearing is None:
                    verdict = "not popped"
                else:
                    o, err = min(
                        ((o, abs(float(wrap_angle(w - e.bearing)))) for o, w in want.items()),
                        key=lambda v: v[1],
                    )
                    good = err <= np.radians(25.0) and o in side
                    verdict = "ok" if good else f"took {o} ({np.degrees(err):.0f} deg off), not {side}"
                    totals[pre + "ok"] += int(good)
                if pre == "turn_" and verdict != "ok":
                    misses.append(
                        {
                            "node": int(n),
                            "came_from": came,
                            "turn": turn,
                            "verdict": verdict,
                            "events": e.events,
                        }
                    )
    totals["turn_misses"] = misses
    return totals


def approach_job(job: dict) -> dict:
    import numpy as np

    from minequad.exploration.config import ExplorationConfig

    out = approach_scores(
        Path(job["mine"]),
        np.random.default_rng(job["seed"]),
        job["approaches"],
        job["step_m"],
        job["dt_s"],
        job["lead_m"],
        ExplorationConfig(),
    )
    out["name"] = job["name"]
    return out


def ratio(a: float, b: float) -> float | None:
    return round(a / b, 3) if b else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mines", type=int, default=10)
    ap.add_argument("--length-m", type=float, default=200.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=30.0)
    ap.add_argument("--walkback-factor", type=float, default=1.5)
    ap.add_argument("--niosh-time-limit", type=float, default=45.0)
    ap.add_argument("--no-niosh", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--approaches", type=int, default=2, help="open-loop approaches per junction (random mines)"
    )
    ap.add_argument("--go-at", type=float, default=1.0, help="the operator's go (mission.go_at_s)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/minequad_bench/exploration"))
    ap.add_argument("--out", type=Path, default=None, help="write every mission's report here")
    ap.add_argument("--parts", default="junctions,coverage,team",
                    help="comma-separated: junctions (branches, turns, return), coverage, team")
    ap.add_argument("--coverage-mines", type=int, default=6)
    ap.add_argument("--coverage-length-m", type=float, default=400.0)
    ap.add_argument("--coverage-limit", type=float, default=420.0)
    ap.add_argument("--coverage-slack", type=float, default=60.0, help="returned: within limit + this")
    ap.add_argument("--coverage-run-factor", type=float, default=1.5,
                    help="each run lasts at most this x the limit (the paper's robot returns only after it)")
    ap.add_argument("--coverage-radius", type=float, default=5.0,
                    help="walked: drift centreline within this of the path")
    ap.add_argument("--team-mines", type=int, default=3)
    ap.add_argument("--team-duration", type=float, default=600.0)
    ap.add_argument("--team-turns", default="L,R;R,L;")
    ap.add_argument("--team-delays", default="0,30,60")
    ap.add_argument("--team-limits", default="570,540,510")
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    if "junctions" not in parts:
        print(json.dumps({"benchmark": "exploration", **coverage_parts(args, parts)}))
        return

    import numpy as np

    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    jobs = []
    for i in range(args.mines):
        s = args.seed * 1000 + i + 1
        d = ensure_mine(
            args.cache,
            f"random_{int(args.length_m)}_{s}",
            ["--seed", str(s), "--length-m", str(args.length_m)],
        )
        turns = [str(t) for t in rng.choice(["L", "R"], 2)]
        jobs.append(
            {
                "name": d.name,
                "mine": str(d),
                "turns": turns,
                "seed": s,
                "time_limit": args.time_limit,
                "duration": args.go_at + args.time_limit * (1 + args.walkback_factor),
            }
        )
    if not args.no_niosh:
        d = ensure_mine(args.cache, "niosh-ex", ["--preset", "niosh-ex"])
        tl = args.niosh_time_limit
        jobs.append(
            {
                "name": "niosh-ex",
                "mine": str(d),
                "turns": ["L", "R", "R"],
                "seed": args.seed,
                "time_limit": tl,
                "duration": args.go_at + tl * (1 + args.walkback_factor),
            }
        )
    t_gen = time.perf_counter() - t0
    print(
        f"{len(jobs)} mines ready in {t_gen:.0f} s; running missions, {args.workers} at a time",
        file=sys.stderr,
    )
    ajobs = [
        {
            "name": j["name"],
            "mine": j["mine"],
            "seed": j["seed"],
            "step_m": 0.2,
            "dt_s": 0.2,
            "lead_m": 12.0,
            "approaches": 1 if j["name"] == "niosh-ex" else args.approaches,
        }
        for j in jobs
    ]
    with ProcessPoolExecutor(args.workers) as pool:
        t1 = time.perf_counter()
        scores = list(pool.map(approach_job, ajobs))
        t_open = time.perf_counter() - t1
        print(f"open-loop junction approaches done in {t_open:.0f} s", file=sys.stderr)
        for sc in scores:
            for miss in sc["turn_misses"]:
                print(json.dumps({"turn_miss": sc["name"], **miss}, default=float), file=sys.stderr)
        reports = list(pool.map(mission, jobs))
    wall = time.perf_counter() - t0
    a = {
        k: sum(sc[k] for sc in scores) for k in ("tp", "fp", "fn", "rtp", "rfp", "rfn", "approaches", "scans")
    }

    tp = sum(r["branch_detection"]["tp"] for r in reports)
    fp = sum(r["branch_detection"]["fp"] for r in reports)
    fn = sum(r["branch_detection"]["fn"] for r in reports)
    rtp = sum(r["branch_detection_raw"]["tp"] for r in reports)
    rfp = sum(r["branch_detection_raw"]["fp"] for r in reports)
    rfn = sum(r["branch_detection_raw"]["fn"] for r in reports)
    for key in ("turn_ok", "turn_asked", "turn_false_pop", "bturn_ok", "bturn_false_pop"):
        a[key] = sum(sc[key] for sc in scores)
    ok = sum(r["turn_compliance"]["followed"] for r in reports)
    asked = sum(r["turn_compliance"]["junctions"] for r in reports)
    random_reps = [r for r in reports if r["name"] != "niosh-ex"]
    # A robot that never left the staging area has not returned from anywhere: not a success.
    rtb = [r["returned_to_base"] and r["distance_m"] >= 5.0 for r in random_reps]
    stuck = [r["name"] for r in reports if r["distance_m"] < 5.0]
    no_floor = [r["name"] for r in reports if not r["floor_in_ray_mesh_at_start"]]
    sim = sum(r["sim_s"] for r in reports)
    per_mission = []
    for r in reports:
        row = {
            k: r[k]
            for k in (
                "name",
                "turns_requested",
                "turns_taken",
                "distance_m",
                "explored_length_m",
                "returned_to_base",
                "final_distance_to_start_m",
                "falls",
                "rtf",
                "sim_s",
            )
        }
        row["junctions"] = [(j["node"], j["action"]) for j in r["junctions"]]
        row["branch"] = r["branch_detection"]
        row["turn_compliance"] = r["turn_compliance"]
        row["return_frame"] = r["return_frame"]
        per_mission.append(row)
        print(json.dumps(row), file=sys.stderr)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        for r in reports:
            (args.out / f"{r['name']}.json").write_text(json.dumps(r, indent=1, default=float))
    explore_min = sum(min(r["time_limit_s"], r["sim_s"]) for r in reports) / 60.0
    niosh = next((r for r in reports if r["name"] == "niosh-ex"), None)
    cover = coverage_parts(args, parts)
    out = {
        "missions": len(reports),
        # Branch detection over every junction of every mine (open-loop approaches) and the junctions
        # the closed-loop missions passed, pooled; the parts are listed after.
        "branch_precision": ratio(a["tp"] + tp, a["tp"] + tp + a["fp"] + fp),
        "branch_recall": ratio(a["tp"] + tp, a["tp"] + tp + a["fn"] + fn),
        "baseline_raw_precision": ratio(a["rtp"] + rtp, a["rtp"] + rtp + a["rfp"] + rfp),
        "baseline_raw_recall": ratio(a["rtp"] + rtp, a["rtp"] + rtp + a["rfn"] + rfn),
        "branch_open_loop": {
            "approaches": a["approaches"],
            "precision": ratio(a["tp"], a["tp"] + a["fp"]),
            "recall": ratio(a["tp"], a["tp"] + a["fn"]),
            "raw_precision": ratio(a["rtp"], a["rtp"] + a["rfp"]),
            "raw_recall": ratio(a["rtp"], a["rtp"] + a["rfn"]),
            "wall_s": round(t_open, 1),
        },
        "branch_closed_loop": {
            "junctions": sum(len(r["junctions"]) for r in reports),
            "precision": ratio(tp, tp + fp),
            "recall": ratio(tp, tp + fn),
            "raw_precision": ratio(rtp, rtp + rfp),
            "raw_recall": ratio(rtp, rtp + rfn),
        },
        # Turn selection at every open-loop approach with a branch on the queued side; the closed-loop
        # missions' figure after it.
        "turn_compliance": ratio(a["turn_ok"], a["turn_asked"]),
        "turn_junctions": a["turn_asked"],
        "turn_false_pops": a["turn_false_pop"],
        "turn_not_asked": a["approaches"] - a["turn_asked"],
        "baseline_turn_compliance": ratio(a["bturn_ok"], a["turn_asked"]),
        "baseline_turn_false_pops": a["bturn_false_pop"],
        "turn_compliance_closed_loop": ratio(ok, asked),
        "turn_junctions_closed_loop": asked,
        "rtb_success_rate": ratio(sum(rtb), len(rtb)),
        "rtb_success": f"{sum(rtb)}/{len(rtb)}",
        "niosh_returned_to_base": None if niosh is None else niosh["returned_to_base"],
        "never_left_start": stuck,
        "no_floor_in_ray_mesh_at_start": no_floor,
        "explored_m_per_min": round(sum(r["explored_length_m"] for r in reports) / max(explore_min, 1e-9), 1),
        "falls": sum(r["falls"] for r in reports),
        "rtf": round(float(np.median([r["rtf"] for r in reports])), 3),
        "rtf_cpu": round(float(np.median([r["sim_s"] / r["cpu_s"] for r in reports if r["cpu_s"] > 0])), 3),
        "sim_s": round(sim, 1),
        "wall_s": round(wall, 1),
        "mine_generation_s": round(t_gen, 1),
        "workers": args.workers,
        "time_limit_s": args.time_limit,
        "length_m": args.length_m,
        **cover,
        "targets": {
            "time_used_fraction": 0.9,
            "coverage_ratio": 2.0,
            "team_coverage_ratio": 1.5,
            "branch_precision": 0.9,
            "branch_recall": 0.9,
            "turn_compliance": 0.95,
            "rtb_success_rate": 0.9,
            "rtf": 1.0,
        },
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
