"""Mapping benchmark: the atlas mapper against KISS-ICP on the same simulated NIOSH EX traverse.

The NIOSH Experimental course is generated (``minequad.worlds``, preset ``niosh-ex``) and a
kinematic Vision 60 walks it in the simulator (``SimBackend``: trot bob and sway, toe slip, the
OS-1 64x1024 at 10 Hz cast with Embree with per-column motion distortion, range noise and
dropouts, the 200 Hz IMU and the T265 model), driven by pure pursuit along the route's drift
centrelines at 1.5 m/s: from the staging area round one of the course's loops and on past the
loop's start again (~450 m; every loop of the course is >= 330 m from the start). The driver
probes the ground ahead with the kinematic model's own step rule and steers round rubble it
could not walk over (as an operator watching the video would); it never reads the mapper.
KISS-ICP (its default config, its own deskew from per-point timestamps) gets the same raw
sweeps, in a worker process beside the simulator and our mapper (each timed in its own
process). The effect of loop closure: the same pose graph re-optimised without its loop edges.

Timing: both run single-threaded (BLAS/OpenMP/numba/torch threads and KISS-ICP's
``max_num_threads`` = 1), timed around the same calls; ``*_ms_per_sweep`` is CPU time
(``process_time``, what the machine's other users cannot inflate much), ``*_wall_ms_per_sweep``
wall time. The torch path (device ``cpu``; ``cuda`` too where torch sees a GPU) maps the
first ``--torch-sweeps`` sweeps alongside, for its time per sweep and its largest deviation from
the default path's poses.

``--no-odom`` maps the same sweeps and IMU a second time without the T265 (``odometry: none``, as
on the real robot, which has no T265 driver): ``no_odom_*`` figures beside the others.

Figures: ``drift_pct`` is the final position error over the distance (both trajectories
started at the same pose); ``ate_m`` the RMS position error after the best rigid fit of the
whole trajectory, ``ate_start_m`` without fitting.

Prints one JSON object as the last line.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_v] = "1"  # one thread for every library, ours and KISS-ICP's alike

import numpy as np  # noqa: E402

from minequad.geometry import wrap_angle  # noqa: E402
from minequad.mapping import metrics  # noqa: E402
from minequad.mapping.config import MapperConfig  # noqa: E402
from minequad.mapping.mapper import Mapper, _interp_pose  # noqa: E402
from minequad.mapping.posegraph import GraphError  # noqa: E402
from minequad.messages import Twist  # noqa: E402

SPEED_MPS = 1.5


def kiss_icp(max_range: float):
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.data.max_range = max_range
    cfg.data.min_range = 0.8
    cfg.data.deskew = True
    cfg.mapping.voxel_size = cfg.data.max_range / 100.0  # KISS-ICP's own default rule
    cfg.registration.max_num_threads = 1
    return KissICP(cfg)


def kiss_worker(conn, max_range: float) -> None:
    """KISS-ICP in its own process (the 2-core machine runs it beside the simulator and our mapper):
    sweeps (ranges, column stamps, beam angles) in, its poses and per-sweep times out at the end."""
    from minequad.messages import LidarScan

    kiss = kiss_icp(max_range)
    poses, cpu, wall = [], [], []
    while (msg := conn.recv()) is not None:
        ranges, cs, el, az = msg
        scan = LidarScan(0.0, "lidar", ranges, ranges, cs, el, az)
        valid = ranges > 0
        pts = scan.points().astype(np.float64)
        ts = np.broadcast_to(((cs - cs[0]) / (cs[-1] - cs[0]))[None, :], ranges.shape)[valid]
        c0, w0 = time.process_time(), time.perf_counter()
        kiss.register_frame(pts, ts.astype(np.float64))
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
        poses.append(kiss.last_pose.copy())
    conn.send((np.array(poses), np.array(cpu), np.array(wall)))
    conn.close()


class RouteDriver:
    """Pure pursuit along a route centreline (polyline every 0.25 m), steering round rubble the
    robot could not step over and backing off when it is stuck."""

    OFFSETS = (0.0, 0.15, -0.15, 0.3, -0.3, 0.45, -0.45, 0.6, -0.6, 0.8, -0.8, 1.0, -1.0)

    def __init__(self, ground, polyline: np.ndarray, speed: float, hips, lookahead_m: float = 1.5) -> None:
        self.ground, self.hips = ground, hips  # the kinematic robot's hip xy (KinematicRobot.hips)
        self.poly = np.asarray(polyline, float)
        self.speed = speed
        self.look = max(int(round(lookahead_m / 0.25)), 1)
        self.prog = 0
        self.hist: list[tuple[float, np.ndarray]] = []
        self.backing_until = -1.0

    def done(self) -> bool:
        return self.prog >= len(self.poly) - 2

    def _clear(self, p: np.ndarray, z: float, heading: float) -> bool:
        """Could the robot stand every 0.25 m along ``heading`` for 1.5 m (the kinematic model's
        step rule on its four hips, with a margin)?"""
        c, s = math.cos(heading), math.sin(heading)
        for d in np.arange(0.25, 1.51, 0.25):
            x0, y0 = p[0] + c * d, p[1] + s * d
            zs = sorted(self.ground.height(x0 + c * hx - s * hy, y0 + s * hx + c * hy, z + 0.6)
                        for hx, hy in self.hips)
            if any(math.isnan(v) for v in zs):
                return False
            med = 0.5 * (zs[1] + zs[2])
            if zs[3] - med > 0.17 or med - zs[0] > 0.17:
                return False
            z = med
        return True

    def twist(self, t: float, state) -> Twist:
        p = np.asarray(state.pose.position, float)
        w = slice(self.prog, min(self.prog + 40, len(self.poly)))
        self.prog += int(np.argmin(np.linalg.norm(self.poly[w, :2] - p[:2], axis=1)))
        self.hist = [h for h in self.hist if h[0] >= t - 2.0] + [(t, p[:2].copy())]
        if t < self.backing_until:
            return Twist(-0.3, 0.0, 0.0)
        if t - self.hist[0][0] > 1.9 and np.linalg.norm(p[:2] - self.hist[0][1]) < 0.1:
            self.backing_until, self.hist = t + 1.0, []
            return Twist(-0.3, 0.0, 0.0)
        d = self.poly[min(self.prog + self.look, len(self.poly) - 1), :2] - p[:2]
        want = math.atan2(d[1], d[0])
        chosen = next((want + o for o in self.OFFSETS if self._clear(p, p[2] - 0.47, want + o)), want)
        err = wrap_angle(chosen - state.pose.yaw)
        return Twist(self.speed * max(0.25, 1.0 - abs(err) / 0.8), 0.0, float(np.clip(2.0 * err, -1.0, 1.0)))


def warm_up(cfg: MapperConfig) -> None:
    """Compile (or load) the numba kernels before anything is timed."""
    from minequad.mapping import synthetic as sy
    from minequad.sensors.lidar import LidarConfig

    cl = np.array([[0.0, 0, 0], [8.0, 0, 0]])
    caster, refl = sy.caster_for(*sy.tunnel_mesh(cl, seed=1))
    m = Mapper(cfg)
    for fr in sy.simulate(sy.Traverse(cl, 1.0), caster, refl, 0.4, lidar=LidarConfig(beams=16, columns=512)):
        for x in fr.imu:
            m.add_imu(x)
        for x in fr.odom:
            m.add_odom(x)
        m.process(fr.scan)
    kf1 = m.keyframes[0]
    kf2 = type(kf1)(1, 0.0, kf1.projection, kf1.pose, kf1.params, kf1.ops)
    kf2.seeded_from(kf1, np.eye(4))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mine", type=Path, default=Path("/tmp/minequad_bench/niosh-ex"))
    ap.add_argument("--quick", action="store_true", help="the first 120 m only (no loop: a quick look)")
    ap.add_argument("--max-m", type=float, default=0.0, help="stop after this distance (0: whole route)")
    ap.add_argument("--speed", type=float, default=SPEED_MPS, help="commanded walking speed, m/s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--torch-sweeps", type=int, default=300, help="sweeps the torch path maps (0: none)")
    ap.add_argument("--no-kiss", action="store_true")
    ap.add_argument("--no-odom", action="store_true",
                    help="also map without the T265 (odometry: none): extra no_odom_* figures")
    ap.add_argument("--save", type=Path, help="write the trajectories (.npz) for inspection")
    ap.add_argument("--save-scans", type=Path, help="record the sweeps, IMU, odometry and truth "
                    "(minequad-scans-1 .npz, for `minequad map --scans`)")
    args = ap.parse_args()
    max_m = 120.0 if args.quick and args.max_m <= 0 else args.max_m

    import torch

    torch.set_num_threads(1)
    from minequad.backends.sim import SimBackend, SimBackendConfig
    from minequad.mapping import synthetic as sy
    from minequad.messages import Mode
    from minequad.worlds import load_mine

    if not (args.mine / "mine.json").exists():
        import subprocess

        subprocess.run(
            [sys.executable, "-m", "minequad.cli", "mine", "generate", "--out", str(args.mine),
             "--preset", "niosh-ex"],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    t_start = time.perf_counter()
    mine = load_mine(args.mine)
    nodes = sy.loop_route(mine.meta, 300.0)
    route = sy.resample(sy.route_polyline(sy.mine_graph(mine.meta), nodes), 0.25)
    backend = SimBackend.from_mine(args.mine, n_robots=1, fidelity="kinematic",
                                   config=SimBackendConfig(seed=args.seed).only(["lidar", "imu", "odom"]))
    robot = backend.robots()[0]
    body = backend.world.robot(robot)
    driver = RouteDriver(backend.world.ground, route, args.speed, body.hips)
    route_m = float(np.sum(np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1)))
    print(f"route {nodes}: {route_m:.0f} m" + (f", stopping after {max_m:.0f} m" if max_m > 0 else ""),
          file=sys.stderr)

    cfg = MapperConfig()
    warm_up(cfg)
    ours = Mapper(cfg)
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    side = {d: Mapper(MapperConfig(device=d)) for d in devices} if args.torch_sweeps > 0 else {}
    side_t: dict[str, list[float]] = {d: [] for d in side}
    blind = Mapper(MapperConfig(odometry="none")) if args.no_odom else None
    cpu_blind: list[float] = []
    blind_dropped = 0
    kiss = proc = None
    if not args.no_kiss:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # a clean interpreter: no forked thread pools
        kiss, child = ctx.Pipe()
        proc = ctx.Process(target=kiss_worker, args=(child, 100.0), daemon=True)
        proc.start()

    # Ground truth: the LiDAR site at every motion tick (200 Hz, when the IMU is read).
    truth_t: list[float] = []
    truth_p: list[np.ndarray] = []
    pending_imu: list = []
    pending_odom: list = []
    scans: list = []

    def on_imu(msg) -> None:
        pending_imu.append(msg)
        p = body.site_pose("lidar")
        truth_t.append(backend.world.time)
        truth_p.append(p.matrix())

    recorder = None
    if args.save_scans is not None:
        from minequad.mapping.scans import ScanRecorder

        recorder = ScanRecorder()
        backend.subscribe(robot, "imu", recorder.imu.append)
        backend.subscribe(robot, "odom", recorder.odom.append)
        backend.subscribe(robot, "lidar", recorder.scans.append)
    backend.subscribe(robot, "imu", on_imu)
    backend.subscribe(robot, "odom", pending_odom.append)
    backend.subscribe(robot, "lidar", scans.append)
    backend.set_mode(robot, Mode.WALK)

    cpu_ours, wall_ours, degen, odom, sweep_t = [], [], [], [], []
    path, last_xy = 0.0, np.asarray(backend.state(robot).pose.position[:2], float)
    t_sim = 0.0
    while not driver.done() and (max_m <= 0 or path < max_m):
        st = backend.state(robot)
        xy = np.asarray(st.pose.position[:2], float)
        path += float(np.linalg.norm(xy - last_xy))
        last_xy = xy
        backend.send_twist(robot, driver.twist(backend.clock.now(), st))
        c0 = time.process_time()
        backend.advance(backend.clock.now() + 0.1)
        t_sim += time.process_time() - c0
        for scan in scans:
            imu = [m for m in pending_imu if m.stamp <= scan.column_stamps[-1]]
            odo = [m for m in pending_odom if m.stamp <= scan.column_stamps[-1]]
            del pending_imu[: len(imu)], pending_odom[: len(odo)]
            c0, w0 = time.process_time(), time.perf_counter()
            for x in imu:
                ours.add_imu(x)
            for x in odo:
                ours.add_odom(x)
            res = ours.process(scan)
            cpu_ours.append(time.process_time() - c0)
            wall_ours.append(time.perf_counter() - w0)
            degen.append(res.degenerate)
            sweep_t.append(res.stamp)
            o = ours.odom_at(res.stamp)
            odom.append(o if o is not None else np.full((4, 4), np.nan))
            if blind is not None:
                c0 = time.process_time()
                for x in imu:
                    blind.add_imu(x)
                try:
                    blind.process(scan)
                except GraphError:  # counted; MappingNode drops such a sweep the same way
                    blind_dropped += 1
                cpu_blind.append(time.process_time() - c0)
            for d, m in side.items():
                if len(side_t[d]) >= args.torch_sweeps:
                    continue
                c0 = time.process_time()
                for x in imu:
                    m.add_imu(x)
                for x in odo:
                    m.add_odom(x)
                m.process(scan)
                side_t[d].append(time.process_time() - c0)
            if kiss is not None:
                kiss.send((scan.ranges, scan.column_stamps, scan.elevations, scan.azimuths))
            if len(cpu_ours) % 500 == 0:
                print(
                    f"sweep {len(cpu_ours)}: {path:.0f} m, ours {1e3 * np.mean(cpu_ours[-500:]):.1f} ms CPU",
                    file=sys.stderr,
                )
        scans.clear()
    backend.close()
    if kiss is not None:
        kiss.send(None)
        kiss_traj, cpu_kiss, wall_kiss = kiss.recv()
        proc.join()

    # Truth at each sweep start (ours, KISS-ICP) and end (KISS-ICP), interpolated at 200 Hz.
    tt, tp = np.array(truth_t), np.array(truth_p)

    def truth_at(stamps) -> np.ndarray:
        j = np.clip(np.searchsorted(tt, stamps), 1, len(tt) - 1)
        pairs = zip(j, stamps, strict=True)
        return np.array([_interp_pose(tt[k - 1], tp[k - 1], tt[k], tp[k], s) for k, s in pairs])

    stamps, est = ours.trajectory()
    truth = truth_at(stamps)
    truth_end = truth_at(stamps + 0.1 * (1 - 1 / 1024))
    odom = np.array(odom)
    have_odom = np.all(np.isfinite(odom.reshape(len(odom), -1)), axis=1)
    out = {
        "traverse": "SimBackend, kinematic Vision 60, NIOSH EX",
        "route_nodes": nodes,
        "distance_m": round(metrics.path_length_m(truth), 1),
        "sweeps": len(truth),
        "lidar": "64x1024 @ 10 Hz",
        "drift_pct": round(metrics.drift_pct(est, truth), 3),
        "ate_m": round(metrics.ate_m(est, truth), 3),
        "ate_start_m": round(metrics.ate_start_m(est, truth), 3),
        "odom_drift_pct": round(metrics.drift_pct(odom[have_odom], truth[have_odom]), 3),
        "odom_ate_m": round(metrics.ate_m(odom[have_odom], truth[have_odom]), 3),
        "ms_per_sweep": round(1e3 * float(np.mean(cpu_ours)), 2),
        "ms_per_sweep_p90": round(1e3 * float(np.percentile(cpu_ours, 90)), 2),
        "wall_ms_per_sweep": round(1e3 * float(np.mean(wall_ours)), 2),
        "device": ours.ops.name,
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
    if blind is not None:
        b_stamps, b_est = blind.trajectory()
        b_truth = truth_at(b_stamps)
        out["no_odom_drift_pct"] = round(metrics.drift_pct(b_est, b_truth), 3)
        out["no_odom_ate_m"] = round(metrics.ate_m(b_est, b_truth), 3)
        out["no_odom_ate_start_m"] = round(metrics.ate_start_m(b_est, b_truth), 3)
        out["no_odom_ms_per_sweep"] = round(1e3 * float(np.mean(cpu_blind)), 2)
        out["no_odom_keyframes"] = len(blind.keyframes)
        out["no_odom_loop_closures"] = len(blind.loops)
        out["no_odom_dropped_sweeps"] = blind_dropped
    if kiss is not None:
        kt = kiss_traj
        # KISS-ICP's pose refers to its deskew reference time: score it against the sweep start and
        # the sweep end and report the better of each figure, to be fair to it.
        out["kiss_icp_ate_m"] = round(min(metrics.ate_m(kt, truth), metrics.ate_m(kt, truth_end)), 3)
        out["kiss_icp_drift_pct"] = round(
            min(metrics.drift_pct(kt, truth), metrics.drift_pct(kt, truth_end)), 3
        )
        out["kiss_icp_ate_start_m"] = round(
            min(metrics.ate_start_m(kt, truth), metrics.ate_start_m(kt, truth_end)), 3
        )
        out["kiss_icp_ms_per_sweep"] = round(1e3 * float(np.mean(cpu_kiss)), 2)
        out["kiss_icp_wall_ms_per_sweep"] = round(1e3 * float(np.mean(wall_kiss)), 2)
    for d, m in side.items():  # same sweeps, same keyframes: the tracks must agree
        n = len(side_t[d])
        same_kf = m.track.keyframe == ours.track.keyframe[:n]
        dev = float(np.abs(np.array(m.track.local) - np.array(ours.track.local[:n])).max()) if n else math.nan
        out[f"torch_{d}_ms_per_sweep"] = round(1e3 * float(np.mean(side_t[d])), 2)
        out[f"torch_{d}_sweeps"] = n
        out[f"torch_{d}_max_pose_diff"] = float(f"{dev:.2e}") if same_kf else "keyframes differ"
    out["sim_cpu_ms_per_sweep"] = round(1e3 * t_sim / max(len(truth), 1), 1)
    out["threads"] = 1
    out["benchmark_wall_s"] = round(time.perf_counter() - t_start, 1)
    if recorder is not None:
        recorder.truth = list(truth_at(np.array([sc.column_stamps[0] for sc in recorder.scans])))
        recorder.save(args.save_scans)
    if args.save is not None:
        np.savez(args.save, truth=truth, truth_end=truth_end, odom=odom, ours=est, ours_no_loop=est_off,
                 kiss=kiss_traj if kiss is not None else np.zeros((0, 4, 4)), degenerate=np.array(degen),
                 keyframe=np.array(ours.track.keyframe))
    out["targets"] = {
        "drift_pct": "<= 0.5",
        "ate_m": "< kiss_icp_ate_m",
        "ms_per_sweep": "<= 20 and < kiss_icp_ms_per_sweep",
    }
    if blind is not None:
        out["targets"]["no_odom_drift_pct"] = "<= 1"
        out["targets"]["no_odom_ate_m"] = "well below odom_ate_m"
    print(json.dumps(out))


if __name__ == "__main__":
    main()
