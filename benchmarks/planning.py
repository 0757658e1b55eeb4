"""Benchmark of the Sec. V pipeline (paper eq. 1-6): ours against straightforward peers, in one run.

1. C-space, 160 x 160 cells x 32 headings (eq. 5), on a costmap from a drift scan:
   ours (cv2.dilate with the per-heading footprint, one thread) against the straightforward
   definition (per heading, per cell, the max over the footprint cells, a Python loop), the
   rotate -> dilate -> rotate-back approximation, and the torch path (CPU here).
2. Height map (eq. 1-2) from a 64 x 1024 OS-1 scan + two 224 x 171 pico flexx images:
   ours (numba, difference arrays) against a numpy scatter (np.bincount) of the same sums.
3. Planner (eq. 6): ours (numba Dijkstra with the virtual goal) against scipy's Dijkstra on the
   explicit lattice graph with a virtual goal node: same optimum, time.
4. The whole cycle (scan + ToF images -> height map -> costmap -> C-space -> plan -> prune -> twist)
   at successive poses down an analytic drift with rubble and a rail track, the sensors at the
   Vision 60 model's sites.

Prints one JSON object as its last line.
"""

from __future__ import annotations

import json
import math
import os
import time

import cv2
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from minequad.messages import Pose
from minequad.planning import cloud, cspace, heightmap
from minequad.planning import synthetic as syn
from minequad.planning.config import PlannerConfig
from minequad.planning.control import track
from minequad.planning.pipeline import Pipeline
from minequad.planning.planner import MOVE_CELLS, MOVES, plan, step_cost

cv2.setNumThreads(1)
os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def timeit(f, n):
    """(median wall ms, median CPU ms of this thread): the machine may be shared, CPU time is ours."""
    f()
    ts, cs = [], []
    for _ in range(n):
        t, c = time.perf_counter(), time.thread_time()
        f()
        ts.append(time.perf_counter() - t)
        cs.append(time.thread_time() - c)
    return 1e3 * float(np.median(ts)), 1e3 * float(np.median(cs))


def drift() -> syn.BoxDrift:
    rng = np.random.default_rng(0)
    boxes = [(0.0, 80.0, 0.6, 0.66, 0.12), (0.0, 80.0, 1.2, 1.26, 0.12)]  # rails
    for _ in range(40):  # rubble
        x, y = rng.uniform(2, 80), rng.uniform(-1.7, 0.4)
        s = rng.uniform(0.1, 0.3)
        boxes.append((x, x + s, y, y + s, rng.uniform(0.08, 0.3)))
    return syn.BoxDrift(width=4.0, height=3.0, boxes=boxes)


def sensors_at(world, body, ext, rng, cfg):
    scan = syn.os1_scan(world, syn.compose(body, ext["lidar"]), rng=rng, noise=0.015)
    tofs = [syn.tof_depth(world, syn.compose(body, ext[s]), s) for s in ("tof_left", "tof_right")]
    return scan, tofs


def to_sensor_clouds(scan, tofs, ext, cfg):
    out = [(cloud.lidar_points(scan, cfg.max_range), ext["lidar"])]
    out += [(cloud.tof_points(t, cfg.max_range, cfg.tof_stride), ext[t.frame]) for t in tofs]
    return out


# ---------------------------------------------------------------- peers
def height_map_bincount(points: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """Eq. (1)-(2) by numpy scatter: every point into every cell within T_d, z runs as differences."""
    n, nz, half = cfg.window, cfg.nz, cfg.window // 2
    p = np.asarray(points, float)
    r = int(math.ceil(cfg.T_d / cfg.cell)) + 1
    u = (p[:, 2] - cfg.z_lo) / cfg.dz
    t = cfg.T_z / cfg.dz
    k0 = np.floor(u - t + 1e-9).astype(int) + 1
    k1 = np.ceil(u + t - 1e-9).astype(int) - 1
    keep = (k1 >= 0) & (k0 <= nz - 1) & (k1 >= k0)
    p, k0, k1 = p[keep], np.maximum(k0[keep], 0), np.minimum(k1[keep], nz - 1)
    ci = np.rint(p[:, 0] / cfg.cell).astype(int) + half
    cj = np.rint(p[:, 1] / cfg.cell).astype(int) + half
    idx, wts, zs = [], [], []
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            i, j = ci + di, cj + dj
            d2 = (p[:, 0] - (i - half) * cfg.cell) ** 2 + (p[:, 1] - (j - half) * cfg.cell) ** 2
            m = (i >= 0) & (i < n) & (j >= 0) & (j < n) & (d2 < cfg.T_d ** 2)
            w = 1.0 / np.maximum(d2[m], cfg.d_eps ** 2)
            cell = (i[m] * n + j[m]) * (nz + 1)
            idx += [cell + k0[m], cell + k1[m] + 1]
            wts += [w, -w]
            zs += [p[m, 2], p[m, 2]]
    idx, wts, zs = np.concatenate(idx), np.concatenate(wts), np.concatenate(zs)
    size = n * n * (nz + 1)
    d = np.cumsum(np.bincount(idx, wts, size).reshape(n, n, nz + 1)[..., :nz], axis=-1)
    w = np.cumsum(np.bincount(idx, wts * zs, size).reshape(n, n, nz + 1)[..., :nz], axis=-1)
    d_next = np.concatenate([d[..., 1:], np.zeros((n, n, 1))], axis=-1)
    ok = (d > cfg.T_f) & (d > d_next)
    k = np.argmax(ok, axis=-1)
    ii, jj = np.indices((n, n))
    found = ok.any(axis=-1)
    h = np.where(found, w[ii, jj, k] / np.where(found, d[ii, jj, k], 1.0), np.nan)
    return h.astype(np.float32)


def cspace_rotate(G: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """The BRIEF's approximation: rotate the map, dilate with the axis-aligned rectangle, rotate back."""
    src = cspace.unknown_as_inf(G)
    src = np.where(np.isinf(src), np.float32(1e6), src)
    n = G.shape[0]
    rect = cspace.footprints(cfg)[0].astype(np.uint8)
    out = np.empty((cfg.headings, n, n), np.float32)
    for k in range(cfg.headings):
        deg = 360.0 * k / cfg.headings
        M = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), deg, 1.0)
        r = cv2.warpAffine(src, M, (n, n), flags=cv2.INTER_NEAREST, borderValue=1e6)
        dil = cv2.dilate(r, rect)
        out[k] = cv2.warpAffine(dil, M, (n, n), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                borderValue=1e6)
    out[out >= 1e6] = np.inf
    return out


def plan_scipy(C: np.ndarray, d_des: np.ndarray, cfg: PlannerConfig) -> float:
    """min L + D by scipy's Dijkstra on the explicit lattice (vectorised build) plus a virtual goal."""
    K, n, _ = C.shape
    N = K * n * n
    half = n // 2
    thr = cfg.cost_threshold
    k, i, j = np.indices(C.shape)
    k, i, j = k.ravel(), i.ravel(), j.ravel()
    c = C.ravel()
    x, y = (i - half) * cfg.cell, (j - half) * cfg.cell
    along = x * d_des[0] + y * d_des[1]
    terminal = along >= cfg.goal_distance - 1e-9
    theta = 2 * np.pi * k / K

    def allowed(c_to, c_from):
        return (c_to <= thr) | ((c_from > thr) & (c_to <= c_from) & np.isfinite(c_to))

    rows, cols, w = [np.flatnonzero(terminal)], [np.full(terminal.sum(), N)], []
    w.append(cfg.L_D * (np.hypot(x, y) - along)[terminal])
    src = ~terminal
    for (di, dj), cells in zip(MOVES, MOVE_CELLS, strict=True):
        i2, j2 = i + di, j + dj
        inside = src & (i2 >= 0) & (i2 < n) & (j2 >= 0) & (j2 < n)
        v = np.flatnonzero(inside)
        u = (k[v] * n + i2[v]) * n + j2[v]
        ok = allowed(c[u], c[v])
        for a, b in cells:
            if a or b:
                ok &= allowed(c[(k[v] * n + i[v] + a) * n + j[v] + b], c[v])
        v, u = v[ok], u[ok]
        rows.append(v)
        cols.append(u)
        w.append(step_cost(di * cfg.cell, dj * cfg.cell, 0.0, theta[v], c[v], cfg))
    for dk in (1, K - 1):
        v = np.flatnonzero(src)
        u = (((k[v] + dk) % K) * n + i[v]) * n + j[v]
        ok = allowed(c[u], c[v])
        rows.append(v[ok])
        cols.append(u[ok])
        w.append(np.full(ok.sum(), cfg.L_theta * 2 * np.pi / K))
    g = scipy.sparse.csr_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))),
                                shape=(N + 1, N + 1))
    dist = scipy.sparse.csgraph.dijkstra(g, indices=(0 * n + half) * n + half)
    return float(dist[N])


def main() -> None:
    cfg = PlannerConfig()
    world = drift()
    # the Vision 60 model's sensor sites (sim/vision60), as the simulator and the robot have them
    from minequad.robot.world import World

    ext = World.terrain("flat", n_robots=1, fidelity="kinematic").robot("robot1").mounts()
    rng = np.random.default_rng(1)

    # a realistic costmap: a few cycles down the drift, G fused over frames
    pipe = Pipeline(cfg)
    for s in range(5):
        body = Pose.from_xy_yaw(6.0 + 0.06 * s, 0.1, 0.05, z=0.47)
        scan, tofs = sensors_at(world, body, ext, rng, cfg)
        cyc = pipe.cycle(body, to_sensor_clouds(scan, tofs, ext, cfg), np.array([1.0, 0.0]))
    G = cspace.fill_blind(cyc.G, cfg)

    # ---- 1. C-space
    ours = cspace.configuration_space(G, cfg)
    cspace_ms, cspace_cpu = timeit(lambda: cspace.configuration_space(G, cfg), 50)
    fmax_ms, _ = timeit(lambda: cspace.footprint_max(G, cfg), 50)
    t = time.perf_counter()
    naive_max = cspace.footprint_max_naive(G, cfg)
    naive = cspace.blur_y(naive_max, cfg)
    naive_ms = 1e3 * (time.perf_counter() - t)
    equal = bool(np.array_equal(ours, naive))
    eq5_equal = bool(np.array_equal(cspace.footprint_max(G, cfg), naive_max))
    rot = cspace_rotate(G, cfg)
    rot_ms, _ = timeit(lambda: cspace_rotate(G, cfg), 10)
    exact = cspace.footprint_max(G, cfg)
    mism = float(np.mean(~((rot == exact) | (np.isinf(rot) & np.isinf(exact)))))
    import torch

    torch.set_num_threads(1)
    Ct = cspace.configuration_space_torch(G, cfg, device="cpu").numpy()
    torch_ms, _ = timeit(lambda: cspace.configuration_space_torch(G, cfg, device="cpu"), 10)
    fin = np.isfinite(ours)
    torch_equal = bool(np.array_equal(np.isinf(Ct), np.isinf(ours))
                       and np.allclose(Ct[fin], ours[fin], atol=1e-6))

    # ---- 2. height map
    body = Pose.from_xy_yaw(10.0, 0.1, 0.05, z=0.47)
    scan, tofs = sensors_at(world, body, ext, rng, cfg)
    sens = to_sensor_clouds(scan, tofs, ext, cfg)
    parts = cloud.fused_parts(body, sens)
    P = cloud.fused_cloud(body, sens)
    h = heightmap.height_map_fused(parts, cfg)
    hm_ms, hm_cpu = timeit(lambda: heightmap.height_map_fused(parts, cfg), 20)
    h_peer = height_map_bincount(P, cfg)
    hm_peer_ms, _ = timeit(lambda: height_map_bincount(P, cfg), 3)
    hm_equal = bool(np.array_equal(np.isnan(h), np.isnan(h_peer))
                    and np.allclose(h[np.isfinite(h)], h_peer[np.isfinite(h_peer)], atol=1e-4))

    # ---- 3. planner
    C = ours
    d_des = np.array([1.0, 0.0])
    p = plan(C, d_des, cfg)
    plan_ms, plan_cpu = timeit(lambda: plan(C, d_des, cfg), 20)
    t = time.perf_counter()
    best = plan_scipy(C, d_des, cfg)
    plan_peer_ms = 1e3 * (time.perf_counter() - t)
    plan_equal = bool(abs(p.cost + p.direction_cost - best) <= 1e-9 * max(1.0, best))

    # ---- 4. the whole cycle, 60 frames walking down the drift at 0.6 m/s, replanning at 10 Hz
    pipe = Pipeline(cfg)
    frames = []
    for s in range(60):
        body = Pose.from_xy_yaw(4.0 + 0.06 * s, 0.2 * np.sin(0.05 * s), 0.05 * np.cos(0.1 * s), z=0.47)
        frames.append((body, *sensors_at(world, body, ext, rng, cfg)))
    cycle_ms, cycle_cpu, stages, stages_cpu, status = [], [], [], [], []
    for body, scan, tofs in frames:
        t, c = time.perf_counter(), time.thread_time()
        cyc = pipe.cycle(body, to_sensor_clouds(scan, tofs, ext, cfg), np.array([1.0, 0.0]))
        tw = track(cyc.trajectory, 0.0, np.zeros(3), cfg) if cyc.trajectory is not None else None
        cycle_ms.append(1e3 * (time.perf_counter() - t))
        cycle_cpu.append(1e3 * (time.thread_time() - c))
        stages.append(cyc.ms)
        stages_cpu.append(cyc.cpu_ms)
        status.append(cyc.plan.status.value)
        assert tw is None or np.isfinite(tw.vx)
    warm = cycle_ms[3:]
    stage_med = {k: round(float(np.median([s[k] for s in stages[3:]])), 2) for k in stages[0]}
    stage_cpu = {k: round(float(np.median([s[k] for s in stages_cpu[3:]])), 2) for k in stages_cpu[0]}
    out = {
        "cspace_ms": round(cspace_ms, 3),
        "cspace_cpu_ms": round(cspace_cpu, 3),
        "cspace_eq5_ms": round(fmax_ms, 3),
        "cspace_naive_ms": round(naive_ms, 1),
        "cspace_naive_ratio": round(naive_ms / cspace_ms, 1),
        "cspace_equal": equal,
        "cspace_eq5_equal": eq5_equal,
        "cspace_rotate_ms": round(rot_ms, 3),
        "cspace_rotate_mismatch_frac": round(mism, 4),
        "cspace_torch_cpu_ms": round(torch_ms, 3),
        "cspace_torch_equal": torch_equal,
        "heightmap_ms": round(hm_ms, 2),
        "heightmap_cpu_ms": round(hm_cpu, 2),
        "heightmap_bincount_ms": round(hm_peer_ms, 1),
        "heightmap_ratio": round(hm_peer_ms / hm_ms, 1),
        "heightmap_equal": hm_equal,
        "points": int(len(P)),
        "plan_ms": round(plan_ms, 2),
        "plan_cpu_ms": round(plan_cpu, 2),
        "plan_scipy_ms": round(plan_peer_ms, 1),
        "plan_ratio": round(plan_peer_ms / plan_ms, 1),
        "plan_equal": plan_equal,
        "plan_expanded": p.expanded,
        "cycle_ms": round(float(np.median(warm)), 2),
        "cycle_p90_ms": round(float(np.percentile(warm, 90)), 2),
        "cycle_cpu_ms": round(float(np.median(cycle_cpu[3:])), 2),
        "cycle_stages_ms": stage_med,
        "cycle_stages_cpu_ms": stage_cpu,
        "cycle_ok_frac": round(float(np.mean([s == "ok" for s in status])), 3),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
    }
    print(f"C-space {cfg.window}x{cfg.window}x{cfg.headings}: ours {cspace_ms:.2f} ms, naive "
          f"{naive_ms:.0f} ms (x{naive_ms / cspace_ms:.0f}), equal {equal}; rotate-dilate-rotate "
          f"{rot_ms:.2f} ms with {100 * mism:.1f} % cells wrong; torch CPU {torch_ms:.2f} ms, "
          f"equal {torch_equal}")
    print(f"height map from {len(P)} points: ours {hm_ms:.1f} ms, bincount {hm_peer_ms:.0f} ms, "
          f"equal {hm_equal}")
    print(f"plan: ours {plan_ms:.1f} ms ({p.expanded} settled), scipy lattice {plan_peer_ms:.0f} ms, "
          f"same optimum {plan_equal}")
    print(f"cycle: median {out['cycle_ms']} ms wall ({out['cycle_cpu_ms']} ms CPU), "
          f"p90 {out['cycle_p90_ms']} ms, "
          f"stages {stage_med} wall, {stage_cpu} CPU")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
