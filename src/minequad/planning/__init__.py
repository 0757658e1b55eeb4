"""Local terrain mapping, planning and control, paper Sec. V.

Fused LiDAR + ToF cloud -> height map (eq. 1-2, :mod:`.heightmap`) -> gradient costmap kept centred
on the robot (eq. 3-4, :mod:`.costmap`) -> configuration space (eq. 5, :mod:`.cspace`) -> Dijkstra
with L(tau) + D(tau) (eq. 6, :mod:`.planner`) -> recursive pruning (:mod:`.prune`) -> time
parametrisation and P-controller (:mod:`.control`). :class:`.pipeline.Pipeline` runs one cycle;
:mod:`.node` wraps it for the Backend (no dependence on the global mapper).
"""

from minequad.planning.config import PlannerConfig
from minequad.planning.pipeline import Cycle, Pipeline
from minequad.planning.planner import Plan, PlanStatus, plan

__all__ = ["Cycle", "Pipeline", "Plan", "PlanStatus", "PlannerConfig", "plan"]
