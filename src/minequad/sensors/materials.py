"""What each surface looks like to the sensors: LiDAR/ToF reflectivity and temperature.

Keys are the mine's material names (``mine.json`` ``materials``), artifact
types and ``robot``; a name not in the table falls back to ``default`` (dry
rock). Values: near-infrared reflectivity in [0, 1] (865 nm Ouster, 940 nm
pico flexx) and surface temperature in degrees Celsius (FLIR Boson).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pydantic

from minequad.config import BaseConfig


class Material(BaseConfig):
    reflectivity: float = pydantic.Field(0.2, ge=0, le=1)
    temperature_c: float = 12.0


def default_materials() -> dict[str, Material]:
    return {
        "default": Material(reflectivity=0.2, temperature_c=12.0),
        "rock": Material(reflectivity=0.2, temperature_c=12.0),
        "floor": Material(reflectivity=0.15, temperature_c=12.0),
        "gravel": Material(reflectivity=0.18, temperature_c=12.0),
        "ruts": Material(reflectivity=0.12, temperature_c=11.8),
        "rubble": Material(reflectivity=0.2, temperature_c=12.0),
        "mud": Material(reflectivity=0.08, temperature_c=11.5),
        "coal": Material(reflectivity=0.05, temperature_c=12.0),
        "concrete": Material(reflectivity=0.35, temperature_c=12.5),
        "shotcrete": Material(reflectivity=0.35, temperature_c=12.5),
        "wood": Material(reflectivity=0.4, temperature_c=12.0),
        "metal": Material(reflectivity=0.5, temperature_c=11.0),
        "rail": Material(reflectivity=0.15, temperature_c=12.0),  # a rail-track floor: ballast and ties
        "track": Material(reflectivity=0.5, temperature_c=11.0),  # the steel rails themselves
        "fire_extinguisher": Material(reflectivity=0.45, temperature_c=12.0),
        "backpack": Material(reflectivity=0.3, temperature_c=12.5),
        "drill": Material(reflectivity=0.35, temperature_c=13.0),
        "cell_phone": Material(reflectivity=0.1, temperature_c=24.0),  # a phone in use runs warm
        "survivor": Material(reflectivity=0.5, temperature_c=35.0),  # skin and warm clothing
        "robot": Material(reflectivity=0.3, temperature_c=30.0),
        "robot_motor": Material(reflectivity=0.3, temperature_c=45.0),
    }


MOTOR_WORDS = ("motor", "hip", "knee", "abad", "abduction", "actuator")


def lookup(table: dict[str, Material], name: str) -> Material:
    """Exact name, else the longest table key contained in ``name`` (``rock_wall`` -> ``rock``)."""
    key = name.strip().lower()
    if key in table:
        return table[key]
    contained = [k for k in table if k != "default" and k in key]
    if contained:
        return table[max(contained, key=len)]
    return table["default"]


def reflectivity_table(table: dict[str, Material], names: list[str]) -> np.ndarray:
    """Reflectivity per RayCaster material index."""
    return np.array([lookup(table, n).reflectivity for n in names], float)


def geom_temperatures(model: mujoco.MjModel, table: dict[str, Material], geom_artifact: np.ndarray,
                      artifact_types: list[str], robot_names: list[str]) -> np.ndarray:
    """(ngeom,) surface temperature per geom: artifacts by type, robots (warmer motors), mine surfaces
    by their MuJoCo material or geom name."""
    temps = np.zeros(model.ngeom)
    for g in range(model.ngeom):
        geom = model.geom(g)
        body = model.body(model.geom_bodyid[g]).name
        a = geom_artifact[g]
        if 0 <= a < len(artifact_types):
            temps[g] = lookup(table, artifact_types[a]).temperature_c
        elif any(body.startswith(r + "/") for r in robot_names):
            words = (geom.name + " " + body).lower()
            hot = any(w in words for w in MOTOR_WORDS)
            temps[g] = table["robot_motor" if hot else "robot"].temperature_c
        else:
            mat = model.material(model.geom_matid[g]).name if model.geom_matid[g] >= 0 else ""
            temps[g] = lookup(table, mat or geom.name or "default").temperature_c
    return temps
