"""Radio link between two nodes (robots, basestation) in a mine: a tunnel-aware path-loss model.

As in the SubT virtual testbed's radio model: log-distance path loss, extra
loss for every bend of the tunnel path between the two, and no link below the
receiver's sensitivity. In line of sight the straight distance counts; around
corners the signal follows the tunnels. Throughput is Shannon capacity at the
link's SNR, capped at what the mesh radios deliver.
"""

from __future__ import annotations

import numpy as np
import pydantic

from minequad.config import BaseConfig
from minequad.messages import LinkQuality
from minequad.sensors.propagation import rssi_dbm


class RadioConfig(BaseConfig):
    enabled: bool = True
    rate_hz: float = pydantic.Field(1.0, gt=0)
    tx_power_dbm: float = 20.0
    reference_loss_db: float = 40.0  # at 1 m, 2.4 GHz
    path_loss_exponent: float = pydantic.Field(3.0, gt=0)
    bend_loss_db: float = pydantic.Field(15.0, ge=0)  # per 90 degrees of tunnel bend
    shadowing_std_db: float = pydantic.Field(2.0, ge=0)
    sensitivity_dbm: float = -90.0
    noise_floor_dbm: float = -100.0
    channel_bandwidth_hz: float = pydantic.Field(20e6, gt=0)
    spectral_efficiency: float = pydantic.Field(0.5, gt=0, le=1)
    bandwidth_cap_bps: float = pydantic.Field(20e6, gt=0)
    basestation: list[float] | None = None  # xyz; default: the mine's start position


def link_quality(stamp: float, peer: str, distance_m: float, bends: float, cfg: RadioConfig,
                 rng: np.random.Generator | None) -> LinkQuality:
    rssi = rssi_dbm(distance_m, bends, cfg, rng)
    connected = bool(rssi >= cfg.sensitivity_dbm)
    bw = bandwidth_bps(rssi, cfg) if connected else 0.0
    return LinkQuality(stamp=float(stamp), peer=peer, connected=connected,
                       rssi_dbm=rssi if np.isfinite(rssi) else -200.0, bandwidth_bps=float(bw))


def bandwidth_bps(rssi: float, cfg: RadioConfig) -> float:
    """Shannon capacity at the link's SNR, capped at what the mesh radios deliver (also the Rajant
    driver's estimate from a measured RSSI)."""
    snr = 10 ** ((rssi - cfg.noise_floor_dbm) / 10)
    return float(min(cfg.bandwidth_cap_bps,
                     cfg.spectral_efficiency * cfg.channel_bandwidth_hz * np.log2(1 + snr)))
