"""The device emulator (`minequad hardware emulate`) as a child process on free loopback ports, and a
hardware config pointed at it: shared by the scenarios that run the robot's hardware code path."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

CLI = [sys.executable, "-m", "minequad.cli"]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class EmulatedRobot:
    process: subprocess.Popen
    ports: dict[str, int]
    links: Path

    def point(self, hw: dict) -> dict:
        """``hw`` (a hardware config's YAML, as a dict) with the devices' addresses moved to this emulator."""
        hw.setdefault("ouster", {}).update(host="127.0.0.1", api="tcp", metadata=None, bind="127.0.0.1",
                                           tcp_port=self.ports["os1"], lidar_port=self.ports["lidar"],
                                           imu_port=self.ports["imu"])
        hw.setdefault("hc05", {}).update(enabled=True, device=str(self.links / "hc05"))
        hw.setdefault("zed", {}).update(enabled=True, device=str(self.links / "zed.mjpeg"),
                                        calibration=str(self.links / "zed.conf"))
        hw.setdefault("boson", {}).update(enabled=True, device=str(self.links / "boson.y16"),
                                          serial=str(self.links / "boson-serial"))
        hw.setdefault("mainboard", {}).update(enabled=True, host="127.0.0.1", bind="127.0.0.1",
                                              command_port=self.ports["mainboard"],
                                              telemetry_port=self.ports["telemetry"], upstream_address=1)
        hw["missing_streams"] = "warn"
        return hw

    def stop(self) -> dict:
        """SIGINT, and the JSON line it prints of what the robot did."""
        self.process.send_signal(signal.SIGINT)
        out, err = self.process.communicate(timeout=30)
        assert self.process.returncode == 0 and "Traceback" not in err, err[-3000:]
        return json.loads(out.strip().splitlines()[-1])

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.communicate()


def generate_mine(out: Path) -> Path:
    subprocess.run([*CLI, "mine", "generate", "--preset", "small", "--seed", "3", "--out", str(out)],
                   check=True, capture_output=True, timeout=120)
    return out


def emulate(mine: Path, links: Path) -> EmulatedRobot:
    """Start the emulator on free ports; returns once it listens."""
    ports = {"mainboard": free_udp_port(), "telemetry": free_udp_port(), "os1": free_tcp_port(),
             "lidar": free_udp_port(), "imu": free_udp_port()}
    p = subprocess.Popen(
        [*CLI, "hardware", "emulate", "--mine", str(mine), "--links", str(links),
         "--mainboard-port", str(ports["mainboard"]), "--telemetry-port", str(ports["telemetry"]),
         "--os1-port", str(ports["os1"]), "--lidar-port", str(ports["lidar"]),
         "--imu-port", str(ports["imu"])],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    robot = EmulatedRobot(p, ports, links)
    first = p.stdout.readline()
    if "emulating robot1" not in first:
        robot.kill()
        raise AssertionError(first + p.stderr.read()[-3000:])
    return robot
