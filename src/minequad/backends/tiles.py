"""Render tiles: the mine's render meshes split into square tiles, so cameras draw only what is near.

A mine's rock surface is a few huge mesh geoms (one per material); MuJoCo
draws every triangle of them for every image, ~0.25 s per 672x376 frame on
CPU Mesa for the NIOSH EX course. Split into tiles, the camera rig hides the
tiles beyond the headlight's reach (:class:`minequad.sensors.camera.CameraRig`
``render_range_m``) and renders an order of magnitude faster. Rays do not use
these meshes (Embree casts against ``mesh.npz``), nor do feet (collision geoms).
"""

from __future__ import annotations

import numpy as np
from dm_control import mjcf

MSH_HEADER = 16  # int32 nvertex, nnormal, ntexcoord, nface


def read_msh(contents: bytes) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray]:
    """MuJoCo binary .msh: vertices (V,3), normals (V,3) or None, texcoords (V,2) or None, faces (F,3)."""
    nv, nn, nt, nf = (int(x) for x in np.frombuffer(contents[:MSH_HEADER], np.int32))
    f32 = np.frombuffer(contents[MSH_HEADER:MSH_HEADER + 4 * (3 * nv + 3 * nn + 2 * nt)], np.float32)
    v = f32[:3 * nv].reshape(nv, 3)
    n = f32[3 * nv:3 * nv + 3 * nn].reshape(nn, 3) if nn else None
    t = f32[3 * nv + 3 * nn:].reshape(nt, 2) if nt else None
    faces = np.frombuffer(contents[MSH_HEADER + 4 * (3 * nv + 3 * nn + 2 * nt):], np.int32).reshape(nf, 3)
    return v, n, t, faces


def write_msh(v: np.ndarray, n: np.ndarray | None, t: np.ndarray | None, faces: np.ndarray) -> bytes:
    head = np.array([len(v), 0 if n is None else len(n), 0 if t is None else len(t), len(faces)], np.int32)
    parts = [head.tobytes(), np.asarray(v, np.float32).tobytes()]
    if n is not None:
        parts.append(np.asarray(n, np.float32).tobytes())
    if t is not None:
        parts.append(np.asarray(t, np.float32).tobytes())
    parts.append(np.asarray(faces, np.int32).tobytes())
    return b"".join(parts)


def tile_render_meshes(root: mjcf.RootElement, tile_m: float, group: int = 0) -> int:
    """Replace every static mesh geom of ``group`` by one geom per ``tile_m`` x ``tile_m`` tile
    (faces assigned by centroid). Returns the number of tile geoms made."""
    made = 0
    for geom in list(root.worldbody.find_all("geom", immediate_children_only=True)):
        if geom.group != group or geom.type != "mesh" or geom.mesh is None or geom.pos is not None \
                or geom.quat is not None:
            continue
        mesh = geom.mesh
        if mesh.scale is not None or mesh.file is None or mesh.file.extension != ".msh":
            continue
        v, n, t, faces = read_msh(mesh.file.contents)
        if len(faces) == 0:
            continue
        centroid = v[faces].mean(axis=1)
        key = np.floor(centroid[:, :2] / tile_m).astype(np.int64)
        _, tile, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        tile = tile.ravel()
        # MuJoCo wants >= 4 vertices per mesh: slivers of a few faces go together into one last tile.
        small = count[tile] < 8
        if small.any():
            tile = np.where(small, -1, tile)
            if np.unique(faces[small]).size < 4:  # still too few: give them to the biggest tile
                tile[small] = int(np.argmax(count))
            _, tile = np.unique(tile, return_inverse=True)
            tile = tile.ravel()
        attrs = {a: getattr(geom, a) for a in ("material", "contype", "conaffinity", "rgba", "dclass")
                 if getattr(geom, a, None) is not None}
        for k in range(int(tile.max()) + 1):
            f = faces[tile == k]
            used, inv = np.unique(f.ravel(), return_inverse=True)
            sub = write_msh(v[used], None if n is None else n[used], None if t is None else t[used],
                            inv.reshape(-1, 3))
            name = f"{mesh.name}_tile{k}"
            root.asset.add("mesh", name=name, file=mjcf.Asset(sub, ".msh"), inertia=mesh.inertia)
            root.worldbody.add("geom", name=name, type="mesh", mesh=name, group=group, **attrs)
            made += 1
        geom.remove()
        mesh.remove()
    return made
