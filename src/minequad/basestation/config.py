"""Configuration of the basestation's operator view."""

from __future__ import annotations

import pydantic

from minequad.config import BaseConfig


class BasestationConfig(BaseConfig):
    refresh_s: float = pydantic.Field(5.0, gt=0, description="operator view rebuilt this often")
    score_radius_m: float = pydantic.Field(5.0, gt=0, description="SubT: a same-type artifact this near")
    cloud_voxel_m: float = pydantic.Field(0.25, gt=0, description="global cloud thinned to this voxel")
