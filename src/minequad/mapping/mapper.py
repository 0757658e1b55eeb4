"""The mapping pipeline, one sweep at a time (paper Sec. VI).

Per sweep: de-rotate with the IMU to the sweep start, take the T265 pose
change as the motion guess (without a T265: the last ICP motion as constant
velocity, turned by the gyro's integrated rotation), register the sweep to the
active keyframe by projective point-to-plane ICP (directions the scene does not
constrain keep the guess), fuse it into the keyframe, and output the pose. A new keyframe
starts (seeded from the active one re-rendered at the new origin) when the
active one represents too little of the sweep or the pose is too far from
its origin; the finished keyframe joins the GTSAM pose graph with its ICP and
odometry edges, loop closures are sought for it, and the graph is optimised.
A graph update GTSAM cannot solve drops the sweep: the mapper is left as it was
before it (:class:`GraphError` tells the caller).
"""

from __future__ import annotations

import bisect
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from minequad.geometry import interpolate_pose, rotation_angle, se3_inverse
from minequad.mapping import loopclosure
from minequad.mapping.config import MapperConfig
from minequad.mapping.deskew import check_scan, deskew, gyro_rotations
from minequad.mapping.geometry import LIDAR_OFFSET, T265_OFFSET, Projection
from minequad.mapping.icp import IcpResult, register
from minequad.mapping.keyframe import Keyframe
from minequad.mapping.ops import make_ops
from minequad.mapping.posegraph import GraphError, PoseGraph, left_to_right
from minequad.messages import Imu, LidarScan, OdomPose, Pose


@dataclass
class SweepResult:
    stamp: float  # the sweep start: the time the pose refers to
    pose: np.ndarray  # 4x4 world from LiDAR, with the graph as it is now
    keyframe: int
    new_keyframe: bool
    degenerate: int  # number of degenerate directions of this sweep's ICP
    inliers: int
    coverage: float
    loop_closures: int
    ms: float


@dataclass
class _Track:
    stamps: list[float] = field(default_factory=list)
    keyframe: list[int] = field(default_factory=list)
    local: list[np.ndarray] = field(default_factory=list)  # keyframe from LiDAR


def _interp_pose(ta: float, a: np.ndarray, tb: float, b: np.ndarray, t: float) -> np.ndarray:
    s = 0.0 if tb <= ta else float(np.clip((t - ta) / (tb - ta), 0.0, 1.0))
    return interpolate_pose(a, b, s)


def synthetic_rig() -> dict[str, Pose]:
    """The sensor mounts of :mod:`minequad.mapping.synthetic`'s traverses (the Vision 60's sites)."""
    return {"lidar": Pose(LIDAR_OFFSET.copy()), "imu": Pose(np.zeros(3)), "t265": Pose(T265_OFFSET.copy())}


def rig_transforms(extrinsics: dict[str, Pose]) -> tuple[np.ndarray, np.ndarray]:
    """(LiDAR-from-IMU rotation 3x3, T265-from-LiDAR transform 4x4) from body-from-sensor poses."""
    missing = [s for s in ("lidar", "imu", "t265") if s not in extrinsics]
    if missing:
        raise ValueError(f"mapper: extrinsics missing for {', '.join(missing)}")
    lidar, imu, t265 = (extrinsics[s] for s in ("lidar", "imu", "t265"))
    lidar_from_imu = lidar.rotation_matrix().T @ imu.rotation_matrix()
    return lidar_from_imu, se3_inverse(t265.matrix()) @ lidar.matrix()


class Mapper:
    """Feed IMU and odometry as they come and each LiDAR sweep; read poses, keyframes, graph."""

    def __init__(self, config: MapperConfig | None = None, initial_pose: np.ndarray | None = None,
                 extrinsics: dict[str, Pose] | None = None) -> None:
        """``extrinsics``: body-from-sensor poses of ``lidar``, ``imu`` and ``t265`` (a backend's
        ``extrinsics(robot)``); None: the Vision 60 rig the scripted traverses use."""
        self.cfg = cfg = config or MapperConfig()
        self.initial_pose = np.eye(4) if initial_pose is None else np.array(initial_pose, float)
        self.graph = PoseGraph(cfg.graph)
        self.ops = make_ops(cfg.device)
        self.keyframes: dict[int, Keyframe] = {}
        self.active: Keyframe | None = None
        self.projection: Projection | None = None
        self.track = _Track()
        self.loops: list[loopclosure.LoopClosure] = []
        self.path_m: dict[int, float] = {}
        self._imu: deque[tuple[float, np.ndarray]] = deque(maxlen=400)
        self._odom: deque[tuple[float, np.ndarray]] = deque(maxlen=400)
        self._odom_t: deque[float] = deque(maxlen=400)
        self._kf_odom: dict[int, np.ndarray | None] = {}
        self._last_odom: np.ndarray | None = None  # odom LiDAR pose at the previous sweep start
        self._last_delta = np.eye(4)  # motion between the last two sweep starts (constant velocity)
        self._last_dt = 0.0  # ... and the time between them
        self._last_t0: float | None = None
        self._velocity: np.ndarray | None = None  # smoothed registered velocity, this sweep's frame
        self._first_raw: tuple | None = None  # first sweep, kept while its translation is not de-skewed
        self._path = 0.0
        self._last_world: np.ndarray | None = None
        self._last_result: IcpResult | None = None
        self._up_world: np.ndarray | None = None
        self._lidar_from_imu, self._lidar_in_t265 = rig_transforms(extrinsics or synthetic_rig())

    # ------------------------------------------------------------------ inputs
    def add_imu(self, msg: Imu) -> None:
        w = np.asarray(msg.angular_velocity, float)
        if not np.all(np.isfinite(w)):
            raise ValueError(f"imu.angular_velocity: NaN/inf at stamp {msg.stamp}")
        self._imu.append((float(msg.stamp), w))

    def add_odom(self, msg: OdomPose) -> None:
        if self.cfg.odometry == "none":
            return
        t = msg.pose.matrix()
        if not np.all(np.isfinite(t)):
            raise ValueError(f"odom.pose: NaN/inf at stamp {msg.stamp}")
        if msg.confidence <= 0:
            return  # the T265 lost tracking: no motion guess from it
        self._odom.append((float(msg.stamp), t @ self._lidar_in_t265))
        self._odom_t.append(float(msg.stamp))

    def odom_at(self, t: float) -> np.ndarray | None:
        """Odometry pose of the LiDAR at ``t`` (interpolated; None outside what is buffered)."""
        if not self._odom or t > self._odom[-1][0] + 0.05 or t < self._odom[0][0] - 0.05:
            return None
        j = bisect.bisect_left(self._odom_t, t)
        if j <= 0:
            return self._odom[0][1].copy()
        if j >= len(self._odom_t):
            return self._odom[-1][1].copy()
        (ta, a), (tb, b) = self._odom[j - 1], self._odom[j]
        return _interp_pose(ta, a, tb, b, t)

    # ------------------------------------------------------------------ one sweep
    _STATE = ("active", "_last_odom", "_last_delta", "_last_dt", "_last_t0", "_first_raw", "_path",
              "_last_world", "_last_result", "_up_world", "_velocity")

    def process(self, scan: LidarScan) -> SweepResult:
        """Map one sweep. Raises ValueError for a sweep it cannot use and :class:`GraphError` when
        GTSAM fails on the graph update; either way the mapper is as it was before the sweep."""
        saved = {k: getattr(self, k) for k in self._STATE}
        kfs, kf_odom, path_m = dict(self.keyframes), dict(self._kf_odom), dict(self.path_m)
        n_loops = len(self.loops)
        try:
            return self._process(scan)
        except GraphError:
            for k, v in saved.items():
                setattr(self, k, v)
            self.keyframes, self._kf_odom, self.path_m = kfs, kf_odom, path_m
            del self.loops[n_loops:]
            self._refresh_poses()
            raise

    def _process(self, scan: LidarScan) -> SweepResult:
        t_start = time.perf_counter()
        if self.projection is None:
            check_scan(scan)
            self.projection = Projection(scan.elevations, scan.azimuths)
        check_scan(scan, self.projection)
        cfg = self.cfg
        t0, t1 = float(scan.column_stamps[0]), float(scan.column_stamps[-1])
        o0, o1 = self.odom_at(t0), self.odom_at(t1)
        velocity = None
        if cfg.deskew_translation:
            # Constant velocity from the last registered motion (KISS-ICP's model), or the T265's
            # over this sweep, which follows accelerations, unless it jumped (a relocalisation).
            velocity = self._cv_velocity()
            if o0 is not None and o1 is not None and t1 > t0:
                # The jump test only against motion registered in this keyframe: the sweep that
                # started it was registered to a keyframe that no longer represented it well.
                ref = self._cv_velocity_in_keyframe()
                v_odom = o0[:3, :3].T @ (o1[:3, 3] - o0[:3, 3]) / (t1 - t0)
                ok = ref is None or np.linalg.norm(v_odom - ref) < cfg.odom_jump_mps
                velocity = v_odom if ok else ref
        imu = [(s, w) for s, w in self._imu if t0 - 0.02 <= s <= t1 + 0.02]
        stamps = np.array([s for s, _ in imu])
        gyro = np.array([w for _, w in imu]).reshape(-1, 3)
        # Only the columns the keyframe update uses are de-skewed; ICP takes a subset of those.
        fs = cfg.keyframe.fuse_col_step
        sweep = deskew(scan, self.projection, stamps, gyro, self._lidar_from_imu, velocity, fs)

        def full() -> np.ndarray:  # a new keyframe starts from every column of its first sweep
            sw = deskew(scan, self.projection, stamps, gyro, self._lidar_from_imu, velocity)
            return sw.points[sw.valid]

        if self.active is None:
            kf = self._new_keyframe(t0, self.initial_pose, None, None, full(), o0)
            self._last_odom, self._last_world, self._last_t0 = o0, self.initial_pose.copy(), t0
            if cfg.deskew_translation and velocity is None:
                self._first_raw = (scan, stamps, gyro)
            return self._finish(t0, np.eye(4), kf, True, None, 1.0, 0, t_start)

        # Motion guess: the T265 pose change since the last sweep start, else constant velocity.
        kf = self.active
        prev_local = self.track.local[-1]
        if o0 is not None and self._last_odom is not None:
            delta = se3_inverse(self._last_odom) @ o0
        else:
            delta = self._motion_prior(t0)
        guess = prev_local @ delta
        ic = cfg.icp
        cs = max(ic.col_step // fs, 1)

        def subsample(sw) -> np.ndarray:
            return sw.points[:: ic.row_step, ::cs][sw.valid[:: ic.row_step, ::cs]]

        sub = subsample(sweep)
        res = register(kf, sub, guess, ic)
        local = res.transform if res.ok else guess
        if self._first_raw is not None and res.ok and t0 > self._last_t0:
            # The first keyframe was made without the motion within its sweep (nothing knew it yet):
            # now the first registration does; make it again de-skewed, and register this sweep again.
            velocity = local[:3, 3] / (t0 - self._last_t0)
            scan0, st0, gy0 = self._first_raw
            sw0 = deskew(scan0, self.projection, st0, gy0, self._lidar_from_imu, velocity)
            kf = Keyframe(kf.index, kf.stamp, self.projection, kf.pose, self.cfg.keyframe, self.ops)
            kf.integrate(sw0.points[sw0.valid])
            self.keyframes[kf.index] = self.active = kf
            sweep = deskew(scan, self.projection, stamps, gyro, self._lidar_from_imu, velocity, fs)
            sub = subsample(sweep)
            res = register(kf, sub, local, ic)
            local = res.transform if res.ok else local
        self._first_raw = None
        self._last_result = res
        cov = kf.coverage(sub, local)
        self._last_delta = se3_inverse(prev_local) @ local
        self._last_dt, self._last_t0 = t0 - self._last_t0, t0
        self._smooth_velocity()
        self._last_odom = o0
        world = kf.pose @ local
        if self._last_world is not None:
            self._path += float(np.linalg.norm(world[:3, 3] - self._last_world[:3, 3]))
        self._last_world = world

        k = cfg.keyframe
        far = (
            np.linalg.norm(local[:3, 3]) > k.max_distance_m
            or np.rad2deg(rotation_angle(local)) > k.max_angle_deg
        )
        n_loops = 0
        if cov < k.min_coverage or far:
            before = len(self.loops)
            kf = self._new_keyframe(t0, world, kf, local, full(), o0, res)
            n_loops = len(self.loops) - before
            return self._finish(t0, np.eye(4), kf, True, res, cov, n_loops, t_start)
        kf.integrate(sweep.points[sweep.valid], local)
        return self._finish(t0, local, kf, False, res, cov, 0, t_start)

    def _cv_velocity_in_keyframe(self) -> np.ndarray | None:
        tr = self.track
        if len(tr.stamps) < 2 or tr.keyframe[-1] != tr.keyframe[-2] or tr.stamps[-1] <= tr.stamps[-2]:
            return None
        return self._last_delta[:3, 3] / self._last_dt

    def _cv_velocity(self) -> np.ndarray | None:
        """Constant velocity (sensor frame) from the registered motion, across keyframes, smoothed."""
        return None if self._velocity is None else self._velocity.copy()

    def _smooth_velocity(self) -> None:
        # Each sweep is de-skewed with the velocity of the motion before it, and a velocity error
        # biases the registered pose against it by half a sweep's worth: taken raw, the error comes
        # back with the opposite sign every sweep, undamped (the poses zigzag). Smoothed, it decays.
        if self._last_dt <= 0:
            return
        rot = self._last_delta[:3, :3]
        v = rot.T @ self._last_delta[:3, 3] / self._last_dt
        a = self.cfg.velocity_gain
        self._velocity = v if self._velocity is None else a * v + (1 - a) * rot.T @ self._velocity

    def _motion_prior(self, t0: float) -> np.ndarray:
        """Pose of this sweep's start in the previous one's without odometry: the gyro's integrated
        rotation, and the last registered translation scaled to the time since (constant velocity)."""
        delta = np.eye(4)
        if self._velocity is not None:
            delta[:3, 3] = self._velocity * (t0 - self._last_t0)
        imu = [(s, w) for s, w in self._imu if self._last_t0 - 0.02 <= s <= t0 + 0.02]
        if imu:
            stamps = np.array([s for s, _ in imu])
            gyro = np.array([w for _, w in imu]) @ self._lidar_from_imu.T
            delta[:3, :3] = gyro_rotations(np.array([t0]), self._last_t0, stamps, gyro)[0]
        else:
            delta[:3, :3] = self._last_delta[:3, :3]
        return delta

    def _finish(
        self,
        t0: float,
        local: np.ndarray,
        kf: Keyframe,
        new: bool,
        res: IcpResult | None,
        cov: float,
        n_loops: int,
        t_start: float,
    ) -> SweepResult:
        self.track.stamps.append(t0)
        self.track.keyframe.append(kf.index)
        self.track.local.append(local)
        degen = res.degeneracy.n_degenerate if (res is not None and res.degeneracy is not None) else 0
        return SweepResult(
            t0,
            kf.pose @ local,
            kf.index,
            new,
            degen,
            res.n_inliers if res else 0,
            cov,
            n_loops,
            1e3 * (time.perf_counter() - t_start),
        )

    # ------------------------------------------------------------------ keyframes and the graph
    def _new_keyframe(
        self,
        stamp: float,
        pose: np.ndarray,
        prev: Keyframe | None,
        prev_from_new: np.ndarray | None,
        points: np.ndarray,
        odom: np.ndarray | None,
        res: IcpResult | None = None,
    ) -> Keyframe:
        i = len(self.keyframes)
        kf = Keyframe(i, stamp, self.projection, pose, self.cfg.keyframe, self.ops)
        if prev is not None:
            kf.seeded_from(prev, prev_from_new)
        kf.integrate(points)
        self.keyframes[i] = kf
        self._kf_odom[i] = odom
        self.path_m[i] = self._path
        self.active = kf
        g = self.cfg.graph
        self.graph.add_node(i, pose, stamp, fixed=prev is None)
        if g.attitude and odom is not None:
            if self._up_world is None:  # the odometry frame's up, in the map frame
                self._up_world = (pose[:3, :3] @ odom[:3, :3].T)[:, 2]
            self.graph.add_attitude(i, self._up_world, odom[:3, :3].T[:, 2], g.attitude_sigma_rad)
        if prev is not None:
            o_prev = self._kf_odom.get(prev.index)
            odom_edge = g.odom and odom is not None and o_prev is not None
            if res is not None and res.ok:
                # Along directions ICP could not see, the odometry edge decides when there is one;
                # otherwise the edge carries the constant-velocity guess ICP kept there.
                d_sigma = g.degenerate_sigma_m if odom_edge else g.motion_sigma_m
                cov_l = res.covariance(g.icp_sigma_m, [g.icp_floor_rad] * 3 + [g.icp_floor_m] * 3, d_sigma)
                self.graph.add_edge(prev.index, i, prev_from_new, left_to_right(cov_l, prev_from_new), "icp")
            if odom_edge:
                rel = se3_inverse(o_prev) @ odom
                d = float(np.linalg.norm(rel[:3, 3]))
                sr = g.odom_sigma_rad + g.odom_sigma_rad_per_m * d
                st = g.odom_sigma_m + g.odom_sigma_per_m * d
                self.graph.add_edge(prev.index, i, rel, np.diag([sr] * 3 + [st] * 3) ** 2, "odom")
            elif res is None or not res.ok:  # no ICP and no odometry: the motion guess, loosely
                self.graph.add_edge(
                    prev.index, i, prev_from_new, np.diag([0.1] * 3 + [1.0] * 3) ** 2, "motion"
                )
            extra = 0
            if self.cfg.loop.enabled:
                extra = self._close_loops(prev)
            self.graph.optimise(extra_iterations=2 if extra else 0)
            self._refresh_poses()
        else:
            self.graph.optimise()
        return kf

    def _close_loops(self, finished: Keyframe) -> int:
        poses = {i: k.pose for i, k in self.keyframes.items() if i != self.active.index}
        found = 0
        for j in loopclosure.candidates(poses, self.path_m, finished.index, self.cfg.loop)[
            : self.cfg.loop.max_candidates
        ]:
            target = self.keyframes[j]
            guess = se3_inverse(target.pose) @ finished.pose
            between = abs(self.path_m[finished.index] - self.path_m[j])
            lc = loopclosure.verify(target, finished, guess, between, self.cfg.loop)
            if lc is None:
                continue
            g = self.cfg.graph
            floor = [g.icp_floor_rad] * 3 + [g.icp_floor_m] * 3
            cov_l = lc.icp.covariance(g.icp_sigma_m, floor, g.degenerate_sigma_m)  # verify: not degenerate
            cov_r = left_to_right(cov_l, lc.transform)
            bound = self.cfg.loop.drift_floor_m + self.cfg.loop.drift_fraction * between
            sigma_t = float(np.sqrt(np.linalg.eigvalsh(cov_r[3:, 3:]).max()))
            self.graph.add_edge(j, finished.index, lc.transform, cov_r, "loop", robust_scale=bound / sigma_t)
            self.loops.append(lc)
            found += 1
        return found

    def _refresh_poses(self) -> None:
        for i, p in self.graph.poses().items():
            self.keyframes[i].pose = p

    # ------------------------------------------------------------------ outputs
    def trajectory(
        self, keyframe_poses: dict[int, np.ndarray] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sweep-start stamps (N,) and world poses (N, 4, 4) with the latest keyframe poses (or
        ``keyframe_poses``, e.g. :meth:`PoseGraph.batch_without`)."""
        kp = keyframe_poses or {i: k.pose for i, k in self.keyframes.items()}
        poses = np.array([kp[k] @ loc for k, loc in zip(self.track.keyframe, self.track.local, strict=True)])
        return np.array(self.track.stamps), poses.reshape(-1, 4, 4)

    def pose(self) -> np.ndarray | None:
        if not self.track.local:
            return None
        return self.keyframes[self.track.keyframe[-1]].pose @ self.track.local[-1]

    def summary(self) -> dict[str, float]:
        return {
            "keyframes": len(self.keyframes),
            "loop_closures": len(self.loops),
            "path_m": self._path,
            "edges": len(self.graph.edges),
        }
