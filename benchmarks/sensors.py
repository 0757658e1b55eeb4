"""Sensor benchmark in the NIOSH Experimental course (issue 5).

Measures, pinned to one CPU core (compute = process CPU time, which also
counts Mesa's render threads):
- Ouster scans 64x1024 and 64x2048 with motion distortion and noise (Embree), rays/s;
- the same 64x1024 rays with ``mujoco.mj_multiRay`` on the mine mesh as one MuJoCo mesh geom, in
  the same run: time ratio and the largest range difference with noise off;
- rays against other robots: a 64x1024 scan from robot 1 with robots 2 and 3 walking 1.5 m away
  (flat terrain), BodyCaster vs the per-frame rebuild it replaced (the others' triangles moved to
  their live poses and one Embree scene built of them each scan), same rays: the largest range
  difference between the two and the rays only one of them hits;
- render times per camera (ZED pair, segmentation, Boson) and SGBM, on the same pair at 672x376 and
  at the artifact network's 336x192 (``depth_size``: what a run with artifacts on matches);
- stereo depth quality at poses along a walk: valid fraction of the pixels that see rock at
  0.3-15 m (MuJoCo depth render as ground truth) and the depth error against the stereo error
  model dz = z^2 dd / (f b) with dd = 0.5 px; the texture gate off as the peer; the same pairs
  matched at 336x192 (keys ``..._336x192``, f of that size);
- the whole sensor suite's compute per simulated second per robot at the default rates.

Usage: python benchmarks/sensors.py [--mine DIR] [--sim-seconds S]
Without --mine the course is generated into /tmp first (~1 min). Last line: one JSON object.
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
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core: BLAS threads would only contend on it

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from minequad.backend import STREAMS  # noqa: E402
from minequad.backends.sim import SimBackend, SimBackendConfig  # noqa: E402
from minequad.messages import Mode, Twist  # noqa: E402
from minequad.sensors import lidar  # noqa: E402
from minequad.sensors.camera import camera_intrinsics  # noqa: E402
from minequad.sensors.motion import PoseHistory  # noqa: E402
from minequad.sensors.raycast import (  # noqa: E402
    BodyCaster,
    MeshScene,
    RayCaster,
    geom_triangles,
    mesh_model,
    mj_multiray_cast,
)
from minequad.sensors.stereo import StereoConfig, add_pixel_noise, num_disparities, stereo_depth  # noqa: E402
from minequad.worlds import load_mine  # noqa: E402


def cpu(fn, reps: int) -> tuple[float, object]:
    """Median process CPU seconds of ``fn()`` over ``reps`` runs (after one warm-up) and its last result."""
    out = fn()
    times = []
    for _ in range(reps):
        t = time.process_time()
        out = fn()
        times.append(time.process_time() - t)
    return float(np.median(times)), out


def moving_history(start: np.ndarray, yaw: float, v: float, wz: float, t_end: float) -> PoseHistory:
    h = PoseHistory()
    for t in np.arange(0.0, t_end + 1e-9, 0.005):
        a = yaw + wz * t
        p = start + np.array([np.cos(yaw), np.sin(yaw), 0.0]) * v * t
        h.add(t, p, [np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])
    return h


def rebuilt_scene_cast(bodies: BodyCaster, local: dict[int, tuple[np.ndarray, np.ndarray]],
                       origins: np.ndarray, directions: np.ndarray, max_range: float,
                       exclude_robot: int) -> np.ndarray:
    """The baseline: the other robots' triangles (``local``: geom -> its own-frame mesh) moved to
    their live poses and one Embree scene built of them, as BodyCaster did every scan before."""
    d = bodies.data
    verts, faces, n = [], [], 0
    for g, (v, f) in local.items():
        if bodies.geom_robot[g] != exclude_robot:
            verts.append(v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g])
            faces.append(f + n)
            n += len(v)
    return MeshScene(np.concatenate(verts), np.concatenate(faces)).cast(origins, directions, max_range)[0]


def robot_rays(reps: int = 20) -> dict[str, object]:
    """A 64x1024 scan's rays from robot 1 against robots 2 and 3 walking in place 1.5 m either side,
    the world stepped between scans so nothing cached survives: BodyCaster vs the rebuilt scene."""
    backend = SimBackend.from_terrain("flat", n_robots=3, fidelity="kinematic")
    world, bodies = backend.world, backend.caster.bodies
    local = {int(g): geom_triangles(world.model, int(g)) for g in np.flatnonzero(bodies.geom_robot >= 0)}
    for name in ("robot2", "robot3"):
        backend.set_mode(name, Mode.WALK)
        backend.send_twist(name, Twist(0.0, 0.0, 0.8))
    cfg = lidar.LidarConfig(columns=1024, noise=False)
    d_sensor = lidar.beam_directions(*lidar.beam_angles(cfg)).reshape(-1, 3)
    ours, base, err, hits, mismatch = [], [], 0.0, 0, 0
    for _ in range(reps):
        world.step(0.05)
        pose = world.robot("robot1").site_pose("lidar")
        dirs = d_sensor @ pose.rotation_matrix().T
        origins = np.ascontiguousarray(np.broadcast_to(pose.position, dirs.shape))
        t = time.process_time()
        dist, _, _ = bodies.cast(origins, dirs, cfg.max_range_m, exclude_robot=0)
        ours.append(time.process_time() - t)
        t = time.process_time()
        ref = rebuilt_scene_cast(bodies, local, origins, dirs, cfg.max_range_m, 0)
        base.append(time.process_time() - t)
        both = np.isfinite(dist) & np.isfinite(ref)
        err = max(err, float(np.abs(dist[both] - ref[both]).max(initial=0.0)))
        hits += int(both.sum())
        mismatch += int((np.isfinite(dist) != np.isfinite(ref)).sum())  # float32 rays grazing an edge
    backend.close()
    return {"robot_rays_1024_ms": round(float(np.median(ours)) * 1e3, 2),
            "robot_rays_1024_rebuilt_scene_ms": round(float(np.median(base)) * 1e3, 2),
            "robot_rays_rebuilt_scene_ratio": round(float(np.median(base) / np.median(ours)), 1),
            "robot_rays_hits_per_scan": hits // reps,
            "robot_rays_max_abs_diff_m": err, "robot_rays_hit_mismatch_rays": mismatch}


def stereo_quality(backend: SimBackend, st: StereoConfig, depth_sizes: tuple = (None, (336, 192)),
                   times=(0.5, 3.0, 6.0, 9.0)) -> dict[str, object]:
    """Stereo valid fraction and depth error on rock at 0.3-15 m, at poses of a straight walk, for each
    depth size (None: the image's) on the same noisy pairs."""
    rig, robot, model = backend.rig, backend.world.robot("robot1"), backend.world.model
    zl, zr = robot.camera_name("zed_left"), robot.camera_name("zed_right")
    w, h = st.size
    k = camera_intrinsics(model, zl, w, h)
    base = float(np.linalg.norm(robot.site_pose("zed_left").position - robot.site_pose("zed_right").position))
    rock_geom = (model.geom_group == 0) & (model.body_weldid[model.geom_bodyid] == 0)
    rng = np.random.default_rng(0)
    backend.set_mode("robot1", Mode.WALK)
    backend.send_twist("robot1", Twist(1.0, 0.0, 0.0))
    m = {s: {key: [] for key in ("valid", "valid_off", "rel", "err", "outl")} for s in depth_sizes}
    for t in times:
        backend.world.step(t - backend.world.time)
        left = add_pixel_noise(rig.rgb(zl, w, h), st.pixel_noise_std, rng)
        right = add_pixel_noise(rig.rgb(zr, w, h), st.pixel_noise_std, rng)
        for size in depth_sizes:
            cfg = st.model_copy(update={"depth_size": size})
            dw, dh = size or (w, h)
            seg, gt = rig.segmentation(zl, dw, dh), rig.depth(zl, dw, dh)
            rock = (seg >= 0) & rock_geom[np.maximum(seg, 0)] & (gt >= 0.3) & (gt <= 15.0)
            for c, key in ((cfg, "valid"), (cfg.model_copy(update={"min_texture": 0.0}), "valid_off")):
                d = stereo_depth(left, right, k, base, c)
                ok = rock & (d > 0)
                m[size][key].append(float(ok.sum() / max(rock.sum(), 1)))
                if key == "valid":
                    e = np.abs(d[ok] - gt[ok])
                    model_dz = gt[ok] ** 2 * 0.5 / (k.scaled(dw, dh).fx * base)
                    m[size]["err"].append(float(np.median(e)))
                    m[size]["rel"].append(float(np.median(e / model_dz)))
                    m[size]["outl"].append(float((e > 3 * model_dz).mean()))
    out: dict[str, object] = {}
    for size, q in m.items():
        sfx = "" if size is None else f"_{size[0]}x{size[1]}"
        kd = k if size is None else k.scaled(*size)
        out.update({f"stereo_valid_frac_rock{sfx}": round(float(np.mean(q["valid"])), 3),
                    f"stereo_valid_frac_rock_min{sfx}": round(float(np.min(q["valid"])), 3),
                    f"stereo_valid_frac_rock_gate_off{sfx}": round(float(np.mean(q["valid_off"])), 3),
                    f"stereo_median_abs_err_m{sfx}": round(float(np.median(q["err"])), 3),
                    f"stereo_median_err_over_model{sfx}": round(float(np.median(q["rel"])), 2),
                    f"stereo_frac_err_over_3_model{sfx}": round(float(np.mean(q["outl"])), 4),
                    f"stereo_unmatched_left_band_frac{sfx}":
                        round(num_disparities(kd, base, st.min_match_depth_m) / kd.width, 3)})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mine", type=Path, default=None, help="existing NIOSH EX mine directory")
    ap.add_argument("--sim-seconds", type=float, default=5.0)
    args = ap.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    res: dict[str, object] = {"one_core": True}

    mine_dir = args.mine
    if mine_dir is None:
        mine_dir = Path(tempfile.mkdtemp(prefix="minequad_bench_sensors_")) / "niosh_ex"
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "minequad.cli", "mine", "generate", "--preset", "niosh-ex",
                        "--out", str(mine_dir)], check=True, stdout=subprocess.DEVNULL)
        res["mine_generate_s"] = round(time.perf_counter() - t, 1)
    mine = load_mine(mine_dir)
    res["triangles"] = int(len(mine.faces))

    # --- Ray casting: Embree vs mj_multiRay on the same mesh, same rays.
    t = time.process_time()
    caster = RayCaster(mine.vertices, mine.faces, mine.face_material, mine.face_instance,
                       mine.meta["materials"])
    res["embree_build_s"] = round(time.process_time() - t, 3)
    start = np.asarray(mine.meta["start"]["position"], float) + np.array([0.0, 0.0, 0.7])
    yaw = float(mine.meta["start"].get("yaw", 0.0))
    refl = np.full(len(caster.materials), 0.2)
    rng = np.random.default_rng(0)
    hist = moving_history(start, yaw, 1.5, 0.5, 0.2)
    for cols in (1024, 2048):
        cfg = lidar.LidarConfig(columns=cols)
        pos, rot = hist.interpolate(lidar.column_stamps(0.2, cfg))
        def scan_once(cfg=cfg, pos=pos, rot=rot):
            return lidar.lidar_scan(caster, pos, rot, 0.2, cfg, refl, rng)

        sec, scan = cpu(scan_once, 10)
        res[f"lidar_{cols}_ms"] = round(sec * 1e3, 2)
        res[f"lidar_{cols}_mrays_per_s"] = round(64 * cols / sec / 1e6, 2)
        res[f"lidar_{cols}_valid_frac"] = round(float((scan.ranges > 0).mean()), 3)

    t = time.process_time()
    model = mesh_model(mine.vertices, mine.faces)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    res["mj_compile_s"] = round(time.process_time() - t, 2)
    cfg = lidar.LidarConfig(columns=1024, noise=False)
    dirs = lidar.beam_directions(*lidar.beam_angles(cfg)).reshape(-1, 3)
    sec_mj, ref = cpu(lambda: mj_multiray_cast(model, data, start, dirs, cfg.max_range_m), 3)
    sec_em, ours = cpu(lambda: caster.cast(start, dirs, cfg.max_range_m).distance, 3)
    both = np.isfinite(ref) & np.isfinite(ours)
    res["mj_multiray_1024_ms"] = round(sec_mj * 1e3, 2)
    res["embree_1024_cast_ms"] = round(sec_em * 1e3, 2)
    res["mj_multiray_ratio"] = round(sec_mj / sec_em, 1)
    res["max_abs_range_diff_m"] = float(np.abs(ours[both] - ref[both]).max())
    res["hit_mismatch_rays"] = int((np.isfinite(ref) != np.isfinite(ours)).sum())
    # The distorted scan casts each column from its own pose: mj_multiRay needs one call per column.
    cfg = lidar.LidarConfig(columns=1024, noise=False)
    pos, rot = hist.interpolate(lidar.column_stamps(0.2, cfg))
    d_sensor = lidar.beam_directions(*lidar.beam_angles(cfg))  # (H, W, 3)

    def mj_distorted():
        return [mj_multiray_cast(model, data, pos[c], d_sensor[:, c] @ rot[c].T, cfg.max_range_m)
                for c in range(cfg.columns)]

    sec_mjd, _ = cpu(mj_distorted, 2)
    sec_emd, _ = cpu(lambda: lidar.cast_scan(caster, pos, rot, cfg), 3)
    res["mj_multiray_distorted_1024_ms"] = round(sec_mjd * 1e3, 2)
    res["mj_multiray_distorted_ratio"] = round(sec_mjd / sec_emd, 1)

    res.update(robot_rays())

    # --- Cameras: one robot in the mine, renders and stereo matching.
    backend = SimBackend.from_mine(mine_dir, n_robots=1, fidelity="kinematic")
    rig, robot = backend.rig, backend.world.robot("robot1")
    st = StereoConfig()
    for name, (cam, w, h, seg) in {"zed_672x376": ("zed_left", 672, 376, False),
                                  "zed_1280x720": ("zed_left", 1280, 720, False),
                                  "segmentation_672x376": ("zed_left", 672, 376, True),
                                  "boson_320x256": ("boson", 320, 256, True)}.items():
        full = robot.camera_name(cam)
        fn = (lambda full=full, w=w, h=h: rig.segmentation(full, w, h)) if seg else \
             (lambda full=full, w=w, h=h: rig.rgb(full, w, h))
        res[f"render_{name}_ms"] = round(cpu(fn, 5)[0] * 1e3, 1)
    zl, zr = robot.camera_name("zed_left"), robot.camera_name("zed_right")
    intr = camera_intrinsics(backend.world.model, zl, 672, 376)
    left, right = rig.rgb(zl, 672, 376), rig.rgb(zr, 672, 376)
    sec, depth = cpu(lambda: stereo_depth(left, right, intr, 0.063, st), 5)
    res["sgbm_672x376_ms"] = round(sec * 1e3, 1)
    res["stereo_valid_frac_at_start"] = round(float((depth > 0).mean()), 3)
    net = st.model_copy(update={"depth_size": (336, 192)})
    sec, depth = cpu(lambda: stereo_depth(left, right, intr, 0.063, net), 5)
    res["sgbm_336x192_ms"] = round(sec * 1e3, 1)
    res["stereo_valid_frac_at_start_336x192"] = round(float((depth > 0).mean()), 3)
    res.update(stereo_quality(backend, st))
    rig.render_range_m = 0.0
    res["render_zed_672x376_no_culling_ms"] = round(cpu(lambda: rig.rgb(zl, 672, 376), 3)[0] * 1e3, 1)
    backend.close()

    # --- Whole suite, default rates, one robot walking the course.
    backend = SimBackend.from_mine(mine_dir, n_robots=1, fidelity="kinematic", config=SimBackendConfig())
    counts = dict.fromkeys(STREAMS, 0)
    for s in STREAMS:
        backend.subscribe("robot1", s, lambda m, s=s: counts.__setitem__(s, counts[s] + 1))
    backend.set_mode("robot1", Mode.WALK)
    backend.send_twist("robot1", Twist(1.0, 0.0, 0.05))
    backend.advance(0.5)  # renderer start-up and texture upload happen once
    backend.stats.clear()
    t0 = backend.clock.now()
    backend.advance(t0 + args.sim_seconds)
    sensors = {k: v for k, v in backend.stats.items() if k != "world"}
    res["sensor_suite_s_per_sim_s"] = round(sum(sensors.values()) / args.sim_seconds, 3)
    res["world_step_s_per_sim_s"] = round(backend.stats["world"] / args.sim_seconds, 3)
    res["per_stream_s_per_sim_s"] = {k: round(v / args.sim_seconds, 4) for k, v in sorted(sensors.items())}
    listed = ("lidar", "tof_left", "tof_right", "stereo", "thermal", "motion", "odom")  # the list
    res["listed_suite_s_per_sim_s"] = round(sum(sensors.get(k, 0.0) for k in listed) / args.sim_seconds, 3)
    res["messages"] = counts
    backend.close()
    res["targets"] = {"lidar_2048_ms": 50, "mj_multiray_ratio": 30, "max_abs_range_diff_m": 0.001,
                      "sensor_suite_s_per_sim_s": 0.5, "stereo_valid_frac_rock": 0.5,
                      "stereo_median_err_over_model": 1.0}
    print(json.dumps(res))


if __name__ == "__main__":
    main()
