"""Ground-truth segmentation: artifact class and instance per camera pixel (simulation only).

MuJoCo's segmentation render gives the geom seen at each pixel; artifact
geoms belong to bodies named ``artifact_<i>`` (index into ``mine.json``
artifacts), whose type gives the class id of :data:`ARTIFACT_CLASSES`.
"""

from __future__ import annotations

import re
from typing import Any, Literal

import mujoco
import numpy as np
import pydantic

from minequad.config import BaseConfig
from minequad.messages import ARTIFACT_CLASSES, SegmentationImage


class SegmentationConfig(BaseConfig):
    enabled: bool = True
    rate_hz: float = pydantic.Field(5.0, gt=0, le=100)
    camera: Literal["zed_left", "boson"] = "zed_left"  # rendered at that camera's resolution


_ARTIFACT_BODY = re.compile(r"(?:^|/)artifact_(\d+)$")


def class_id(artifact_type: str) -> int:
    """Class id of an artifact type name (0 = background for unknown types)."""
    t = artifact_type.strip().lower().replace(" ", "_").replace("-", "_")
    return ARTIFACT_CLASSES.index(t) if t in ARTIFACT_CLASSES else 0


def geom_artifacts(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) artifact index of each geom (through its body or an ancestor), -1 for others."""
    body_art = np.full(model.nbody, -1, np.int32)
    for b in range(model.nbody):
        m = _ARTIFACT_BODY.search(model.body(b).name)
        if m:
            body_art[b] = int(m.group(1))
    for b in range(1, model.nbody):  # children of an artifact body belong to it (parents come first)
        if body_art[b] < 0:
            body_art[b] = body_art[model.body_parentid[b]]
    return body_art[model.geom_bodyid]


def geom_labels(model: mujoco.MjModel, artifacts: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """(ngeom,) class id and instance id per geom, from the mine's artifact list."""
    inst = geom_artifacts(model)
    classes = np.array([class_id(a["type"]) for a in artifacts] + [0], np.uint8)
    cls = np.where(inst >= 0, classes[np.where((inst >= 0) & (inst < len(artifacts)), inst, -1)], 0)
    return cls.astype(np.uint8), inst.astype(np.int32)


def segmentation_image(stamp: float, geom_ids: np.ndarray, geom_class: np.ndarray, geom_instance: np.ndarray,
                       frame: str) -> SegmentationImage:
    """Labels from a segmentation render (H, W) of geom ids (-1 = nothing)."""
    seen = geom_ids >= 0
    g = np.where(seen, geom_ids, 0)
    cls = np.where(seen, geom_class[g], 0).astype(np.uint8)
    inst = np.where(seen, geom_instance[g], -1).astype(np.int32)
    return SegmentationImage(stamp=float(stamp), frame=frame, class_id=cls, instance_id=inst)
