"""Configuration of the basestation's operator view."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import pydantic

from minequad.config import BaseConfig
from minequad.resources import resource


class ReportsConfig(BaseConfig):
    """The report manager's policy (:mod:`minequad.basestation.reports`)."""

    policy: Literal["ranked", "every_cluster"] = "ranked"
    merge_m: float = pydantic.Field(4.0, gt=0, description="clusters of one type this near: one artifact")
    submit_confidence: float = pydantic.Field(0.5, ge=0, le=1, description="submitted at once from here")
    floor_confidence: float = pydantic.Field(0.15, ge=0, le=1, description="never submitted below this")
    pace_slack: float = pydantic.Field(
        0.1, ge=0, le=1, description="below submit_confidence: at most budget x (elapsed fraction + this)")
    endgame_fraction: float = pydantic.Field(
        0.15, ge=0, le=1, description="the last part of the run (9 of 60 min): spend what is left")
    radius_m: float = pydantic.Field(5.0, gt=0, description="the scoring radius (DARPA: 5 m)")
    min_detections: int = pydantic.Field(2, ge=1, description="a single detection is never a candidate")
    calibration: Path | None = pydantic.Field(
        resource("assets", "models") / "report_confidence.json",
        description="its Bluetooth model makes a candidate phone of each phone heard (None: camera only)")


class CommandPostConfig(BaseConfig):
    """Where the basestation reports: ``url`` None runs DARPA's command post surrogate on loopback
    (simulation: scored against the mine's ground truth); a URL reports to that command post."""

    url: str | None = pydantic.Field(None, description="a command post's base URL (None: the surrogate)")
    token_file: Path | None = pydantic.Field(None, description="its bearer token, for url")
    budget: int | None = pydantic.Field(
        None, ge=1, description="the surrogate's reports (None: 2 per artifact)")


class BasestationConfig(BaseConfig):
    refresh_s: float = pydantic.Field(5.0, gt=0, description="operator view rebuilt this often")
    score_radius_m: float = pydantic.Field(5.0, gt=0, description="SubT: a same-type artifact this near")
    cloud_voxel_m: float = pydantic.Field(0.25, gt=0, description="global cloud thinned to this voxel")
    reports: ReportsConfig = ReportsConfig()
    command_post: CommandPostConfig = CommandPostConfig()
