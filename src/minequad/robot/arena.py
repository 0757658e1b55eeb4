"""Static scenes the robots walk in: test terrains and mines.

An :class:`Arena` is an MJCF model without robots (a dm_control ``mjcf`` root)
plus the height-field samples to fill after compiling and the start poses of
the robots. Test terrains are built here from a seed; mines come from
``minequad.worlds`` (``DIR/world.xml`` and ``mine.json``'s ``start``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from dm_control import mjcf

from minequad.errors import UserError
from minequad.resources import resource

ARENA_XML = resource("sim", "terrains", "arena.xml")
TERRAINS = ("flat", "slope", "gravel", "rails", "ruts", "mud")
ROUGH_TERRAINS = ("slope", "gravel", "rails", "ruts", "mud")

# Test strips: robots start near x = 0 facing +x; 60 m of terrain ahead, 5 m behind.
STRIP_X = (-5.0, 65.0)
STRIP_HALF_Y = 5.0


@dataclass
class Arena:
    """A static scene: MJCF root, height-field samples to load, robot start poses."""

    name: str
    mjcf_root: mjcf.RootElement
    start_xy_yaw: tuple[float, float, float]
    heightfields: dict[str, np.ndarray] = field(default_factory=dict)  # hfield name -> (nrow, ncol) in [0, 1]
    spacing: float = 1.5  # m between robots in the staging line
    lateral: bool = True  # robots side by side (test strips) or one behind the other (tunnels)
    meta: dict = field(default_factory=dict)

    def start_poses(self, n: int) -> list[tuple[float, float, float]]:
        """(x, y, yaw) for ``n`` robots: the start pose, then alternating left/right or behind."""
        x0, y0, yaw = self.start_xy_yaw
        out = []
        for i in range(n):
            if self.lateral:
                k = (i + 1) // 2 * (1 if i % 2 else -1)
                dx, dy = 0.0, k * self.spacing
            else:
                dx, dy = -i * self.spacing, 0.0
            c, s = np.cos(yaw), np.sin(yaw)
            out.append((x0 + c * dx - s * dy, y0 + s * dx + c * dy, yaw))
        return out


def _base() -> mjcf.RootElement:
    return mjcf.from_path(str(ARENA_XML))


def _add_hfield(root: mjcf.RootElement, name: str, heights: np.ndarray, cell: float,
                x_range: tuple[float, float], half_y: float, material: str = "ground_mat",
                **geom: object) -> np.ndarray:
    """Height field over the strip from metric ``heights`` (nrow=y, ncol=x); returns normalised samples."""
    lo, hi = float(heights.min()), float(heights.max())
    span = max(hi - lo, 1e-3)
    nrow, ncol = heights.shape
    hx = (x_range[1] - x_range[0]) / 2
    root.asset.add("hfield", name=name, nrow=nrow, ncol=ncol, size=[hx, half_y, span, 0.5])
    root.worldbody.add("geom", name=name, type="hfield", hfield=name, dclass="terrain", material=material,
                       pos=[(x_range[0] + x_range[1]) / 2, 0.0, lo], **geom)
    del cell
    return ((heights - lo) / span).astype(np.float32)


def _grid(cell: float) -> tuple[np.ndarray, np.ndarray]:
    xs = np.arange(STRIP_X[0], STRIP_X[1] + 1e-9, cell)
    ys = np.arange(-STRIP_HALF_Y, STRIP_HALF_Y + 1e-9, cell)
    return np.meshgrid(xs, ys)  # (nrow = y, ncol = x)


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], passes: int) -> np.ndarray:
    z = rng.standard_normal(shape)
    for _ in range(passes):  # box blur: correlated bumps instead of white noise
        z = (z + np.roll(z, 1, 0) + np.roll(z, -1, 0) + np.roll(z, 1, 1) + np.roll(z, -1, 1)) / 5
    return z / max(np.abs(z).max(), 1e-9)


def make_terrain(kind: str, seed: int = 0) -> Arena:
    """One of :data:`TERRAINS` as an arena; the rough ones depend on ``seed``."""
    if kind not in TERRAINS:
        raise UserError(f"--terrain: unknown terrain {kind!r}; choose one of {', '.join(TERRAINS)}")
    rng = np.random.default_rng(seed)
    root = _base()
    root.model = f"terrain_{kind}"
    hfields: dict[str, np.ndarray] = {}
    flat_plane = dict(type="plane", size=[80, 40, 0.1], dclass="terrain")
    if kind == "flat":
        root.worldbody.add("geom", name="ground", **flat_plane)
    elif kind == "slope":
        # flat for 2 m, then a 10 degree ramp up
        X, _ = _grid(0.1)
        h = np.maximum(X - 2.0, 0.0) * np.tan(np.radians(10.0))
        hfields["ground"] = _add_hfield(root, "ground", h, 0.1, STRIP_X, STRIP_HALF_Y)
    elif kind == "gravel":
        # loose stones: +-3 cm bumps on a 4 cm grid, 1 m of smooth ground at the start
        X, _ = _grid(0.04)
        h = 0.03 * (2 * rng.random(X.shape) - 1)
        h *= np.clip((X - 0.5) / 0.5, 0.0, 1.0)
        hfields["ground"] = _add_hfield(root, "ground", h, 0.04, STRIP_X, STRIP_HALF_Y)
    elif kind == "rails":
        # track bed with sleepers: 8 cm tall, 20 cm wide, 2.4 m long, ~0.6 m apart
        root.worldbody.add("geom", name="ground", **flat_plane)
        x = 1.0
        i = 0
        while x < STRIP_X[1] - 1:
            root.worldbody.add("geom", name=f"tie_{i}", type="box", size=[0.1, 1.2, 0.04], pos=[x, 0.0, 0.04],
                               dclass="terrain", material="tie_mat")
            x += 0.6 + rng.uniform(-0.08, 0.08)
            i += 1
    elif kind == "ruts":
        # haulage ruts: two 8 cm grooves under the feet, depth varying along the drift, plus bumps
        X, Y = _grid(0.05)
        depth = 0.08 * (1 + 0.3 * _smooth_noise(rng, X.shape, 6))
        profile = np.exp(-0.5 * ((np.abs(Y) - 0.3) / 0.12) ** 2)
        h = -depth * profile + 0.015 * _smooth_noise(rng, X.shape, 3)
        h *= np.clip((X - 0.5) / 1.0, 0.0, 1.0)
        hfields["ground"] = _add_hfield(root, "ground", h, 0.05, STRIP_X, STRIP_HALF_Y)
    elif kind == "mud":
        # wet clay: gentle +-1.5 cm undulation, friction 0.4, soft contact
        X, _ = _grid(0.05)
        h = 0.015 * _smooth_noise(rng, X.shape, 4) * np.clip((X - 0.5) / 1.0, 0.0, 1.0)
        hfields["ground"] = _add_hfield(root, "ground", h, 0.05, STRIP_X, STRIP_HALF_Y, material="mud_mat",
                                        friction=[0.4, 0.005, 0.0001], solref=[0.015, 1.0],
                                        solimp=[0.9, 0.95, 0.002, 0.5, 2])
    return Arena(name=kind, mjcf_root=root, start_xy_yaw=(0.0, 0.0, 0.0), heightfields=hfields,
                 meta={"terrain": kind, "seed": seed})


def load_mine_arena(mine_dir: Path) -> Arena:
    """A mine written by ``minequad mine generate``: its world.xml, robots at mine.json's start."""
    mine_dir = Path(mine_dir)
    try:
        from minequad.worlds import load_mine
    except ImportError as e:  # the mines package is a sibling subsystem
        raise UserError(f"--mine {mine_dir}: minequad.worlds is not available ({e})") from None
    return mine_arena(load_mine(mine_dir))


def mine_arena(mine) -> Arena:
    """The arena of a loaded :class:`minequad.worlds.Mine` (its world.xml, robots at its start)."""
    mine_dir = Path(mine.path)
    start = mine.meta.get("start")
    if not isinstance(start, dict) or "position" not in start:
        raise UserError(f"{mine_dir / 'mine.json'}: start: missing start pose")
    root = mjcf.from_path(str(mine.world_xml))
    root.option.timestep = 0.002
    root.option.integrator = "implicitfast"
    root.option.cone = "pyramidal"
    pos = np.asarray(start["position"], dtype=float)
    return Arena(name=mine_dir.name, mjcf_root=root,
                 start_xy_yaw=(float(pos[0]), float(pos[1]), float(start.get("yaw", 0.0))),
                 spacing=1.4, lateral=False, meta={"mine": str(mine_dir), "start_z": float(pos[2])})
