"""The sensor side of the Ouster legacy protocol: sweeps -> UDP packets, for recorded-data replay.

``scan_to_packets`` is the exact inverse of :class:`~minequad.backends.hardware.ouster.SweepAssembler`
(up to the 1 mm range quantisation of the wire format): it writes the packets an OS-1 with the given
metadata sends for a sweep. :func:`metadata_doc` writes the metadata JSON of such a sensor for a
recording's beam elevations, and :func:`replay` streams a ``minequad-scans-1`` recording (sweeps and
IMU) to a host as OS-1 packets at the recorded pace, so the hardware backend, ``minequad hardware
check`` and the whole stack can be run on a desk against recorded or simulated data.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from minequad.backends.hardware.ouster import (
    ENCODER_TICKS_PER_REV,
    IMU_PACKET_BYTES,
    STANDARD_G,
    STATUS_VALID,
    OusterMetadata,
    column_dtype,
)
from minequad.messages import Imu, LidarScan

OS1_LIDAR_TO_SENSOR = [-1.0, 0, 0, 0, 0, -1.0, 0, 0, 0, 0, 1.0, 36.18, 0, 0, 0, 1.0]
OS1_IMU_TO_SENSOR = [1.0, 0, 0, 6.253, 0, 1.0, 0, -11.775, 0, 0, 1.0, 7.645, 0, 0, 0, 1.0]


def metadata_doc(elevations: np.ndarray, columns: int = 1024, rate_hz: int = 10,
                 azimuth_deg: np.ndarray | None = None, beam_origin_mm: float = 0.0,
                 nested: bool = True) -> dict[str, Any]:
    """Metadata JSON (FW 2.x nested or legacy flat) of an OS-1 with these beams."""
    alt = [float(a) for a in np.rad2deg(np.asarray(elevations, float))]
    az = [0.0] * len(alt) if azimuth_deg is None else [float(a) for a in azimuth_deg]
    beam = {"beam_altitude_angles": alt, "beam_azimuth_angles": az,
            "lidar_origin_to_beam_origin_mm": float(beam_origin_mm)}
    mode = f"{columns}x{rate_hz}"
    if not nested:
        return {"hostname": "replay", "prod_sn": "replay", "build_rev": "replay", "lidar_mode": mode,
                **beam, "lidar_to_sensor_transform": OS1_LIDAR_TO_SENSOR,
                "imu_to_sensor_transform": OS1_IMU_TO_SENSOR}
    return {
        "sensor_info": {"prod_sn": "replay", "build_rev": "replay", "prod_line": "OS-1-64"},
        "beam_intrinsics": beam,
        "lidar_intrinsics": {"lidar_to_sensor_transform": OS1_LIDAR_TO_SENSOR},
        "imu_intrinsics": {"imu_to_sensor_transform": OS1_IMU_TO_SENSOR},
        "lidar_data_format": {"pixels_per_column": len(alt), "columns_per_packet": 16,
                              "columns_per_frame": columns},
        "config_params": {"lidar_mode": mode, "udp_profile_lidar": "LEGACY", "udp_port_lidar": 7502,
                          "udp_port_imu": 7503},
    }


def beam_range(r_origin: np.ndarray, beam_origin_m: float, cos_o: np.ndarray) -> np.ndarray:
    """Inverse of :func:`ouster.origin_range`: range from the beam origin (0 stays 0)."""
    n = beam_origin_m
    s = -n * cos_o + np.sqrt(np.maximum(n * n * cos_o * cos_o - n * n + r_origin * r_origin, 0.0))
    return np.where(r_origin > 0, s + n, 0.0)


def scan_to_packets(scan: LidarScan, meta: OusterMetadata, frame_id: int,
                    stamp_ns: np.ndarray) -> list[bytes]:
    """The packets of one sweep; ``stamp_ns`` (W,) is each measurement id's sensor time."""
    g = meta.geometry
    h, w = meta.beams, meta.columns
    if scan.ranges.shape != (h, w):
        raise ValueError(f"scan of shape {scan.ranges.shape}, the sensor's is {(h, w)}")
    mids = np.arange(w)
    src = (mids[None, :] + g.shift[:, None]) % w  # (H, W) column of the scan each pixel lands in
    rows = np.broadcast_to(g.rows[:, None], src.shape)
    r = beam_range(scan.ranges[rows, src].astype(np.float64), g.beam_origin_m, g.cos_origin[:, None])
    raw = np.clip(np.rint(r * 1000.0), 0, 0xFFFFF).astype(np.uint32)
    refl = np.clip(np.rint(scan.intensity[rows, src]), 0, 0xFFFF).astype(np.uint16)
    cols = np.zeros(w, dtype=column_dtype(h))
    cols["timestamp"] = np.asarray(stamp_ns, np.uint64)
    cols["measurement_id"] = mids
    cols["frame_id"] = frame_id % 65536
    cols["encoder"] = (mids * ENCODER_TICKS_PER_REV) // w
    cols["pixels"]["range"] = raw.T
    cols["pixels"]["reflectivity"] = refl.T
    cols["status"] = STATUS_VALID
    return [cols[i:i + 16].tobytes() for i in range(0, w, 16)]


def imu_packet(stamp_ns: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray) -> bytes:
    """An IMU packet (sensor axes): accelerations in g, rates in deg/s."""
    a = np.asarray(accel_m_s2, float) / STANDARD_G
    wdeg = np.rad2deg(np.asarray(gyro_rad_s, float))
    pkt = struct.pack("<QQQ6f", stamp_ns, stamp_ns, stamp_ns, *a, *wdeg)
    assert len(pkt) == IMU_PACKET_BYTES
    return pkt


def recording_packets(rec: Any, meta: OusterMetadata) -> Iterator[tuple[float, str, bytes]]:
    """(time s, "lidar"|"imu", packet) of a ``minequad.mapping.scans`` Recording, in time order.

    Each lidar packet goes at the stamp of its last column. IMU samples are sent as measured in the
    recording's IMU frame (taken as the sensor's axes).
    """
    out: list[tuple[float, int, str, bytes]] = []
    frame_id = 0
    order = 0
    for kind, msg in rec.events():
        if kind == "lidar":
            stamps_ns = np.rint(np.asarray(msg.column_stamps) * 1e9).astype(np.int64)
            for i, pkt in enumerate(scan_to_packets(msg, meta, frame_id, stamps_ns)):
                last = float(msg.column_stamps[min(16 * i + 15, meta.columns - 1)])
                out.append((last, order, "lidar", pkt))
                order += 1
            frame_id += 1
        elif kind == "imu":
            assert isinstance(msg, Imu)
            out.append((msg.stamp, order, "imu", imu_packet(int(round(msg.stamp * 1e9)), msg.angular_velocity,
                                                             msg.linear_acceleration)))
            order += 1
    out.sort(key=lambda e: (e[0], e[1]))
    for t, _, kind, pkt in out:
        yield t, kind, pkt


def send_paced(packets: Iterable[tuple[float, str, bytes]], host: str, lidar_port: int, imu_port: int,
               speed: float = 1.0, stop: threading.Event | None = None) -> int:
    """Send (time s, "lidar"|"imu", packet) to ``host`` at ``speed`` x their own pace, as the sensor
    would; ``stop`` ends it early. Returns the packets sent."""
    stop = stop or threading.Event()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n = 0
    try:
        t0_wall = time.monotonic()
        t0 = None
        for t, kind, pkt in packets:
            t0 = t if t0 is None else t0
            if stop.wait(max(0.0, (t - t0) / speed - (time.monotonic() - t0_wall))):
                break
            sock.sendto(pkt, (host, lidar_port if kind == "lidar" else imu_port))
            n += 1
    finally:
        sock.close()
    return n


def replay(rec: Any, meta: OusterMetadata, host: str, lidar_port: int, imu_port: int, speed: float = 1.0,
           stop: threading.Event | None = None) -> int:
    """Send a recording to ``host`` as OS-1 packets at ``speed`` x the recorded pace; returns packets sent."""
    return send_paced(recording_packets(rec, meta), host, lidar_port, imu_port, speed, stop)
