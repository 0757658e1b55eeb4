"""Mapping benchmark: the atlas mapper against KISS-ICP on the same simulated NIOSH EX traverse.

The NIOSH Experimental course is generated (``minequad.worlds``, preset
``niosh-ex``); the robot walks a route from the staging area round one of the
course's loops and on (>= 300 m by default) at walking speed. Sensors are the
project's models: the OS-1 64x1024 at 10 Hz cast with Embree (per-column
motion distortion, range noise, dropouts), a 200 Hz IMU and the T265 model
(~1 % drift). The trajectory is scripted along the drift centrelines rather
than stepped through MuJoCo, so 3000 sweeps fit in minutes. KISS-ICP (its
default config, its own deskew from per-point timestamps) gets the same raw
sweeps. The effect of loop closure: the same pose graph re-optimised without its loop edges.

Figures: ``drift_pct`` is the final position error over the distance (both
trajectories started at the same pose); ``ate_m`` the RMS position error after
the best rigid fit of the whole trajectory, ``ate_start_m`` without fitting.

Prints one JSON object as the last line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: BLAS threads only contend

import numpy as np  # noqa: E402

from minequad.mapping import metrics  # noqa: E402
from minequad.mapping import synthetic as sy  # noqa: E402
from minequad.mapping.config import MapperConfig  # noqa: E402
from minequad.mapping.mapper import Mapper  # noqa: E402


def kiss_poses(cfg_max_range: float):
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.data.max_range = cfg_max_range
    cfg.data.min_range = 0.8
    cfg.data.deskew = True
    cfg.mapping.voxel_size = cfg.data.max_range / 100.0  # KISS-ICP's own default rule
    return KissICP(cfg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mine", type=Path, default=Path("/tmp/minequad_bench/niosh-ex"))
    ap.add_argument("--min-length-m", type=float, default=300.0)
    ap.add_argument("--max-m", type=float, default=0.0, help="stop after this distance (0: whole route)")
    ap.add_argument("--speed", type=float, default=1.2, help="walking speed, m/s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-kiss", action="store_true")
    ap.add_argument("--save", type=Path, help="write the trajectories (.npz) for inspection")
    args = ap.parse_args()

    from minequad.worlds import load_mine

    if not (args.mine / "mine.json").exists():
        import subprocess

        subprocess.run(
            [
                sys.executable,
                "-m",
                "minequad.cli",
                "mine",
                "generate",
                "--out",
                str(args.mine),
                "--preset",
                "niosh-ex",
            ],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    mine = load_mine(args.mine)
    caster, refl = sy.caster_for(mine.vertices, mine.faces)
    nodes = sy.loop_route(mine.meta, args.min_length_m)
    poly = sy.follow_floor(caster, sy.route_polyline(sy.mine_graph(mine.meta), nodes))
    trav = sy.Traverse(poly, args.speed)
    length = trav.length_m if args.max_m <= 0 else min(args.max_m, trav.length_m)
    duration = length / args.speed
    print(
        f"route {nodes}: {trav.length_m:.0f} m, driving {length:.0f} m in {duration:.0f} s", file=sys.stderr
    )

    ours = Mapper(MapperConfig())
    kiss = None if args.no_kiss else kiss_poses(100.0)
    truth, truth_end, odom, kiss_traj = [], [], [], []
    t_ours, t_kiss, t_sim, degen = [], [], [], []
    t_prev = time.perf_counter()
    for k, fr in enumerate(sy.simulate(trav, caster, refl, duration, seed=args.seed)):
        t_sim.append(time.perf_counter() - t_prev)
        truth.append(fr.truth)
        end = np.eye(4)
        p_end, r_end = trav.site(np.array([fr.scan.column_stamps[-1]]), sy.LIDAR_OFFSET)
        end[:3, :3], end[:3, 3] = r_end[0], p_end[0]
        truth_end.append(end)
        t0 = time.perf_counter()
        for x in fr.imu:
            ours.add_imu(x)
        for x in fr.odom:
            ours.add_odom(x)
        res = ours.process(fr.scan)
        t_ours.append(time.perf_counter() - t0)
        degen.append(res.degenerate)
        o = ours.odom_at(res.stamp)
        odom.append(o if o is not None else np.eye(4))
        if kiss is not None:
            sc = fr.scan
            valid = sc.ranges > 0
            pts = sc.points().astype(np.float64)
            ts = np.broadcast_to(
                ((sc.column_stamps - sc.column_stamps[0]) / (sc.column_stamps[-1] - sc.column_stamps[0]))[
                    None, :
                ],
                sc.ranges.shape,
            )[valid]
            t0 = time.perf_counter()
            kiss.register_frame(pts, ts.astype(np.float64))
            t_kiss.append(time.perf_counter() - t0)
            kiss_traj.append(kiss.last_pose.copy())
        if k % 200 == 0:
            print(
                f"sweep {k}: ours {1e3 * np.mean(t_ours[-200:]):.1f} ms, kiss "
                f"{1e3 * np.mean(t_kiss[-200:]) if t_kiss else 0:.1f} ms, "
                f"sim {1e3 * np.mean(t_sim[-200:]):.0f} ms",
                file=sys.stderr,
            )
        t_prev = time.perf_counter()

    truth, truth_end, odom = np.array(truth), np.array(truth_end), np.array(odom)
    _, est = ours.trajectory()
    out = {
        "route_nodes": nodes,
        "distance_m": round(metrics.path_length_m(truth), 1),
        "sweeps": len(truth),
        "lidar": "64x1024 @ 10 Hz",
        "drift_pct": round(metrics.drift_pct(est, truth), 3),
        "ate_m": round(metrics.ate_m(est, truth), 3),
        "ate_start_m": round(metrics.ate_start_m(est, truth), 3),
        "odom_drift_pct": round(metrics.drift_pct(odom, truth), 3),
        "odom_ate_m": round(metrics.ate_m(odom, truth), 3),
        "ms_per_sweep": round(1e3 * float(np.mean(t_ours)), 2),
        "ms_per_sweep_p90": round(1e3 * float(np.percentile(t_ours, 90)), 2),
        "keyframes": len(ours.keyframes),
        "loop_closures": len(ours.loops),
        "degenerate_sweeps": int(np.sum(np.array(degen) > 0)),
    }
    # The same graph without its loop-closure edges (tracking is local to keyframes, so this is
    # the map a run with loop closure off would have made).
    _, est_off = ours.trajectory(ours.graph.batch_without(("loop",)))
    out["no_loop_drift_pct"] = round(metrics.drift_pct(est_off, truth), 3)
    out["no_loop_ate_m"] = round(metrics.ate_m(est_off, truth), 3)
    out["no_loop_ate_start_m"] = round(metrics.ate_start_m(est_off, truth), 3)
    if kiss is not None:
        kt = np.array(kiss_traj)
        # KISS-ICP's pose refers to its deskew reference time: score it against the sweep start and
        # the sweep end and report the better of each figure, to be fair to it.
        out["kiss_icp_ate_m"] = round(min(metrics.ate_m(kt, truth), metrics.ate_m(kt, truth_end)), 3)
        out["kiss_icp_drift_pct"] = round(
            min(metrics.drift_pct(kt, truth), metrics.drift_pct(kt, truth_end)), 3
        )
        out["kiss_icp_ate_start_m"] = round(
            min(metrics.ate_start_m(kt, truth), metrics.ate_start_m(kt, truth_end)), 3
        )
        out["kiss_icp_ms_per_sweep"] = round(1e3 * float(np.mean(t_kiss)), 2)
    out["sim_ms_per_sweep"] = round(1e3 * float(np.mean(t_sim)), 1)
    if args.save is not None:
        np.savez(
            args.save,
            truth=truth,
            truth_end=truth_end,
            odom=odom,
            ours=est,
            ours_no_loop=est_off,
            kiss=np.array(kiss_traj),
            degenerate=np.array(degen),
            keyframe=np.array(ours.track.keyframe),
        )
    out["targets"] = {
        "drift_pct": "<= 0.5",
        "ate_m": "< kiss_icp_ate_m",
        "ms_per_sweep": "<= 20 and < kiss_icp_ms_per_sweep",
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
