"""Calibrated report confidence: the probability that a cluster's report scores.

The paper's confidence (a cluster's agreeing detections over all of its class nearby in time) says
how consistent a cluster is, not how likely it is to be an artifact within 5 m. Here a logistic
model over the cluster's evidence (:meth:`minequad.artifacts.cluster.ClusterFilter.evidence`, plus a
Bluetooth distance for phones) gives that probability. It is fitted on clusters of the corpus's
*validation* mines, labelled by the simulator's ground truth after the run (``minequad artifacts
calibrate``); the robot only evaluates it. One model per detector variant: RGB-only clusters carry no
temperature.

``reliability`` bins predicted probabilities against what happened: on held-out mines a calibrated
model's bins lie near the diagonal.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from minequad.errors import UserError
from minequad.messages import ARTIFACT_CLASSES

FORMAT = "minequad-confidence-1"
ARTIFACT_TYPES = ARTIFACT_CLASSES[1:]
# The feature vector: transformed evidence (logs of counts, clipped distances), then one offset per type.
FEATURES = ("log_detections", "log_frames", "log_span_s", "ratio", "spread_m", "log_pixels_max",
            "range_min_m", "other_classes", "ir_excess_c", "bluetooth_near",
            *(f"type_{t}" for t in ARTIFACT_TYPES))


def features(evidence: dict[str, float], type_: str) -> np.ndarray:
    """The feature vector of one cluster (missing evidence counts as its neutral value)."""
    e = evidence
    ir = e.get("ir_max_c")
    bt = e.get("bluetooth_m")
    x = [
        np.log1p(e.get("detections", 1.0)),
        np.log1p(e.get("frames", 1.0)),
        np.log1p(e.get("span_s", 0.0)),
        e.get("ratio", 0.0),
        min(e.get("spread_m", 0.0), 3.0),
        np.log1p(e.get("pixels_max", 0.0)),
        min(e.get("range_min_m", 15.0), 15.0) / 15.0,
        e.get("other_classes", 0.0),
        0.0 if ir is None else float(np.clip(ir - 15.0, -5.0, 25.0)) / 10.0,  # above rock temperature
        0.0 if bt is None else float(bt <= 10.0),
    ]
    x += [float(type_ == t) for t in ARTIFACT_TYPES]
    return np.asarray(x, float)


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(z, -40, 40)))


@dataclass
class Calibration:
    coef: np.ndarray
    intercept: float
    meta: dict = field(default_factory=dict)

    def probability(self, evidence: dict[str, float], type_: str) -> float:
        return float(_sigmoid(features(evidence, type_) @ self.coef + self.intercept))

    def to_json(self) -> dict:
        return {"coef": [round(float(c), 6) for c in self.coef], "intercept": round(float(self.intercept), 6),
                "meta": self.meta}

    @staticmethod
    def load(path: Path, variant: str) -> Calibration:
        """The calibration of detector ``variant`` (rgb_ir, rgb) in ``path``; UserError naming the file."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise UserError(f"{path}: not a readable confidence calibration ({e})") from None
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise UserError(f"{path}: not a {FORMAT} file")
        if d.get("features") != list(FEATURES):
            raise UserError(f"{path}: fitted on features {d.get('features')}, "
                            f"this stack has {list(FEATURES)}")
        m = d.get("models", {}).get(variant)
        if not isinstance(m, dict) or len(m.get("coef", [])) != len(FEATURES):
            raise UserError(f"{path}: no calibration for the {variant!r} detector")
        return Calibration(np.asarray(m["coef"], float), float(m["intercept"]), dict(m.get("meta", {})))


def save(path: Path, models: dict[str, Calibration | SignalCalibration], meta: dict | None = None) -> None:
    """Calibrations by detector variant into one file; the file's other variants are kept."""
    path = Path(path)
    keep = {}
    if path.is_file():
        try:
            old = json.loads(path.read_text())
            if old.get("format") == FORMAT and old.get("features") == list(FEATURES):
                keep = old.get("models", {})
        except ValueError:
            pass  # not a calibration: overwritten
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"format": FORMAT, "features": list(FEATURES), "meta": meta or {},
                               "models": keep | {v: c.to_json() for v, c in models.items()}}, indent=1))
    tmp.replace(path)


@dataclass
class SignalCalibration:
    """P(a phone lies within the scoring radius of where the robot heard it strongest) from that
    strongest RSSI: the paper finds phones by their Bluetooth signal, which the camera barely sees."""

    coef: float
    intercept: float
    meta: dict = field(default_factory=dict)

    def probability(self, rssi_dbm: float) -> float:
        return float(_sigmoid(np.asarray(self.coef * (rssi_dbm + 60.0) / 10.0 + self.intercept)))

    def to_json(self) -> dict:
        return {"coef": [round(self.coef, 6)], "intercept": round(self.intercept, 6), "meta": self.meta}

    @staticmethod
    def fit(rssi: np.ndarray, y: np.ndarray) -> SignalCalibration:
        c = fit(((np.asarray(rssi, float) + 60.0) / 10.0)[:, None], y, l2=0.1)
        return SignalCalibration(float(c.coef[0]), c.intercept, c.meta)

    @staticmethod
    def load(path: Path) -> SignalCalibration | None:
        """The file's Bluetooth calibration; None if it has none (or there is no file)."""
        path = Path(path)
        if not path.is_file():
            return None
        try:
            m = json.loads(path.read_text()).get("models", {}).get("bluetooth")
        except (OSError, ValueError, AttributeError) as e:
            raise UserError(f"{path}: not a readable confidence calibration ({e})") from None
        if not isinstance(m, dict) or len(m.get("coef", [])) != 1:
            return None
        return SignalCalibration(float(m["coef"][0]), float(m["intercept"]), dict(m.get("meta", {})))


def fit(X: np.ndarray, y: np.ndarray, l2: float = 1.0) -> Calibration:
    """Logistic regression (L2 on the weights, not the intercept) by L-BFGS on the log-loss."""
    X, y = np.asarray(X, float), np.asarray(y, float)
    if len(X) == 0 or len(np.unique(y)) < 2:
        raise ValueError(f"fit: need clusters of both outcomes, got {int(y.sum())} of {len(y)} scoring")

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        z = X @ w[:-1] + w[-1]
        p = _sigmoid(z)
        eps = 1e-12
        f = (-np.mean(y * np.log(p + eps) + (1 - y) * np.log(1 - p + eps))
             + 0.5 * l2 * w[:-1] @ w[:-1] / len(y))
        g = np.append(X.T @ (p - y) / len(y) + l2 * w[:-1] / len(y), np.mean(p - y))
        return float(f), g

    res = minimize(loss, np.zeros(X.shape[1] + 1), jac=True, method="L-BFGS-B")
    return Calibration(res.x[:-1], float(res.x[-1]), {"clusters": len(y), "scoring": int(y.sum()), "l2": l2})


def reliability(p: np.ndarray, y: np.ndarray, bins: int = 5) -> list[dict]:
    """Per probability bin: how many clusters, their mean prediction, the fraction that scored."""
    p, y = np.asarray(p, float), np.asarray(y, float)
    edges = np.linspace(0, 1, bins + 1)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (p >= lo) & ((p < hi) | (hi == 1.0))
        if m.any():
            out.append({"bin": [round(lo, 2), round(hi, 2)], "n": int(m.sum()),
                        "predicted": round(float(p[m].mean()), 3), "observed": round(float(y[m].mean()), 3)})
    return out


def brier(p: np.ndarray, y: np.ndarray) -> float:
    return float(np.mean((np.asarray(p, float) - np.asarray(y, float)) ** 2))
