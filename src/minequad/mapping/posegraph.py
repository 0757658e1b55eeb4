"""The atlas skeleton: a GTSAM pose graph over keyframe origins, optimised incrementally (ISAM2).

Nodes are keyframe poses (world from keyframe). Edges: the ICP pose of each
new keyframe in the previous one (covariance from the ICP normal equations),
the T265 odometry between the same keyframes (an independent estimate that
carries the directions ICP could not see), and loop closures under a robust
(Cauchy or Huber) noise model so that a wrong closure cannot drag the map.

An update that GTSAM's Cholesky cannot solve is retried with QR; one that QR
cannot solve either is rolled back: the graph stays as it was after the last
good update and :class:`GraphError` says why.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from minequad.geometry import adjoint, se3_inverse
from minequad.mapping.config import GraphConfig


class GraphError(RuntimeError):
    """GTSAM could not fold an update into the graph (e.g. an indeterminate linear system); the
    graph is left as it was before the update."""


def _key(i: int) -> int:
    return gtsam.symbol("k", i)


@dataclass(frozen=True)
class Edge:
    i: int
    j: int
    kind: str  # "icp", "odom" or "loop"
    measured: np.ndarray  # 4x4 pose of j in i
    covariance: np.ndarray  # 6x6, GTSAM tangent order (rotation, translation)
    robust_scale: float = 1.0


def left_to_right(cov_left: np.ndarray, t_ij: np.ndarray) -> np.ndarray:
    """Covariance of a left perturbation (exp(xi) T) as GTSAM's right one (T exp(xi))."""
    a = adjoint(se3_inverse(t_ij))
    return a @ cov_left @ a.T


class PoseGraph:
    def __init__(
        self,
        config: GraphConfig | None = None,
        relinearize_threshold: float = 0.01,
        prior_sigma: float = 1e-3,
    ) -> None:
        """``config``: the mapper config's ``graph`` section (the loop closures' robust kernel)."""
        cfg = config if config is not None else GraphConfig()
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(relinearize_threshold)
        p.relinearizeSkip = 1
        self._params = p
        self.isam = gtsam.ISAM2(p)
        self._committed = gtsam.NonlinearFactorGraph()  # every factor ISAM2 has accepted
        self._pending_edges, self._pending_attitudes = 0, []  # not yet folded in: undone on failure
        self.robust, self.robust_k = cfg.robust, cfg.robust_k
        self.prior_sigma = prior_sigma
        self._factors = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._estimate: dict[int, np.ndarray] = {}
        self.edges: list[Edge] = []
        self.stamps: dict[int, float] = {}
        self.attitudes: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}

    def __len__(self) -> int:
        return len(self._estimate)

    @property
    def nodes(self) -> list[int]:
        return sorted(self._estimate)

    def add_node(self, i: int, pose: np.ndarray, stamp: float = 0.0, fixed: bool = False) -> None:
        if i in self._estimate:
            raise ValueError(f"pose graph: node {i} already exists")
        self._values.insert(_key(i), gtsam.Pose3(np.asarray(pose, float)))
        self._estimate[i] = np.array(pose, float)
        self.stamps[i] = float(stamp)
        if fixed:
            noise = gtsam.noiseModel.Isotropic.Sigma(6, self.prior_sigma)
            self._factors.add(gtsam.PriorFactorPose3(_key(i), gtsam.Pose3(np.asarray(pose, float)), noise))

    def add_edge(
        self,
        i: int,
        j: int,
        measured: np.ndarray,
        covariance: np.ndarray,
        kind: str = "icp",
        robust_scale: float = 1.0,
    ) -> None:
        """A relative pose ``measured`` (pose of j in i, 4x4) with a 6x6 covariance over GTSAM's
        (rotation, translation) right-perturbation tangent. ``kind == "loop"`` is robust, with the
        kernel's width ``robust_k * robust_scale`` in whitened units: give the drift the graph may
        have accumulated over this closure divided by the measurement's sigma, so that a consistent
        closure pulls fully while one beyond that drift is down-weighted."""
        cov = 0.5 * (covariance + covariance.T)
        if not np.all(np.isfinite(cov)) or np.linalg.eigvalsh(cov).min() <= 0:
            raise ValueError(f"pose graph: edge {i}->{j} covariance is not positive definite")
        noise = gtsam.noiseModel.Gaussian.Covariance(cov)
        if kind == "loop":
            k = self.robust_k * robust_scale
            est = (
                gtsam.noiseModel.mEstimator.Cauchy.Create(k)
                if self.robust == "cauchy"
                else gtsam.noiseModel.mEstimator.Huber.Create(k)
            )
            noise = gtsam.noiseModel.Robust.Create(est, noise)
        self._factors.add(
            gtsam.BetweenFactorPose3(_key(i), _key(j), gtsam.Pose3(np.asarray(measured, float)), noise)
        )
        self.edges.append(Edge(i, j, kind, np.array(measured, float), cov, robust_scale))
        self._pending_edges += 1

    def add_attitude(self, i: int, up_world: np.ndarray, up_body: np.ndarray, sigma_rad: float) -> None:
        """Gravity: node i's body frame sees the world's ``up_world`` as ``up_body`` (from the T265,
        whose roll and pitch do not drift: it sees gravity). Keeps the chain of keyframes level."""
        noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma_rad)
        self._factors.add(
            gtsam.AttitudeFactorPose3(
                _key(i),
                gtsam.Unit3(np.asarray(up_world, float)),
                noise,
                gtsam.Unit3(np.asarray(up_body, float)),
            )
        )
        self.attitudes[i] = (np.array(up_world, float), np.array(up_body, float), float(sigma_rad))
        self._pending_attitudes.append(i)

    def optimise(self, extra_iterations: int = 0) -> None:
        """Fold pending nodes and edges into ISAM2 and refresh every estimate. When GTSAM's Cholesky
        factorisation finds the system indeterminate (it squares the condition number), ISAM2 is
        rebuilt with QR from every factor at the last estimates and tried again; if that fails too,
        the pending nodes and edges are dropped, the graph is left as it was and :class:`GraphError`
        is raised."""
        try:
            self.isam.update(self._factors, self._values)
            for _ in range(extra_iterations):
                self.isam.update()
        except RuntimeError as e:  # GTSAM's exceptions reach Python as RuntimeError
            try:
                self._rebuild(with_pending=True)
            except RuntimeError:
                self._roll_back()
                why = " ".join(str(e).split()[:12])  # GTSAM's first sentence, without its user-guide text
                raise GraphError(f"pose graph: update failed, rolled back: {why}") from e
        for k in range(self._factors.size()):
            self._committed.add(self._factors.at(k))
        self._factors = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._pending_edges, self._pending_attitudes = 0, []
        self._refresh()

    def _rebuild(self, with_pending: bool) -> None:
        """A fresh ISAM2 (QR from now on) over the accepted factors (and the pending ones)."""
        self._params.setFactorization("QR")
        graph = gtsam.NonlinearFactorGraph(self._committed)
        init = gtsam.Values()
        for i, p in self._estimate.items():
            init.insert(_key(i), gtsam.Pose3(p))
        if with_pending:
            for k in range(self._factors.size()):
                graph.add(self._factors.at(k))
        else:
            for k in self._values.keys():
                init.erase(k)
        self.isam = gtsam.ISAM2(self._params)
        if graph.size():
            self.isam.update(graph, init)

    def _roll_back(self) -> None:
        if self._pending_edges:
            del self.edges[-self._pending_edges :]
        for i in self._pending_attitudes:
            self.attitudes.pop(i, None)
        self._rebuild(with_pending=False)
        for k in self._values.keys():
            i = gtsam.Symbol(k).index()
            del self._estimate[i]
            self.stamps.pop(i, None)
        self._pending_edges, self._pending_attitudes = 0, []
        self._factors = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._refresh()

    def _refresh(self) -> None:
        est = self.isam.calculateEstimate()
        for i in self._estimate:
            if est.exists(_key(i)):
                self._estimate[i] = est.atPose3(_key(i)).matrix()

    def batch_without(self, kinds: tuple[str, ...] = ("loop",)) -> dict[int, np.ndarray]:
        """Poses of the same graph optimised in batch (Levenberg-Marquardt) without the edges of
        ``kinds``: e.g. what the map would be without its loop closures."""
        g = gtsam.NonlinearFactorGraph()
        init = gtsam.Values()
        first = min(self._estimate)
        for i, p in self._estimate.items():
            init.insert(_key(i), gtsam.Pose3(p))
        g.add(
            gtsam.PriorFactorPose3(
                _key(first),
                gtsam.Pose3(self._estimate[first]),
                gtsam.noiseModel.Isotropic.Sigma(6, self.prior_sigma),
            )
        )
        for e in self.edges:
            if e.kind in kinds:
                continue
            g.add(
                gtsam.BetweenFactorPose3(
                    _key(e.i),
                    _key(e.j),
                    gtsam.Pose3(e.measured),
                    gtsam.noiseModel.Gaussian.Covariance(e.covariance),
                )
            )
        for i, (uw, ub, sig) in self.attitudes.items():
            g.add(
                gtsam.AttitudeFactorPose3(
                    _key(i), gtsam.Unit3(uw), gtsam.noiseModel.Isotropic.Sigma(2, sig), gtsam.Unit3(ub)
                )
            )
        res = gtsam.LevenbergMarquardtOptimizer(g, init).optimize()
        return {i: res.atPose3(_key(i)).matrix() for i in self._estimate}

    def pose(self, i: int) -> np.ndarray:
        return self._estimate[i].copy()

    def poses(self) -> dict[int, np.ndarray]:
        return {i: p.copy() for i, p in self._estimate.items()}

    def marginal(self, i: int) -> np.ndarray:
        return np.asarray(self.isam.marginalCovariance(_key(i)))
