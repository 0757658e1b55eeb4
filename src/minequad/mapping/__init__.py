"""Atlas mapping with panoramic keyframes and a GTSAM pose graph (paper Sec. VI).

Public API: :class:`Mapper` (feed ``add_imu``/``add_odom``/``process(scan)``;
read ``pose()``, ``trajectory()``, ``keyframes``, ``graph``),
:class:`MapperConfig`, :class:`MappingNode` (Backend + Bus), and the
transmission formats in :mod:`minequad.mapping.export`. The hot path runs on
the implementation ``MapperConfig.device`` names (:mod:`minequad.mapping.ops`:
numba kernels on a CPU, torch on a GPU, the numpy reference), with the same
results on each.
"""

from minequad.mapping.config import MapperConfig
from minequad.mapping.mapper import Mapper, SweepResult

__all__ = ["Mapper", "MapperConfig", "SweepResult"]
