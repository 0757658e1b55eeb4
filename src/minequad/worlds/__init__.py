"""Mine worlds: random or NIOSH-laid-out tunnel networks with rock mesh, MuJoCo world and artifacts."""

from minequad.worlds.mine import MATERIALS, Mine, MineConfig, generate, load_mine, write_mine
from minequad.worlds.topology import ARTIFACT_TYPES, FLOOR_TYPES

__all__ = ["ARTIFACT_TYPES", "FLOOR_TYPES", "MATERIALS", "Mine", "MineConfig", "generate", "load_mine",
           "write_mine"]
