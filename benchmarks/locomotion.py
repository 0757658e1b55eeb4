"""Vision 60 locomotion: twist tracking, falls and speed of both fidelities, against a baseline.

Measures, in one run:

- per terrain (flat, 10 deg slope, gravel +-3 cm, rail ties, ruts, mud) and per command
  (vx 0.5, vx 1.0, vy 0.3, yaw 0.8, a mixed sequence), for the dynamic controller, the
  kinematic fidelity and the baseline: achieved vs commanded body twist (steady-state
  error %, from trunk displacements after a settling time), distance walked, falls;
- ``rough_no_fall_rate``: the fraction of straight walks at 0.5 m/s on the five rough
  terrains x 10 seeds that end without a fall (dynamic fidelity). The issue asks for 50 m
  walks; 50 walks x 100 s of physics do not fit in a few minutes on shared cores, so the
  default walk is ``--rough-m 10`` (20 s of walking each, every seed a different terrain) and
  ``--rough-m 50`` runs the full length;
- ``rtf_dynamic`` / ``rtf_kinematic``: simulated seconds per CPU second of this process
  (physics + controller on one core; CPU time, so that other jobs on the shared machine do
  not count), also as wall-clock figures.

Baseline: the same trot and balance QP run open loop, i.e. without the outer loop on the
measured twist and without Raibert's velocity feedback in the foot placement (the
"commanded gait only" controller). Its errors and falls come from the same terrains and seeds.

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from minequad.geometry import wrap_angle  # noqa: E402
from minequad.messages import Mode, Twist  # noqa: E402
from minequad.robot import RobotConfig, World  # noqa: E402
from minequad.robot.arena import ROUGH_TERRAINS, TERRAINS  # noqa: E402

COMMANDS: dict[str, list[tuple[float, Twist]]] = {
    "vx0.5": [(8.0, Twist(0.5, 0.0, 0.0))],
    "vx1.0": [(8.0, Twist(1.0, 0.0, 0.0))],
    "vy0.3": [(8.0, Twist(0.0, 0.3, 0.0))],
    "yaw0.8": [(8.0, Twist(0.0, 0.0, 0.8))],
    "mixed": [(5.0, Twist(0.6, 0.0, 0.0)), (5.0, Twist(0.4, 0.2, 0.4)), (5.0, Twist(0.8, 0.0, -0.5)),
              (5.0, Twist(0.0, -0.25, 0.6))],
}
SETTLE = 3.0  # s of each run before the first segment is measured; later segments skip their first 2 s
DT = 0.05


def variant_config(variant: str) -> tuple[RobotConfig, str]:
    cfg = RobotConfig()
    if variant == "baseline":
        cfg.dynamic.open_loop = True
        return cfg, "dynamic"
    return cfg, variant


def run_command(terrain: str, variant: str, segments: list[tuple[float, Twist]], seed: int = 0) -> dict:
    cfg, fidelity = variant_config(variant)
    world = World.terrain(terrain, 1, fidelity, seed, cfg)
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    errs, dist, falls, was_fallen = [], 0.0, 0, False
    prev = r.state().pose
    for k, (length, twist) in enumerate(segments):
        r.command(twist)
        skip = SETTLE if k == 0 else 2.0
        acc, t_meas = np.zeros(3), 0.0
        for i in range(int(round(length / DT))):
            world.step(DT)
            pose = r.state().pose
            d = pose.position - prev.position
            dist += math.hypot(d[0], d[1])
            if (i + 1) * DT > skip:
                c, s = math.cos(prev.yaw), math.sin(prev.yaw)
                acc += [c * d[0] + s * d[1], -s * d[0] + c * d[1],
                        wrap_angle(pose.yaw - prev.yaw)]
                t_meas += DT
            prev = pose
            if r.fallen and not was_fallen:
                falls += 1
            was_fallen = r.fallen
        got = acc / max(t_meas, 1e-9)
        want = np.array([twist.vx, twist.vy, twist.wz])
        # error of the commanded components, relative to their magnitude (m/s and rad/s kept apart)
        lin = np.hypot(*(got[:2] - want[:2])) / max(np.hypot(*want[:2]), 1e-9) if np.any(want[:2]) else None
        ang = abs(got[2] - want[2]) / abs(want[2]) if want[2] else None
        errs.append({"want": want.tolist(), "got": got.round(4).tolist(),
                     "lin_pct": None if lin is None else 100 * lin,
                     "ang_pct": None if ang is None else 100 * ang})
    return {"terrain": terrain, "variant": variant, "segments": errs, "distance_m": dist, "falls": falls}


def component_error(run: dict, axis: int) -> float:
    """Steady-state error % of one commanded axis (vx, vy or wz) of a single-segment run."""
    seg = run["segments"][0]
    want, got = seg["want"][axis], seg["got"][axis]
    if run["falls"]:
        return 100.0
    return 100 * abs(got - want) / abs(want)


def rough_walk(terrain: str, seed: int, length_m: float, variant: str) -> tuple[bool, float]:
    cfg, fidelity = variant_config(variant)
    world = World.terrain(terrain, 1, fidelity, seed, cfg)
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    r.command(Twist(0.5, 0.0, 0.0))
    x0 = r.state().pose.position[0]
    t_max = length_m / 0.5 * 1.5 + 5.0
    while world.time < t_max:
        world.step(0.1)
        if r.fallen:
            return False, float(r.state().pose.position[0] - x0)
        if r.state().pose.position[0] - x0 >= length_m:
            return True, length_m
    return True, float(r.state().pose.position[0] - x0)  # slow but standing


def measure_rtf(fidelity: str, seconds: float, step: float) -> tuple[float, float]:
    world = World.terrain("flat", 1, fidelity, 0)
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    r.command(Twist(0.8, 0.0, 0.2))
    world.step(1.0)
    c0, w0 = time.process_time(), time.perf_counter()
    n = int(round(seconds / step))
    for _ in range(n):
        world.step(step)
    return n * step / (time.process_time() - c0), n * step / (time.perf_counter() - w0)


def _rounded(d: dict) -> dict:
    return {k: (round(v, 2) if isinstance(v, float) else v) for k, v in d.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rough-m", type=float, default=10.0, help="length of each rough-terrain walk (m)")
    ap.add_argument("--seeds", type=int, default=10, help="rough-terrain seeds per terrain")
    ap.add_argument("--baseline-seeds", type=int, default=3, help="rough-terrain seeds for the baseline")
    args = ap.parse_args()
    logging.disable(logging.WARNING)  # falls are counted, not logged
    t_start = time.perf_counter()

    runs: list[dict] = []
    for variant in ("dynamic", "kinematic", "baseline"):
        for terrain in TERRAINS:
            for name, segments in COMMANDS.items():
                run = run_command(terrain, variant, segments)
                run["command"] = name
                runs.append(run)
                segs = run["segments"]
                errs = [e for s in segs for e in (s["lin_pct"], s["ang_pct"]) if e is not None]
                print(f"{variant:9s} {terrain:6s} {name:6s} err {np.mean(errs):6.1f} %  "
                      f"dist {run['distance_m']:5.2f} m  falls {run['falls']}", file=sys.stderr, flush=True)

    def flat(variant: str, command: str) -> dict:
        return next(r for r in runs
                    if r["variant"] == variant and r["terrain"] == "flat" and r["command"] == command)

    def summary(variant: str) -> dict:
        out = {
            "flat_vx_error_pct": max(component_error(flat(variant, c), 0) for c in ("vx0.5", "vx1.0")),
            "flat_vy_error_pct": component_error(flat(variant, "vy0.3"), 1),
            "flat_wz_error_pct": component_error(flat(variant, "yaw0.8"), 2),
        }
        mine = [r for r in runs if r["variant"] == variant]
        errs = [e for r in mine for s in r["segments"] for e in (s["lin_pct"], s["ang_pct"]) if e is not None]
        rough = [r for r in mine if r["terrain"] != "flat"]
        rough_errs = [e for r in rough if not r["falls"] for s in r["segments"]
                      for e in (s["lin_pct"], s["ang_pct"]) if e is not None]
        out["mean_error_pct_all"] = float(np.mean(errs))
        out["rough_mean_error_pct"] = float(np.mean(rough_errs)) if rough_errs else None
        out["command_runs_with_falls"] = sum(1 for r in mine if r["falls"])
        out["command_runs"] = len(mine)
        return out

    per_variant = {v: summary(v) for v in ("dynamic", "kinematic", "baseline")}

    def no_fall(variant: str, seeds: int) -> tuple[float, list]:
        results = []
        for terrain in ROUGH_TERRAINS:
            for seed in range(seeds):
                ok, got = rough_walk(terrain, seed, args.rough_m, variant)
                results.append({"terrain": terrain, "seed": seed, "no_fall": ok, "distance_m": round(got, 2)})
                print(f"rough {variant:8s} {terrain:6s} seed {seed}: {'ok  ' if ok else 'FELL'} {got:5.1f} m",
                      file=sys.stderr, flush=True)
        return sum(r["no_fall"] for r in results) / len(results), results

    rough_rate, rough_results = no_fall("dynamic", args.seeds)
    base_rate, base_results = no_fall("baseline", args.baseline_seeds)
    rtf_dyn_cpu, rtf_dyn_wall = measure_rtf("dynamic", 10.0, 0.05)
    cfg = RobotConfig()
    rtf_kin_cpu, rtf_kin_wall = measure_rtf("kinematic", 60.0, cfg.kinematic.dt)

    ours = per_variant["dynamic"]
    result = {
        "flat_vx_error_pct": round(ours["flat_vx_error_pct"], 2),
        "flat_wz_error_pct": round(ours["flat_wz_error_pct"], 2),
        "flat_vy_error_pct": round(ours["flat_vy_error_pct"], 2),
        "rough_no_fall_rate": round(rough_rate, 3),
        "rtf_dynamic": round(rtf_dyn_cpu, 2),
        "rtf_kinematic": round(rtf_kin_cpu, 1),
        "rtf_dynamic_wall": round(rtf_dyn_wall, 2),
        "rtf_kinematic_wall": round(rtf_kin_wall, 1),
        "rough_walk_m": args.rough_m,
        "rough_walks": len(rough_results),
        "rough_failures": [f"{r['terrain']}/{r['seed']}@{r['distance_m']}m" for r in rough_results
                           if not r["no_fall"]],
        "kinematic": _rounded(per_variant["kinematic"]),
        "dynamic": _rounded(ours),
        "baseline_open_loop": {**_rounded(per_variant["baseline"]),
                               "rough_no_fall_rate": round(base_rate, 3), "rough_walks": len(base_results)},
        "physics_dt_s": cfg.dynamic.physics_dt,
        "kinematic_dt_s": cfg.kinematic.dt,
        "wall_s": round(time.perf_counter() - t_start, 1),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
