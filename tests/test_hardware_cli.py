"""``minequad hardware check|record|replay`` against a loopback OS-1."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
from typer.testing import CliRunner

from minequad.backends.hardware import HardwareBackend, HardwareConfig
from minequad.backends.hardware.replay import metadata_doc
from minequad.cli import app
from minequad.mapping.scans import ScanRecorder, load_scans
from minequad.messages import Imu, LidarScan
from minequad.sensors.lidar import LidarConfig, beam_angles, column_stamps
from test_hardware_backend import OusterSensor
from test_hardware_ouster import os1_meta

runner = CliRunner()


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def write_config(tmp_path, port: int, hc05: str = "", meta=None) -> str:
    m = os1_meta()
    meta_doc = meta or metadata_doc(np.deg2rad(m.altitude_deg), 1024, 10, m.azimuth_deg, 12.163)
    (tmp_path / "os1.json").write_text(json.dumps(meta_doc))
    hc = f"hc05:\n  device: {hc05}\n" if hc05 else "hc05:\n  enabled: false\n"
    p = tmp_path / "robot.yaml"
    p.write_text(f"ouster:\n  host: 127.0.0.1\n  metadata: os1.json\n  bind: 127.0.0.1\n"
                 f"  lidar_port: {port}\n  imu_port: {free_udp_port()}\n  timeout_s: 3.0\n"
                 f"{hc}zed:\n  enabled: false\nmainboard:\n  enabled: false\n")
    return str(p)


def test_check_reports_what_answered(tmp_path):
    port = free_udp_port()
    cfg = write_config(tmp_path, port, hc05="/dev/minequad-test-no-hc05")
    sensor = OusterSensor(os1_meta(), port)
    sensor.start()
    try:
        r = runner.invoke(app, ["hardware", "check", "--config", cfg, "--seconds", "0.6"],
                          env={"COLUMNS": "200"})
    finally:
        sensor.halt.set()
    assert r.exit_code == 1, r.output  # the HC-05 did not answer
    lines = r.output.splitlines()
    ouster_row = next(line for line in lines if "Ouster OS-1 64" in line)
    assert "answered" in ouster_row and "1024x10, 64 beams" in ouster_row
    hz = float(ouster_row.split("lidar ")[1].split(" Hz")[0])
    assert 5.0 <= hz <= 12.0
    assert "cannot open serial port /dev/minequad-test-no-hc05" in r.output
    assert "pmd pico flexx" in r.output and "no driver" in r.output
    for label in ("FLIR Boson", "RealSense T265", "Rajant radio", "Vision 60 mainboard"):  # off here
        assert "switched off" in next(line for line in lines if label in line), label
    assert "HeartbeatMonitor" in r.output  # what measures the links without a Rajant


def test_record_writes_rerun_file(tmp_path):
    port = free_udp_port()
    cfg = write_config(tmp_path, port)
    sensor = OusterSensor(os1_meta(), port)
    sensor.start()
    out = tmp_path / "hw.rrd"
    try:
        r = runner.invoke(app, ["hardware", "record", "--config", cfg, "--out", str(out),
                                "--duration", "0.5", "--scans-out", str(tmp_path / "scans.npz")])
    finally:
        sensor.halt.set()
    assert r.exit_code == 0, r.output
    assert out.stat().st_size > 100_000 and "lidar" in r.output
    rec = load_scans(tmp_path / "scans.npz")  # what `minequad map --scans` reads
    assert rec.n_sweeps >= 2 and rec.data["lidar_ranges"].shape[1:] == (64, 1024)


def test_record_without_device_is_one_line_error(tmp_path):
    cfg = write_config(tmp_path, free_udp_port())
    r = runner.invoke(app, ["hardware", "record", "--config", cfg, "--set", "ouster.timeout_s=0.2",
                            "--out", str(tmp_path / "x.rrd"), "--duration", "0.2"])
    assert r.exit_code != 0 and "no lidar packet on UDP port" in str(r.exception)


def test_replay_a_recording_into_the_backend(tmp_path):
    lc = LidarConfig()
    el, az = beam_angles(lc)
    rng = np.random.default_rng(0)
    rec = ScanRecorder()
    for k in range(3):
        t = 0.1 * (k + 1)
        rr = np.rint(rng.uniform(1, 30, (64, 1024)) * 1000).astype(np.float32) / 1000
        rec.scans.append(LidarScan(t, "lidar", rr, np.zeros_like(rr), column_stamps(t, lc), el, az))
    for k in range(30):
        rec.imu.append(Imu(0.01 * k, "imu", np.zeros(3), np.array([0.0, 0.0, 9.81])))
    scans_path = tmp_path / "scans.npz"
    rec.save(scans_path)
    meta_path = tmp_path / "replayed.json"
    meta_path.write_text(json.dumps(metadata_doc(el)))  # what replay will write, for the receiver
    cfg = HardwareConfig()
    cfg.hc05.enabled = cfg.zed.enabled = cfg.mainboard.enabled = False
    o = cfg.ouster
    o.metadata, o.bind, o.lidar_port, o.imu_port = meta_path, "127.0.0.1", 0, 0
    be = HardwareBackend(cfg, wait=False)
    got = []
    be.subscribe("robot1", "lidar", got.append)
    d = be.drivers["ouster"]
    result = {}

    def play():
        result["r"] = runner.invoke(app, ["hardware", "replay", "--scans", str(scans_path), "--metadata-out",
                                          str(tmp_path / "out.json"), "--lidar-port", str(d.lidar_port),
                                          "--imu-port", str(d.imu_port), "--speed", "0.5"])

    th = threading.Thread(target=play)
    th.start()
    try:
        be.wait_ready()
        deadline = be.clock.now() + 10.0
        while len(got) < 3 and be.clock.now() < deadline:
            be.advance(be.clock.now() + 0.05)
    finally:
        th.join()
        be.close()
    assert result["r"].exit_code == 0, result["r"].output
    assert json.loads((tmp_path / "out.json").read_text()) == json.loads(meta_path.read_text())
    assert len(got) == 3
    for a, b in zip(rec.scans, got, strict=True):
        np.testing.assert_allclose(b.ranges, a.ranges, atol=2e-5)
        np.testing.assert_allclose(np.diff(b.column_stamps), np.diff(a.column_stamps), atol=1e-8)
