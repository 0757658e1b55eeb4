"""Cell-phone detection by Bluetooth (paper Sec. VII-B).

The HC-05 inquiry lists devices by MAC with their RSSI. Per MAC the strongest signal so far is
kept; each time a stronger one arrives a report goes to the database, tagged with the robot's
pose at that moment. The operator's phone position estimate is where the robot was when the
signal was strongest (RSSI peaks near the phone, so this is right to within the tunnel width
and the robot's nearest approach).
"""

from __future__ import annotations

import numpy as np

from minequad.messages import BluetoothReport, BluetoothScan, Pose


class StrongestSignal:
    def __init__(self, min_gain_db: float = 0.0) -> None:
        self.min_gain_db = float(min_gain_db)
        self.best: dict[str, BluetoothReport] = {}

    def update(self, scan: BluetoothScan, pose: Pose | None) -> list[BluetoothReport]:
        """Reports for the devices in ``scan`` heard stronger than ever before (none without a pose)."""
        if pose is None:
            return []
        out = []
        for dev in scan.devices:
            old = self.best.get(dev.mac)
            if old is None or dev.rssi_dbm > old.rssi_dbm + self.min_gain_db:
                rep = BluetoothReport(stamp=scan.stamp, mac=dev.mac, rssi_dbm=float(dev.rssi_dbm), pose=pose,
                                      name=dev.name)
                self.best[dev.mac] = rep
                out.append(rep)
        return out

    def estimate(self, mac: str) -> np.ndarray | None:
        """Phone position estimate: the robot's position at the strongest signal."""
        r = self.best.get(mac)
        return None if r is None else np.asarray(r.pose.position, float)
