"""The MuJoCo world of a mine: textured visual mesh, faithful collision pieces, artifact bodies.

MuJoCo collides a mesh as its convex hull, which would fill a tunnel; so the
full mesh is visual only (group 0, no contacts) and collision comes from
height-field floors (one per straight-ish chunk, sampled from the floor
function the mesh uses), box walls and roofs, and cylinder junction floors
(group 3). Artifacts are static bodies ``artifact_<i>`` of primitives (group 1).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from minequad.worlds.artifacts import MODELS
from minequad.worlds.noise import value_noise


@dataclass
class HField:
    name: str
    pos: np.ndarray
    yaw: float
    half: tuple[float, float]
    data: np.ndarray  # (nrow, ncol) heights above pos z; rows along y, columns along x
    friction: float


@dataclass
class Box:
    pos: np.ndarray
    yaw: float
    half: np.ndarray
    kind: str  # wall | roof


@dataclass
class Disc:
    pos: np.ndarray  # top centre
    radius: float


def _f(x) -> str:
    return " ".join(f"{v:.4f}".rstrip("0").rstrip(".") if v != 0 else "0" for v in np.ravel(x))


TEXTURES = {  # name: (base rgb, contrast, feature size in px)
    "rock": ((0.36, 0.33, 0.30), 0.55, 24),
    "concrete": ((0.55, 0.55, 0.53), 0.25, 6),
    "gravel": ((0.42, 0.40, 0.37), 0.8, 3),
    "rail": ((0.30, 0.27, 0.24), 0.6, 4),
    "ruts": ((0.38, 0.32, 0.26), 0.5, 10),
    "mud": ((0.25, 0.19, 0.13), 0.35, 16),
    "rubble": ((0.40, 0.37, 0.34), 0.8, 8),
    "track": ((0.28, 0.2, 0.14), 0.4, 5),
}


def texture_image(name: str, size: int = 256) -> np.ndarray:
    """A seamless-enough procedural texture (BGR uint8) so stereo has something to match."""
    base, contrast, feat = TEXTURES[name]
    yy, xx = np.mgrid[0:size, 0:size]
    p = np.column_stack([xx.ravel(), yy.ravel(), np.zeros(size * size)]).astype(float)
    key = sum(map(ord, name))
    n = (0.55 * value_noise(p, feat * 4, key) + 0.3 * value_noise(p, feat, key + 1)
         + 0.15 * value_noise(p, max(1.5, feat / 3), key + 2)).reshape(size, size)
    img = np.clip(np.array(base)[None, None, :] * (1 + contrast * n[..., None]), 0, 1)
    return (img[..., ::-1] * 255).astype(np.uint8)


def write_msh(path: Path, V: np.ndarray, F: np.ndarray, UV: np.ndarray) -> None:
    """MuJoCo's binary mesh format: counts, vertices, (no normals), texcoords, faces."""
    with open(path, "wb") as f:
        f.write(struct.pack("<4i", len(V), 0, len(UV), len(F)))
        f.write(V.astype("<f4").tobytes())
        f.write(UV.astype("<f4").tobytes())
        f.write(F.astype("<i4").tobytes())


def write_hfield(path: Path, data: np.ndarray) -> None:
    with open(path, "wb") as f:
        f.write(struct.pack("<2i", *data.shape))
        f.write(data.astype("<f4").tobytes())


def world_xml(out: Path, materials: list[str], visual: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
              hfields: list[HField], boxes: list[Box], discs: list[Disc], artifacts: list[dict],
              friction: dict[str, float], full_mesh_collision: bool = False) -> str:
    """Write assets under ``out/assets`` and return the MJCF text."""
    assets = out / "assets"
    assets.mkdir(parents=True, exist_ok=True)
    asset, body = [], []
    for name, (V, F, UV) in visual.items():
        tex = name if name in TEXTURES else "rock"
        cv2.imwrite(str(assets / f"tex_{tex}.png"), texture_image(tex))
        write_msh(assets / f"mine_{name}.msh", V, F, UV)
    for tex in sorted({n if n in TEXTURES else "rock" for n in visual}):
        asset.append(f'<texture name="tex_{tex}" type="2d" file="tex_{tex}.png"/>')
        asset.append(f'<material name="mat_{tex}" texture="tex_{tex}" specular="0.05" shininess="0.1" '
                     f'reflectance="0"/>')
    for name in visual:
        asset.append(f'<mesh name="mine_{name}" file="mine_{name}.msh" inertia="shell"/>')
        tex = name if name in TEXTURES else "rock"
        col = 'contype="1" conaffinity="1" group="3"' if full_mesh_collision else \
            'contype="0" conaffinity="0" group="0"'
        body.append(f'<geom name="mine_{name}" type="mesh" mesh="mine_{name}" material="mat_{tex}" {col}/>')
    if not full_mesh_collision:
        for h in hfields:
            write_hfield(assets / f"{h.name}.bin", h.data)
            rz = max(float(h.data.max()), 0.005)
            asset.append(f'<hfield name="{h.name}" file="{h.name}.bin" size="{_f(h.half)} {rz:.4f} 0.3"/>')
            body.append(f'<geom name="{h.name}" class="mine_collision" type="hfield" hfield="{h.name}" '
                        f'pos="{_f(h.pos)}" euler="0 0 {h.yaw:.5f}" '
                        f'friction="{h.friction:.3f} 0.005 0.0001"/>')
        for k, b in enumerate(boxes):
            body.append(f'<geom name="{b.kind}_{k}" class="mine_collision" type="box" pos="{_f(b.pos)}" '
                        f'euler="0 0 {b.yaw:.5f}" size="{_f(b.half)}"/>')
        for k, d in enumerate(discs):
            body.append(f'<geom name="junction_floor_{k}" class="mine_collision" type="cylinder" '
                        f'pos="{_f(d.pos - [0, 0, 0.25])}" size="{d.radius:.3f} 0.25" '
                        f'friction="{friction["concrete"]:.3f} 0.005 0.0001"/>')
    for i, a in enumerate(artifacts):
        geoms = []
        for j, p in enumerate(MODELS[a["model"]]):
            geoms.append(f'<geom name="artifact_{i}_{j}" class="artifact" type="{p.kind}" '
                         f'size="{_f(p.size)}" pos="{_f(p.pos)}" euler="{_f(p.euler)}" rgba="{_f(p.rgba)}"/>')
        body.append(f'<body name="artifact_{i}" pos="{_f(a["base"])}" euler="0 0 {a["yaw"]:.5f}">'
                    + "".join(geoms) + "</body>")
    lines = [
        '<mujoco model="mine">',
        '  <compiler angle="radian" meshdir="assets" texturedir="assets"/>',
        '  <statistic extent="100" center="0 0 0"/>',
        '  <visual>',
        '    <headlight active="0" ambient="0 0 0" diffuse="0 0 0" specular="0 0 0"/>',
        '    <map znear="0.0003" zfar="4"/>',
        '    <quality shadowsize="2048"/>',
        '  </visual>',
        '  <default>',
        '    <default class="mine_collision"><geom group="3" condim="3" rgba="0.5 0.5 0.5 0.4"/></default>',
        '    <default class="artifact"><geom group="1" condim="3"/></default>',
        '  </default>',
        '  <asset>',
        *("    " + a for a in asset),
        '  </asset>',
        '  <worldbody>',
        *("    " + b for b in body),
        '  </worldbody>',
        '</mujoco>',
    ]
    return "\n".join(lines) + "\n"


def texcoords(V: np.ndarray, F: np.ndarray, scale_m: float = 2.0) -> np.ndarray:
    """Planar projection per vertex along its dominant normal axis (floor: xy, walls: along-wall, z)."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    vn = np.zeros_like(V)
    for k in range(3):
        np.add.at(vn, F[:, k], fn)
    ax = np.abs(vn)
    uv = np.where((ax[:, 2] >= ax[:, 0]) & (ax[:, 2] >= ax[:, 1]), 0, np.where(ax[:, 0] >= ax[:, 1], 1, 2))
    out = np.empty((len(V), 2))
    out[uv == 0] = V[uv == 0][:, [0, 1]]
    out[uv == 1] = V[uv == 1][:, [1, 2]]
    out[uv == 2] = V[uv == 2][:, [0, 2]]
    return out / scale_m
