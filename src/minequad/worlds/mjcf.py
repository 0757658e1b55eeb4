"""The MuJoCo world of a mine: textured visual mesh, faithful collision pieces, artifact bodies.

MuJoCo collides a mesh as its convex hull, which would fill a tunnel; so the
full mesh is visual only (group 0, no contacts) and collision comes from
height-field floors (one per straight-ish chunk, sampled from the floor
function the mesh uses), box walls and roofs, and cylinder junction floors
(group 3). Artifacts are static bodies ``artifact_<i>`` of primitives (group 1).
"""

from __future__ import annotations

import functools
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from minequad.worlds.artifacts import MODELS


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


# Rock textures: seamless, multi-scale (about 1/f: texture at every range, as real rock has), with
# fine grain down to the texel so SGBM matches surfaces, not only edges. TEXEL_M is chosen so a
# texel is about a ZED pixel (672x376, f ~ 370 px) at 2 m; the 5 m period keeps repeats beyond
# the stereo disparity search at any range it covers.
TEXTURE_PX = 1024
TEXEL_M = 0.005
TEXTURES = {  # name: (base rgb, contrast, spectral slope, anisotropy, stones per period, grain)
    "rock": ((0.36, 0.33, 0.30), 0.5, 1.1, 1.0, 0, 0.4),
    "concrete": ((0.55, 0.55, 0.53), 0.4, 0.9, 1.0, 0, 0.6),
    "gravel": ((0.48, 0.47, 0.45), 0.45, 1.0, 1.0, 2600, 0.4),
    "rail": ((0.27, 0.26, 0.25), 0.5, 1.0, 4.0, 0, 0.5),
    "ruts": ((0.38, 0.32, 0.26), 0.5, 1.0, 2.5, 0, 0.5),
    "mud": ((0.29, 0.21, 0.13), 0.5, 1.0, 1.0, 0, 0.5),
    "rubble": ((0.41, 0.38, 0.35), 0.45, 1.0, 1.0, 700, 0.4),
    "track": ((0.36, 0.28, 0.20), 0.5, 1.0, 2.0, 0, 0.5),
}


def _spectral_noise(rng: np.random.Generator, size: int, slope: float, aniso: float) -> np.ndarray:
    """Periodic (seamless) noise with amplitude ~ 1/f^slope, unit std; ``aniso`` > 1 stretches it along u."""
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.hypot(fx * aniso, fy)
    f[0, 0] = np.inf
    amp = np.maximum(f, 1.0 / size) ** -slope
    amp[0, 0] = 0.0
    spec = np.fft.rfft2(rng.standard_normal((size, size))) * amp
    n = np.fft.irfft2(spec, s=(size, size))
    return n / n.std()


def _stones(rng: np.random.Generator, size: int, count: int) -> np.ndarray:
    """Periodic Voronoi pebbles: per-stone brightness in [-1, 1], dark gaps between stones."""
    from scipy.spatial import cKDTree

    seeds = rng.uniform(0, size, (count, 2))
    shade = rng.uniform(-1, 1, count)
    yy, xx = np.mgrid[0:size, 0:size]
    q = np.column_stack([xx.ravel(), yy.ravel()]).astype(float)
    d, i = cKDTree(seeds, boxsize=size).query(q, k=2)
    gap = np.clip((d[:, 1] - d[:, 0]) / 3.0, 0, 1)  # ~3 px dark joints between stones
    return (0.7 * shade[i[:, 0]] * gap - 1.2 * (1 - gap)).reshape(size, size)


@functools.cache
def texture_image(name: str, size: int = TEXTURE_PX) -> np.ndarray:
    """A seamless procedural texture (BGR uint8) of the material ``name``; the same bytes every run."""
    base, contrast, slope, aniso, stones, grain = TEXTURES[name]
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    n = _spectral_noise(rng, size, slope, aniso)  # blotches down to grain
    n = n + grain * rng.standard_normal((size, size)) / 0.7  # texel-scale grain (sand, crystals)
    if stones:
        n = 0.5 * n + 1.2 * _stones(rng, size, stones)
    n = np.tanh(n * contrast * 1.6)  # high contrast, saturating softly
    tint = 1 + 0.03 * _spectral_noise(rng, size, 2.0, 1.0)[..., None] * np.array([1.0, 0.2, -0.8])
    img = np.clip(np.array(base)[None, None, :] * tint * (1 + n[..., None]), 0, 1)
    img = (img[..., ::-1] * 255 + 0.5).astype(np.uint8)
    img.setflags(write=False)
    return img


def write_msh(path: Path, V: np.ndarray, F: np.ndarray, UV: np.ndarray, N: np.ndarray) -> None:
    """MuJoCo's binary mesh format: counts, vertices, normals, texcoords, faces."""
    with open(path, "wb") as f:
        f.write(struct.pack("<4i", len(V), len(N), len(UV), len(F)))
        f.write(V.astype("<f4").tobytes())
        f.write(N.astype("<f4").tobytes())
        f.write(UV.astype("<f4").tobytes())
        f.write(F.astype("<i4").tobytes())


def write_hfield(path: Path, data: np.ndarray) -> None:
    with open(path, "wb") as f:
        f.write(struct.pack("<2i", *data.shape))
        f.write(data.astype("<f4").tobytes())


def world_xml(out: Path, materials: list[str],
              visual: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
              hfields: list[HField], boxes: list[Box], discs: list[Disc], artifacts: list[dict],
              friction: dict[str, float], full_mesh_collision: bool = False) -> str:
    """Write assets under ``out/assets`` and return the MJCF text."""
    assets = out / "assets"
    assets.mkdir(parents=True, exist_ok=True)
    asset, body = [], []
    for name, (V, F, UV, N) in visual.items():
        tex = name if name in TEXTURES else "rock"
        cv2.imwrite(str(assets / f"tex_{tex}.png"), texture_image(tex))
        write_msh(assets / f"mine_{name}.msh", V, F, UV, N)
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


def textured_mesh(V: np.ndarray, F: np.ndarray, texel_m: float = TEXEL_M,
                  texture_px: int = TEXTURE_PX) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planar texture projection per face along its dominant normal axis (floor: xy, walls: x or y
    with z). A vertex shared by faces projected along different axes is split, so no triangle
    smears the texture across two projections; split vertices keep the smooth normal of the
    original vertex, so the seams do not show in the shading.
    Returns (V', F', UV in texture periods, normals)."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    vn = np.zeros(V.shape, np.float64)
    for k in range(3):
        np.add.at(vn, F[:, k], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    ax = np.abs(fn)
    axis = np.where((ax[:, 2] >= ax[:, 0]) & (ax[:, 2] >= ax[:, 1]), 0, np.where(ax[:, 0] >= ax[:, 1], 1, 2))
    key = (F.astype(np.int64) * 3 + axis[:, None]).ravel()
    uniq, inv = np.unique(key, return_inverse=True)
    vid, vax = uniq // 3, uniq % 3
    V2 = V[vid]
    cols = np.array([[0, 1], [1, 2], [0, 2]])[vax]
    uv = np.take_along_axis(V2.astype(np.float64), cols, axis=1)
    return V2, inv.reshape(-1, 3).astype(F.dtype), uv / (texel_m * texture_px), vn[vid]
