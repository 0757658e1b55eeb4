"""ExplorationConfig (``configs/exploration.yaml``): detection, tracking, behaviours, return to base."""

from __future__ import annotations

import pydantic

from minequad.config import BaseConfig


class DetectionConfig(BaseConfig):
    threshold_m: float = pydantic.Field(10.0, gt=0, description="depth panorama threshold: farther is tunnel")
    min_area_px: int = pydantic.Field(150, ge=1, description="smallest component of far returns")
    min_width_deg: float = pydantic.Field(4.0, ge=0, description="narrowest component in azimuth")
    elevation_deg: tuple[float, float] = pydantic.Field(
        (-10.0, 17.0), description="beams used: below the lower bound they see the floor"
    )


class TrackingConfig(BaseConfig):
    """The bearing EKF (:class:`minequad.exploration.ekf.BearingTracker`), in degrees."""

    init_sigma_deg: float = pydantic.Field(20.0, gt=0)
    meas_sigma_deg: float = pydantic.Field(6.0, gt=0)
    process_sigma_deg_per_sqrt_s: float = pydantic.Field(6.0, ge=0)
    gate_sigmas: float = pydantic.Field(3.0, gt=0, description="association gate on the innovation")
    frontier_sigma_deg: float = pydantic.Field(5.0, gt=0, description="'new frontier' below this")
    max_age_s: float = pydantic.Field(1.0, gt=0, description="a track unseen this long is deleted")


class BacktrackConfig(BaseConfig):
    horizon_s: float = pydantic.Field(60.0, gt=0, description="recent pose history kept")
    min_dist_m: float = pydantic.Field(2.0, ge=0, description="poses nearer than this are not projected")
    max_dist_m: float = pydantic.Field(20.0, gt=0)
    gate_deg: float = pydantic.Field(
        25.0, gt=0, description="centroids this near a projected pose are ignored"
    )


class BehaviourConfig(BaseConfig):
    """Which tunnel to follow (:class:`minequad.exploration.behaviour.Explorer`), in degrees."""

    turn_min_deg: float = pydantic.Field(40.0, ge=0, le=180)
    turn_max_deg: float = pydantic.Field(140.0, ge=0, le=180)
    blocked_cycles: int = pydantic.Field(5, ge=1, description="planner 'cost too high' in a row")
    settle_s: float = pydantic.Field(
        1.5, ge=0, description="planner statuses this soon after a new direction do not count"
    )
    untraversable_gate_deg: float = pydantic.Field(30.0, gt=0)
    untraversable_radius_m: float = pydantic.Field(6.0, gt=0)
    junction_merge_m: float = pydantic.Field(8.0, gt=0)
    start_radius_m: float = pydantic.Field(
        6.0, ge=0, description="no junction decisions this near the start: the staging area is open"
    )
    junction_persist_s: float = pydantic.Field(
        0.5, ge=0, description="both tunnels of a junction tracked this long before a turn pops"
    )
    junction_sep_deg: float = pydantic.Field(45.0, ge=0, le=180, description="... and this far apart")
    fork_min_deg: float = pydantic.Field(
        30.0, ge=0, le=180, description="at a fork, the outer branch this far to a side counts as that side"
    )


class ReturnConfig(BaseConfig):
    reach_m: float = pydantic.Field(2.5, gt=0, description="move on to the next vertex this near")
    base_radius_m: float = pydantic.Field(2.0, gt=0, description="back at base this near the start")
    follow_tunnel_deg: float = pydantic.Field(35.0, ge=0, description="follow a tunnel this near the vector")
    breadcrumb_m: float = pydantic.Field(2.0, gt=0, description="spacing of the dead-reckoned trail")
    mapper_timeout_s: float = pydantic.Field(2.0, gt=0, description="no mapper pose this long: failed")


class FrontierConfig(BaseConfig):
    """Global frontier memory, the way to the next frontier and the time-aware return
    (:mod:`minequad.exploration.frontiers`)."""

    persist_s: float = pydantic.Field(1.0, ge=0, description="a track kept this long becomes a frontier")
    lookahead_m: float = pydantic.Field(8.0, gt=0, description="a frontier's point: this far into the tunnel")
    merge_m: float = pydantic.Field(5.0, gt=0, description="a new frontier this near an open one is that one")
    merge_deg: float = pydantic.Field(45.0, gt=0, le=180, description="... and this near in bearing")
    cover_m: float = pydantic.Field(4.0, gt=0, description="a trail point this near covers a frontier")
    trail_m: float = pydantic.Field(1.0, gt=0, description="spacing of the trail points (covered drifts)")
    trail_chunk: int = pydantic.Field(25, ge=2, description="trail points per database row")
    min_speed_mps: float = pydantic.Field(0.3, gt=0, description="speed assumed at least, for the way home")
    return_factor: float = pydantic.Field(1.15, ge=1.0, description="the way home takes this x its estimate")
    return_margin_s: float = pydantic.Field(10.0, ge=0, description="... plus this")
    explore_min_s: float = pydantic.Field(20.0, ge=0, description="a frontier is worth this much time there")
    goal_reach_m: float = pydantic.Field(1.5, gt=0, description="there: this near its keyframe")
    arrive_wait_s: float = pydantic.Field(8.0, ge=0, description="... the LiDAR must show a tunnel by then")
    refused_cycles: int = pydantic.Field(15, ge=1, description="planner refusals in a row: untraversable")
    progress_s: float = pydantic.Field(40.0, gt=0, description="no 2 m of progress this long: unreachable")
    team_rate_hz: float = pydantic.Field(1.0, gt=0, description="teammates' frontiers read this often")


class RecoveryConfig(BaseConfig):
    """Getting up after a fall (:mod:`minequad.exploration.recovery`)."""

    settle_s: float = pydantic.Field(1.0, ge=0, description="lie still this long before standing up")
    retry_s: float = pydantic.Field(4.0, gt=0, description="still down: try standing up again after this")
    stand_s: float = pydantic.Field(2.0, ge=0, description="stand this long before walking on")


class ExplorationConfig(BaseConfig):
    rate_hz: float = pydantic.Field(10.0, gt=0, description="one update per LiDAR sweep")
    global_frontiers: bool = pydantic.Field(
        True, description="out of local choices, walk to the best remaining frontier (false: the paper's "
        "behaviour, return to base)")
    time_aware_return: bool = pydantic.Field(
        True, description="return when the way home would outlast the time limit (false: only once the "
        "elapsed time passes it, as in the paper)")
    team_frontiers: bool = pydantic.Field(
        True, description="share frontiers, claims and trails through the database and avoid teammates' "
        "ground (needs a database)")
    detection: DetectionConfig = DetectionConfig()
    tracking: TrackingConfig = TrackingConfig()
    backtrack: BacktrackConfig = BacktrackConfig()
    behaviour: BehaviourConfig = BehaviourConfig()
    return_to_base: ReturnConfig = ReturnConfig()
    frontiers: FrontierConfig = FrontierConfig()
    recovery: RecoveryConfig = RecoveryConfig()

    @pydantic.model_validator(mode="after")
    def _check(self) -> ExplorationConfig:
        if self.behaviour.turn_max_deg <= self.behaviour.turn_min_deg:
            raise ValueError("behaviour.turn_max_deg must be above turn_min_deg")
        lo, hi = self.detection.elevation_deg
        if hi <= lo:
            raise ValueError("detection.elevation_deg: upper bound must be above the lower")
        return self
