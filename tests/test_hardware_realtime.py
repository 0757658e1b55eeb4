"""A ray-cast traverse sent at the sensor's own pace as OS-1 packets: what reaches the nodes, and when."""

from __future__ import annotations

import json
import threading

import numpy as np

from minequad.backends.hardware import HardwareBackend, HardwareConfig
from minequad.backends.hardware.ouster import parse_metadata
from minequad.backends.hardware.replay import imu_packet, metadata_doc, scan_to_packets, send_paced
from minequad.mapping import synthetic as sy
from minequad.sensors.lidar import LidarConfig

LIDAR = LidarConfig(beams=32, columns=512)  # an OS-1-32 at 512x10


def test_traverse_in_real_time_keeps_data_and_timing(tmp_path):
    cl = np.array([[0.0, 0, 0], [20, 0, 0]])
    caster, refl = sy.caster_for(*sy.tunnel_mesh(cl, roughness_m=0.15, seed=5))
    frames = list(sy.simulate(sy.Traverse(cl, 1.0), caster, refl, 1.5, lidar=LIDAR, seed=1))
    doc = metadata_doc(frames[0].scan.elevations, 512, 10)
    meta_path = tmp_path / "os1-32.json"
    meta_path.write_text(json.dumps(doc))
    meta = parse_metadata(doc)
    cfg = HardwareConfig()
    cfg.hc05.enabled = cfg.zed.enabled = cfg.mainboard.enabled = False
    o = cfg.ouster
    o.metadata, o.bind, o.lidar_port, o.imu_port = meta_path, "127.0.0.1", 0, 0
    be = HardwareBackend(cfg, wait=False)
    scans, imus = [], []
    be.subscribe("robot1", "lidar", scans.append)
    be.subscribe("robot1", "imu", imus.append)
    drv = be.drivers["ouster"]
    events = []
    for k, fr in enumerate(frames):
        stamps = np.rint(fr.scan.column_stamps * 1e9).astype(np.int64)
        for i, pkt in enumerate(scan_to_packets(fr.scan, meta, k, stamps)):
            events.append((float(fr.scan.column_stamps[16 * i + 15]), 1, "lidar", pkt))
        for x in fr.imu:
            pkt = imu_packet(int(round(x.stamp * 1e9)), x.angular_velocity, x.linear_acceleration)
            events.append((x.stamp, 0, "imu", pkt))
    events.sort(key=lambda e: (e[0], e[1]))
    halt = threading.Event()

    packets = [(t, kind, pkt) for t, _, kind, pkt in events]
    th = threading.Thread(target=send_paced, args=(packets, "127.0.0.1", drv.lidar_port, drv.imu_port),
                          kwargs={"stop": halt}, daemon=True)
    th.start()
    try:
        be.wait_ready()
        deadline = be.clock.now() + 10.0
        while len(scans) < len(frames) and be.clock.now() < deadline:
            be.advance(be.clock.now() + 0.05)
    finally:
        halt.set()
        th.join()
        be.close()
    src_imu = [x for fr in frames for x in fr.imu]
    assert len(scans) == len(frames) and len(imus) == len(src_imu)
    offsets = []
    for fr, s in zip(frames, scans, strict=True):
        np.testing.assert_allclose(s.ranges, fr.scan.ranges, atol=5.1e-4)  # the wire's 1 mm
        np.testing.assert_allclose(np.diff(s.column_stamps), np.diff(fr.scan.column_stamps), atol=1e-8)
        offsets.append(s.column_stamps[0] - fr.scan.column_stamps[0])
    for a, b in zip(src_imu, imus, strict=True):
        np.testing.assert_allclose(b.angular_velocity, a.angular_velocity, rtol=1e-6, atol=1e-7)
        offsets.append(b.stamp - a.stamp)
    # One clock map for lidar and IMU: sensor time lands on the backend clock with one offset
    # (to within the loopback's delivery jitter), so deskewing sweeps with the gyro stays consistent.
    assert np.ptp(offsets) < 2e-3, np.ptp(offsets)
    # delivered in stamp order per stream
    assert np.all(np.diff([s.stamp for s in scans]) > 0)
    assert np.all(np.diff([m.stamp for m in imus]) >= 0)
