"""HardwareBackend end to end against loopback devices: Ouster (HTTP + UDP), HC-05 (pty), ZED (video)."""

from __future__ import annotations

import os
import re
import socket
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from minequad.backends.hardware import DriverMissing, HardwareBackend, HardwareConfig, load_hardware_config
from minequad.backends.hardware.replay import scan_to_packets
from minequad.errors import UserError
from minequad.messages import Mode, Twist
from test_hardware_hc05 import PHONES, Hc05Device
from test_hardware_ouster import metadata_server, os1_meta, random_scan  # noqa: F401 - fixture
from test_hardware_zed import H, W, conf_text, expected_depth, side_by_side

ROOT = Path(__file__).resolve().parents[1]


def test_yaml_equals_defaults():
    raw = yaml.safe_load((ROOT / "configs" / "hardware.yaml").read_text())
    assert HardwareConfig.model_validate(raw) == HardwareConfig()


def test_extrinsics_are_the_simulated_sites():
    sites = {s.get("name"): s for s in ET.parse(ROOT / "sim" / "vision60" / "vision60.xml").iter("site")}
    ex = HardwareConfig().extrinsics
    for name in ("lidar", "imu", "tof_left", "tof_right", "t265", "zed_left", "zed_right", "boson"):
        s = sites[name]
        pose = getattr(ex, name).pose()
        np.testing.assert_allclose(pose.position, [float(v) for v in s.get("pos").split()], err_msg=name)
        q = np.array([float(v) for v in (s.get("quat") or "1 0 0 0").split()])
        np.testing.assert_allclose(pose.quaternion, q / np.linalg.norm(q), atol=1e-12, err_msg=name)


def test_config_errors_and_relative_paths(tmp_path):
    p = tmp_path / "robot.yaml"
    p.write_text("ouster:\n  metadata: meta/os1.json\nzed:\n  calibration: SN1.conf\n")
    cfg = load_hardware_config(p)
    assert cfg.ouster.metadata == tmp_path / "meta" / "os1.json"
    assert cfg.zed.calibration == tmp_path / "SN1.conf"
    p.write_text("hc05:\n  inquiry_units: 99\n")
    with pytest.raises(UserError, match=r"robot.yaml:2: hc05.inquiry_units: Input should be less than"):
        load_hardware_config(p)
    p.write_text("extrinsics:\n  lidar: {position: [0, 0, 0.2], quaternion: [1, 1, 0, 0]}\n")
    with pytest.raises(UserError, match=r"robot.yaml:2: extrinsics.lidar.quaternion: .*unit quaternion"):
        load_hardware_config(p)


def only(**devices) -> HardwareConfig:
    cfg = HardwareConfig()
    for name in ("ouster", "hc05", "zed", "mainboard"):
        getattr(cfg, name).enabled = name in devices
        for k, v in devices.get(name, {}).items():
            setattr(getattr(cfg, name), k, v)
    return cfg


class OusterSensor(threading.Thread):
    """Sends sweeps of an OS-1 with ``meta`` to the backend's port, in real time, until stopped."""

    def __init__(self, meta, port: int, sweeps: int = 1000):
        super().__init__(daemon=True)
        self.meta, self.port, self.sweeps = meta, port, sweeps
        self.halt = threading.Event()

    def run(self) -> None:
        rng = np.random.default_rng(7)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        scan = random_scan(self.meta, rng, t0=0.0)
        period = 1.0 / self.meta.rate_hz
        try:
            for k in range(self.sweeps):
                stamps = np.rint((scan.column_stamps + k * period) * 1e9).astype(np.int64)
                for pkt in scan_to_packets(scan, self.meta, k, stamps):
                    tx.sendto(pkt, ("127.0.0.1", self.port))
                    if self.halt.wait(period / len(stamps) * 16):
                        return
        finally:
            tx.close()


def wait_for(backend, pred, timeout_s: float) -> None:
    deadline = backend.clock.now() + timeout_s
    while not pred() and backend.clock.now() < deadline:
        backend.advance(backend.clock.now() + 0.05)
    assert pred()


def test_backend_publishes_every_device(tmp_path, metadata_server):  # noqa: F811 - the fixture
    conf = tmp_path / "SN1.conf"
    conf.write_text(conf_text())
    video = tmp_path / "zedm.avi"
    wr = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 10, (2 * W, H))
    rng = np.random.default_rng(3)
    for _ in range(30):
        wr.write(side_by_side(rng))
    wr.release()
    hc = Hc05Device(devices=PHONES)
    hc.start()
    cfg = only(ouster=dict(host="127.0.0.1", http_port=metadata_server, bind="127.0.0.1", lidar_port=0,
                           imu_port=0, timeout_s=3.0),
               hc05=dict(device=hc.path, inquiry_units=1, timeout_s=1.0),
               zed=dict(device=str(video), calibration=conf))
    sensor = None
    be = HardwareBackend(cfg, wait=False)
    try:
        sensor = OusterSensor(os1_meta(), be.drivers["ouster"].lidar_port)
        sensor.start()
        be.wait_ready()
        assert sorted(be.available_streams()) == ["bluetooth", "imu", "lidar", "stereo"]
        assert be.capabilities("robot1").streams == {"bluetooth", "imu", "lidar", "stereo"}
        geo = be.beam_geometry("robot1")
        got: dict[str, list] = {"lidar": [], "bluetooth": [], "stereo": []}
        for s, msgs in got.items():
            be.subscribe("robot1", s, msgs.append)
        wait_for(be, lambda: all(len(m) >= 1 for m in got.values()) and len(got["lidar"]) >= 2, 10.0)
    finally:
        if sensor is not None:
            sensor.halt.set()
        be.close()
        hc.close()
    scan = got["lidar"][0]
    assert scan.ranges.shape == (64, 1024) and scan.frame == "lidar"
    np.testing.assert_array_equal(geo.elevations, scan.elevations)  # the geometry the scans carry
    np.testing.assert_array_equal(geo.azimuths, scan.azimuths)
    np.testing.assert_allclose(scan.ranges, random_scan(os1_meta(), np.random.default_rng(7), 0.0).ranges,
                               atol=2e-5)
    assert scan.stamp <= be.clock.now()
    assert 0.05 < got["lidar"][1].stamp - got["lidar"][0].stamp < 0.2
    bt = got["bluetooth"][0]
    assert [d.mac for d in bt.devices] == ["12:34:56:AB:CD:EF", "00:A0:0B:00:00:0C"]
    st = got["stereo"][0]
    d = st.depth[20:-20, 100:-20]
    assert np.median(d[d > 0]) == pytest.approx(expected_depth(), rel=0.01)


def test_beam_geometry_of_a_non_default_os1_comes_through(tmp_path):
    import json

    from minequad.backends.hardware import ouster
    from minequad.backends.hardware.replay import metadata_doc

    # 512 columns at 20 Hz, beams listed out of elevation order, each with its own azimuth offset.
    rng = np.random.default_rng(5)
    alt = rng.permutation(np.linspace(20.0, -12.0, 64) + rng.uniform(-0.1, 0.1, 64))
    az = rng.uniform(-4.0, 4.0, 64)
    doc = metadata_doc(np.deg2rad(alt), 512, 20, az, 10.0)
    (tmp_path / "os1.json").write_text(json.dumps(doc))
    cfg = only(ouster=dict(host="127.0.0.1", metadata=tmp_path / "os1.json", bind="127.0.0.1", lidar_port=0,
                           imu_port=0, timeout_s=3.0))
    cfg.initial_pose = cfg.extrinsics.t265.model_copy(update={"position": (3.0, -2.0, 0.5)})
    meta = ouster.parse_metadata(doc, "test")
    be = HardwareBackend(cfg, wait=False)
    sensor = OusterSensor(meta, be.drivers["ouster"].lidar_port)
    try:
        geo = be.beam_geometry("robot1")
        np.testing.assert_allclose(geo.elevations, np.deg2rad(np.sort(alt)[::-1]), atol=1e-9)
        assert geo.shape == (64, 512) and geo.azimuths[0] == pytest.approx(np.pi)
        np.testing.assert_allclose(np.diff(geo.azimuths)[1:], -2 * np.pi / 512, atol=1e-9)
        np.testing.assert_allclose(be.initial_pose("robot1").position, [3.0, -2.0, 0.5])
        scans: list = []
        be.subscribe("robot1", "lidar", scans.append)
        sensor.start()
        be.wait_ready()
        wait_for(be, lambda: len(scans) >= 1, 10.0)
    finally:
        sensor.halt.set()
        be.close()
    np.testing.assert_array_equal(scans[0].elevations, geo.elevations)
    np.testing.assert_array_equal(scans[0].azimuths, geo.azimuths)
    assert scans[0].ranges.shape == geo.shape


def test_silent_lidar_is_a_clear_error(tmp_path):
    meta_path = tmp_path / "os1.json"
    import json

    from minequad.backends.hardware.replay import metadata_doc
    meta_path.write_text(json.dumps(metadata_doc(np.deg2rad(np.linspace(16.6, -16.6, 64)))))
    cfg = only(ouster=dict(host="192.0.2.7", metadata=meta_path, bind="127.0.0.1", lidar_port=0, imu_port=0,
                           timeout_s=0.3))
    t0 = time.monotonic()
    with pytest.raises(UserError, match=r"ouster 192.0.2.7: no lidar packet on UDP port \d+ within 0.3 s"):
        HardwareBackend(cfg)
    assert time.monotonic() - t0 < 2.0


def test_lidar_that_stops_is_reported_by_advance(metadata_server):  # noqa: F811 - the fixture
    cfg = only(ouster=dict(host="127.0.0.1", http_port=metadata_server, bind="127.0.0.1", lidar_port=0,
                           imu_port=0, timeout_s=0.3))
    be = HardwareBackend(cfg, wait=False)
    sensor = OusterSensor(os1_meta(), be.drivers["ouster"].lidar_port, sweeps=1)
    try:
        sensor.start()
        be.wait_ready()
        sensor.join()
        with pytest.raises(UserError, match=r"ouster 127.0.0.1: no lidar packet for 0.\d s"):
            be.advance(be.clock.now() + 2.0)
    finally:
        sensor.halt.set()
        be.close()


def test_missing_devices_are_named():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(UserError, match=rf"no metadata from http://127.0.0.1:{port}/api/v1/sensor/metadata"):
        HardwareBackend(only(ouster=dict(host="127.0.0.1", http_port=port, timeout_s=0.5)))
    with pytest.raises(UserError, match="hc05: cannot open serial port /dev/minequad-hc05-absent"):
        HardwareBackend(only(hc05=dict(device="/dev/minequad-hc05-absent")))
    with pytest.raises(UserError, match="cannot read ZED calibration"):
        HardwareBackend(only(zed=dict(calibration=Path("/nonexistent/SN0.conf"))))


def test_streams_and_actuation_without_a_driver_are_refused():
    be = HardwareBackend(only())
    try:
        assert be.robots() == ["robot1"] and be.available_streams() == []
        ext = be.extrinsics("robot1")
        assert set(ext) == {"lidar", "imu", "tof_left", "tof_right", "t265", "zed_left", "zed_right", "boson"}
        np.testing.assert_allclose(ext["lidar"].position, [0.05, 0.0, 0.2115])
        caps = be.capabilities("robot1")
        assert not caps.actuation and not caps.ground_truth and caps.streams == frozenset()
        assert "mainboard.enabled: false" in caps.actuation_reason
        with pytest.raises(DriverMissing, match="state: " + re.escape(caps.actuation_reason)):
            be.state("robot1")
        assert be.initial_pose("robot1") is None
        with pytest.raises(UserError, match=r"no lidar beam geometry: the ouster is switched off"):
            be.beam_geometry("robot1")
        with pytest.raises(KeyError, match="no robot 'robot2'"):
            be.extrinsics("robot2")
        with pytest.raises(DriverMissing, match="send_twist: the Vision 60 mainboard is switched off"):
            be.send_twist("robot1", Twist(0.5, 0, 0))
        with pytest.raises(DriverMissing, match="set_mode: the Vision 60 mainboard"):
            be.set_mode("robot1", Mode.WALK)
        with pytest.raises(DriverMissing, match="state: the Vision 60 mainboard"):
            be.state("robot1")
        with pytest.raises(DriverMissing, match="no 'tof_left' stream: pmd pico flexx"):
            be.subscribe("robot1", "tof_left", print)
        with pytest.raises(UserError, match="'link' comes from the rajant, which is switched off.*Heartbeat"):
            be.subscribe("robot1", "link", print)
        with pytest.raises(UserError, match=r"'odom' comes from the t265, which is switched off .*t265"):
            be.subscribe("robot1", "odom", print)
        with pytest.raises(UserError, match=r"'thermal' comes from the boson, which is switched off"):
            be.subscribe("robot1", "thermal", print)
        with pytest.raises(UserError, match=r"'stereo' comes from the zed, which is switched off"):
            be.subscribe("robot1", "stereo", print)
        with pytest.raises(KeyError):
            be.subscribe("robot2", "lidar", print)
        t0 = be.clock.now()
        be.advance(t0 + 0.05)  # wall time: returns at t, not before
        assert be.clock.now() >= t0 + 0.05
    finally:
        be.close()


def test_missing_streams_can_be_a_warning(caplog):
    cfg = only()
    cfg.missing_streams = "warn"
    be = HardwareBackend(cfg)
    try:
        with caplog.at_level("WARNING"):
            be.subscribe("robot1", "odom", print)  # the mapper subscribes to odom; it copes without
        assert "'odom' comes from the t265, which is switched off" in caplog.text
        with pytest.raises(DriverMissing):
            be.send_twist("robot1", Twist())  # actuation is never silently dropped
    finally:
        be.close()


def test_unplugged_serial_device_stops_advance():
    hc = Hc05Device(devices=PHONES, repeat=1)
    hc.start()
    be = HardwareBackend(only(hc05=dict(device=hc.path, inquiry_units=1, timeout_s=1.0)))
    try:
        hc._halt.set()
        hc.join(timeout=2)
        os.close(hc.master)  # the adapter is pulled out: the line hangs up
        with pytest.raises(UserError, match=rf"hc05 {hc.path}: stopped: "):
            be.advance(be.clock.now() + 5.0)
    finally:
        be.close()
        os.close(hc.slave)
