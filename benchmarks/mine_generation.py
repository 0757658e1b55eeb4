"""Mine generation: NIOSH EX course and a random 2 km mine, generated and compiled in MuJoCo.

Ours: floors as height fields, walls/roofs as boxes, the full mesh visual only.
Baseline (the naive way): the same world with its full rock mesh as MuJoCo
collision geometry, which MuJoCo must turn into convex hulls at compile time.
Runs on one core (threads pinned to 1). Last line: one JSON object.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import torch  # noqa: E402

from minequad.worlds.mine import MineConfig, generate, load_preset, write_mine  # noqa: E402

torch.set_num_threads(1)


def probe_collisions(xml: Path, meta: dict, n: int = 150) -> float:
    """Fraction of points 1 m above drift floors where a 10 cm sphere touches the world's collision geometry.

    Faithful collision: ~0 (the points are in free space). A mesh collided as its convex hull: ~1.
    """
    import numpy as np

    text = xml.read_text().replace(
        "</worldbody>", '<body name="probe"><freejoint/><geom type="sphere" size="0.1"/></body></worldbody>')
    tmp = xml.with_name("probe_" + xml.name)
    tmp.write_text(text)
    m = mujoco.MjModel.from_xml_path(str(tmp))
    d = mujoco.MjData(m)
    pts = []
    for e in meta["edges"]:
        pl = np.array(e["polyline"])
        pts.extend(pl[len(pl) // 4: 3 * len(pl) // 4: max(1, len(pl) // 6)])
    pts = np.array(pts)[:: max(1, len(pts) // n)] + [0, 0, 1.0]
    hits = 0
    for p in pts:
        d.qpos[:7] = [*p, 1, 0, 0, 0]
        mujoco.mj_forward(m, d)
        hits += d.ncon > 0
    return round(hits / len(pts), 3)


def run(name: str, cfg: MineConfig, topo: Path | None, arts: Path | None, out: Path, naive: bool) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    built = generate(cfg, topo, arts)
    xml = write_mine(built, out)
    t_gen = time.perf_counter() - t0
    t1 = time.perf_counter()
    model = mujoco.MjModel.from_xml_path(str(xml))
    t_compile = time.perf_counter() - t1
    cpu = time.process_time() - c0  # one thread: CPU time is what one core needs, whatever the load
    err = built.meta["layout"]["edge_length_error"]
    res = {
        "generate_s": round(t_gen, 2), "compile_s": round(t_compile, 2),
        "generate_and_compile_s": round(t_gen + t_compile, 2),
        "generate_and_compile_cpu_s": round(cpu, 2),
        "stages_s": {k: round(v, 2) for k, v in built.timings.items()},
        "triangles": int(len(built.faces)), "drifts": len(built.meta["edges"]),
        "total_length_m": built.meta["total_length_m"],
        "edge_length_error": {k: err[k] for k in ("p50", "p90", "max")},
        "edges_within_10pct": round(float(sum(abs(e["length_m"] / e["listed_length_m"] - 1) <= 0.10
                                              for e in built.meta["edges"]) / len(built.meta["edges"])), 3),
        "clearance_conflicts": len(built.meta["layout"]["clearance_conflicts"]),
        "collision_geoms": int((model.geom_group == 3).sum()), "hfields": int(model.nhfield),
        "probe_in_collision": probe_collisions(xml, built.meta),
    }
    if naive:
        naive_xml = write_mine(built, out, full_mesh_collision=True)
        t2 = time.perf_counter()
        try:
            mujoco.MjModel.from_xml_path(str(naive_xml))
            res["naive_full_mesh_compile_s"] = round(time.perf_counter() - t2, 2)
            res["naive_probe_in_collision"] = probe_collisions(naive_xml, built.meta)
        except ValueError as e:
            res["naive_full_mesh_compile_s"] = None
            res["naive_error"] = str(e).splitlines()[0]
    print(name, json.dumps(res), flush=True)
    return res


def main() -> None:
    topo, arts, _ = load_preset("niosh-ex")
    with tempfile.TemporaryDirectory() as tmp:
        ex = run("niosh_ex", MineConfig(seed=0), topo, arts, Path(tmp) / "ex", naive=True)
        rnd = run("random_2km", MineConfig(seed=1, length_m=2000.0), None, None, Path(tmp) / "rnd",
                  naive=True)
    out = {
        "target_ex_generate_and_compile_s": 30.0,
        "niosh_ex": ex,
        "random_2km": rnd,
        "ex_generate_and_compile_cpu_s": ex["generate_and_compile_cpu_s"],
        "ex_ours_compile_s": ex["compile_s"],
        "ex_naive_compile_s": ex.get("naive_full_mesh_compile_s"),
        "random_naive_compile_s": rnd.get("naive_full_mesh_compile_s"),
        "ex_probe_in_collision_ours": ex["probe_in_collision"],
        "ex_probe_in_collision_naive": ex.get("naive_probe_in_collision"),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
