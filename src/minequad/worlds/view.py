"""``minequad mine view``: the mine in Rerun (mesh by material, topology, floors, artifacts)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from minequad.viz import open_recording
from minequad.worlds.mine import load_mine

COLOURS = {
    "rock": (110, 100, 90), "concrete": (170, 170, 165), "gravel": (140, 130, 115), "rail": (95, 80, 70),
    "ruts": (130, 105, 80), "mud": (85, 60, 35), "rubble": (150, 120, 100), "track": (60, 45, 30),
    "fire_extinguisher": (220, 20, 20), "backpack": (240, 110, 20), "drill": (240, 200, 20),
    "cell_phone": (40, 60, 200), "survivor": (200, 255, 30),
}


def log_mine(path: Path | str, rrd: Path | None = None) -> Path | None:
    mine = load_mine(path)
    rec = open_recording("minequad_mine", rrd, spawn=rrd is None)
    mats = mine.materials
    pal = np.array([COLOURS.get(m, (200, 200, 200)) for m in mats], np.uint8)
    # one vertex per face corner so each face keeps its material colour
    F = mine.faces
    V = mine.vertices[F].reshape(-1, 3)
    col = np.repeat(pal[mine.face_material], 3, axis=0)
    rr.log("mine/mesh", rr.Mesh3D(vertex_positions=V, triangle_indices=np.arange(len(V)).reshape(-1, 3),
                                  vertex_colors=col), static=True, recording=rec)
    meta = mine.meta
    strips = [np.array(e["polyline"]) + [0, 0, 0.05] for e in meta["edges"]]
    rr.log("mine/topology/drifts", rr.LineStrips3D(
        strips, colors=[COLOURS[e["floor"]] for e in meta["edges"]], radii=0.15,
        labels=[f"{e['from']}-{e['to']} {e['floor']} {e['length_m']:.0f} m" for e in meta["edges"]]),
        static=True, recording=rec)
    rr.log("mine/topology/nodes", rr.Points3D(
        [n["position"] for n in meta["nodes"]], radii=0.5, labels=[str(n["id"]) for n in meta["nodes"]]),
        static=True, recording=rec)
    arts = meta["artifacts"]
    if arts:
        rr.log("mine/artifacts", rr.Points3D(
            [a["position"] for a in arts], radii=0.4, colors=[COLOURS[a["type"]] for a in arts],
            labels=[f"{a['id']} {a['type']} ({a['placement']})" for a in arts]), static=True, recording=rec)
    st = meta["start"]
    y = st["yaw"]
    rr.log("mine/start", rr.Arrows3D(origins=[st["position"]], vectors=[[3 * np.cos(y), 3 * np.sin(y), 0]]),
           static=True, recording=rec)
    if rrd is not None:
        rec.flush()
        return Path(rrd)
    return None
