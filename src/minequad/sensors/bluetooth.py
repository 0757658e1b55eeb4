"""Bluetooth inquiry (HC-05) of the cell-phone artifacts.

RSSI from log-distance path loss with extra loss per tunnel bend between the
phone and the robot (or straight-line distance in line of sight) and
log-normal shadowing; a phone is discovered only above the inquiry's
sensitivity, and even then an inquiry misses some replies.
"""

from __future__ import annotations

import numpy as np
import pydantic

from minequad.config import BaseConfig
from minequad.messages import BluetoothDevice, BluetoothScan
from minequad.sensors.propagation import rssi_dbm


class BluetoothConfig(BaseConfig):
    enabled: bool = True
    rate_hz: float = pydantic.Field(0.5, gt=0)  # one inquiry every ~2 s
    tx_power_dbm: float = 0.0  # phone, class 2
    reference_loss_db: float = 40.0  # at 1 m
    path_loss_exponent: float = pydantic.Field(3.0, gt=0)
    bend_loss_db: float = pydantic.Field(10.0, ge=0)
    shadowing_std_db: float = pydantic.Field(4.0, ge=0)
    sensitivity_dbm: float = -80.0
    reply_prob: float = pydantic.Field(0.9, ge=0, le=1)  # a phone above sensitivity answers an inquiry


def phone_mac(index: int) -> str:
    """A stable locally administered MAC per artifact index."""
    return "02:00:00:00:" + f"{(index >> 8) & 0xFF:02x}:{index & 0xFF:02x}"


def inquiry(stamp: float, phones: list[tuple[int, float, float]], cfg: BluetoothConfig,
            rng: np.random.Generator | None, frame: str = "bluetooth") -> BluetoothScan:
    """``phones``: (artifact index, distance, bends) per phone. Returns the devices heard."""
    heard = []
    for index, dist, bends in phones:
        rssi = rssi_dbm(dist, bends, cfg, rng)
        if rssi < cfg.sensitivity_dbm:
            continue
        if rng is not None and rng.random() >= cfg.reply_prob:
            continue
        heard.append(BluetoothDevice(mac=phone_mac(index), rssi_dbm=round(rssi), name=f"phone-{index}"))
    return BluetoothScan(stamp=float(stamp), frame=frame, devices=tuple(heard))
