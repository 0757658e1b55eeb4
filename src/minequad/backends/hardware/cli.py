"""``minequad hardware``: probe the robot's devices, record them to Rerun, replay recordings as an OS-1."""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from minequad.backends.hardware.backend import (
    NO_DRIVER,
    STREAM_DEVICE,
    WHEN_OFF,
    HardwareBackend,
    HardwareConfig,
    device_enabled,
    load_hardware_config,
)
from minequad.backends.hardware.mblink import tilt_deg
from minequad.errors import UserError
from minequad.resources import config_path

app = typer.Typer(help="The real robot: probe devices, record them, replay recordings.", no_args_is_help=True,
                  pretty_exceptions_enable=False, add_completion=False)

DEFAULT_CONFIG = config_path("hardware.yaml")
DEVICES = {"ouster": "Ouster OS-1 64", "hc05": "HC-05 Bluetooth", "zed": "ZED Mini (UVC)",
           "boson": "FLIR Boson", "t265": "RealSense T265", "rajant": "Rajant radio",
           "mainboard": "Vision 60 mainboard (MBLink)"}
ConfigOpt = Annotated[Path | None, typer.Option("--config", show_default=False,
                                                 help="Hardware YAML (default: configs/hardware.yaml).")]
SetOpt = Annotated[list[str] | None, typer.Option("--set", help="Override a setting: key.path=value.")]


def _config(config: Path | None, overrides: list[str] | None) -> tuple[HardwareConfig, Path | None]:
    path = config if config is not None else (DEFAULT_CONFIG if DEFAULT_CONFIG.is_file() else None)
    return load_hardware_config(path, overrides), path


def _address(cfg: HardwareConfig, dev: str) -> str:
    if dev == "ouster":
        o = cfg.ouster
        return f"{o.host} (UDP {o.lidar_port}/{o.imu_port})"
    if dev == "mainboard":
        m = cfg.mainboard
        return f"{m.host} (UDP {m.command_port}, telemetry on {m.telemetry_port})"
    if dev == "boson":
        return f"{cfg.boson.device}" + (f" + {cfg.boson.serial}" if cfg.boson.serial else "")
    if dev == "t265":
        t = cfg.t265
        return str(t.bag) if t.bag is not None else (t.serial or "first T265")
    if dev == "rajant":
        r = cfg.rajant
        return r.tcp or (" ".join(r.command) if r.command else "(no source)")
    return str(getattr(cfg, dev).device)


def _details(dev: str, be: HardwareBackend, counts: Counter[str], seconds: float, packets0: int) -> str:
    d = be.drivers[dev]
    rates = ", ".join(f"{s} {counts[s] / seconds:.1f} Hz" for s, owner in STREAM_DEVICE.items()
                      if owner == dev)
    if dev == "ouster":
        a, m = d.counters.assembler, d.meta
        valid = a.columns / max(a.packets * 16, 1)
        pps = (d.counters.lidar_packets - packets0) / seconds
        return (f"{rates}; {m.columns}x{m.rate_hz}, {m.beams} beams, fw {m.firmware or '?'}, "
                f"sn {m.serial or '?'}; {pps:.0f} packets/s, {100 * valid:.1f} % valid columns, "
                f"{a.partial_sweeps} partial sweeps, {d.counters.bad_packets} bad packets")
    if dev == "hc05":
        c = d.counters
        return f"{rates}; firmware {d.version or '?'}; {c.replies} replies, {c.garbage_lines} noise lines"
    if dev == "mainboard":
        st = d.mainboard
        batt = "?" if st.battery_v is None else f"{st.battery_v:.1f} V"
        rate = (d.counters.telemetry - packets0) / seconds
        return (f"{rate:.0f} telemetry messages/s; {d.state().mode.value}, "
                f"estop {'on' if st.estop else 'off'}, "
                f"battery {batt}, tilt {tilt_deg(st.quaternion):.0f} deg")
    if dev == "boson":
        c, cal = d.counters, d.cal
        fpa = f"FPA {d.fpa_c:.1f} C" if d.fpa_c is not None else "no control port"
        med = d.last_median_count
        scene = (f"median {med:.0f} counts = {cal.to_celsius(med):.1f} C with boson.calibration"
                 if med is not None else "no frame")
        return f"{rates}; {c.frames_grabbed / seconds:.1f} frames/s grabbed; {fpa}; {scene}"
    if dev == "t265":
        return f"{rates}; {d.counters.low_confidence} of {d.counters.poses} poses with low confidence"
    if dev == "rajant":
        c = d.counters
        heard = ", ".join(sorted(c.unknown_peers))
        unknown = f"; unconfigured peers heard: {heard}" if heard else ""
        return f"{rates}; {c.groups} groups, {c.records} records, {c.garbage} unparsed{unknown}"
    c = d.counters
    return f"{rates}; {c.frames_grabbed / seconds:.1f} frames/s grabbed"


@app.command()
def check(config: ConfigOpt = None, overrides: SetOpt = None,
          seconds: Annotated[float, typer.Option("--seconds", help="Listening time per device.")] = 3.0,
          ) -> None:
    """Probe each configured device: did it answer, at what rates."""
    if not seconds > 0:
        raise UserError(f"--seconds {seconds}: must be positive")
    cfg, path = _config(config, overrides)
    console = Console(width=None if sys.stdout.isatty() else 160)
    table = Table(title=f"minequad hardware check ({path or 'defaults'})")
    for col in ("device", "address", "status", "measured"):
        table.add_column(col)
    failed = 0
    for dev, label in DEVICES.items():
        if not device_enabled(cfg, dev):
            table.add_row(label, _address(cfg, dev), "[dim]switched off[/]",
                          WHEN_OFF.get(dev, "").removeprefix("; "))
            continue
        one = cfg.model_copy(deep=True)
        for other in DEVICES:
            getattr(one, other).enabled = other == dev
        counts: Counter[str] = Counter()
        be = None
        try:
            be = HardwareBackend(one, wait=False)
            be.wait_ready()
            for s in be.available_streams():
                be.subscribe(cfg.robot, s, lambda m, s=s, c=counts: c.update([s]))
            c0 = be.drivers[dev].counters
            packets0 = c0.lidar_packets if dev == "ouster" else c0.telemetry if dev == "mainboard" else 0
            be.advance(be.clock.now() + seconds)
            table.add_row(label, _address(cfg, dev), "[green]answered[/]",
                          _details(dev, be, counts, seconds, packets0))
        except UserError as e:
            failed += 1
            table.add_row(label, _address(cfg, dev), "[red]no answer[/]", str(e))
        finally:
            if be is not None:
                be.close()
    table.add_row("pmd pico flexx x2", "", "[yellow]no driver[/]", NO_DRIVER["tof_left"])
    console.print(table)
    if failed:
        raise typer.Exit(1)


class RerunLogger:
    """Logs the hardware streams in the body frame on a wall-time timeline."""

    def __init__(self, rec: Any, be: HardwareBackend) -> None:
        self.rec, self.be = rec, be
        self.counts: Counter[str] = Counter()
        self.lidar = be.extrinsic("lidar")

    def __call__(self, stream: str, msg: Any) -> None:
        import rerun as rr

        self.counts[stream] += 1
        self.rec.set_time("wall_time", duration=float(msg.stamp))
        r = self.be.cfg.robot
        if stream == "lidar":
            pts = msg.points() @ self.lidar.rotation_matrix().T + self.lidar.position
            self.rec.log(f"{r}/body/lidar", rr.Points3D(pts, radii=0.02))
            self.rec.log(f"{r}/lidar/range_image", rr.DepthImage(msg.ranges, meter=1.0))
        elif stream == "imu":
            self.rec.log(f"{r}/imu/gyro", rr.Scalars(msg.angular_velocity))
            self.rec.log(f"{r}/imu/accel", rr.Scalars(msg.linear_acceleration))
        elif stream == "stereo":
            self.rec.log(f"{r}/stereo/left", rr.Image(msg.left).compress(jpeg_quality=85))
            self.rec.log(f"{r}/stereo/depth", rr.DepthImage(msg.depth, meter=1.0))
        elif stream == "bluetooth":
            for dev in msg.devices:
                self.rec.log(f"{r}/bluetooth/{dev.mac.replace(':', '')}", rr.Scalars(dev.rssi_dbm))


@app.command()
def record(out: Annotated[Path, typer.Option("--out", help="Rerun recording (.rrd) to write.")],
           config: ConfigOpt = None, overrides: SetOpt = None,
           duration: Annotated[float, typer.Option("--duration", help="Seconds to record.")] = 10.0,
           scans_out: Annotated[Path | None, typer.Option(
               "--scans-out", help="Also save lidar + IMU as minequad-scans-1 (.npz) for `minequad map "
                                   "--scans`.")] = None) -> None:
    """Record every stream of the configured devices to a Rerun file."""
    from minequad.mapping.scans import ScanRecorder
    from minequad.viz import open_recording

    if not duration > 0:
        raise UserError(f"--duration {duration}: must be positive")
    cfg, _ = _config(config, overrides)
    be = HardwareBackend(cfg)
    scans = ScanRecorder()
    try:
        rec = open_recording("minequad-hardware", out)
        log = RerunLogger(rec, be)
        for s in be.available_streams():
            be.subscribe(cfg.robot, s, lambda m, s=s: log(s, m))
        if scans_out is not None and "lidar" in be.available_streams():
            be.subscribe(cfg.robot, "lidar", scans.scans.append)
            be.subscribe(cfg.robot, "imu", scans.imu.append)
        be.advance(be.clock.now() + duration)
        rec.flush()
    finally:
        be.close()
    if scans_out is not None:
        scans.save(scans_out)  # no sweep recorded (or no lidar configured): a one-line UserError
    Console().print(f"{out}: " + ", ".join(f"{s} {n}" for s, n in sorted(log.counts.items())))


@app.command()
def replay(scans: Annotated[Path, typer.Option("--scans", help="minequad-scans-1 recording (.npz).")],
           metadata_out: Annotated[Path, typer.Option("--metadata-out",
                                                      help="Write the replayed sensor's metadata JSON here "
                                                           "(give it to ouster.metadata).")],
           host: Annotated[str, typer.Option("--host", help="Where the packets go.")] = "127.0.0.1",
           lidar_port: Annotated[int, typer.Option("--lidar-port")] = 7502,
           imu_port: Annotated[int, typer.Option("--imu-port")] = 7503,
           speed: Annotated[float, typer.Option("--speed", help="Playback speed factor.")] = 1.0) -> None:
    """Play a recording of sweeps and IMU to a host as Ouster OS-1 legacy UDP packets."""
    from minequad.backends.hardware.ouster import MODES, parse_metadata
    from minequad.backends.hardware.replay import metadata_doc
    from minequad.backends.hardware.replay import replay as send
    from minequad.mapping.scans import load_scans

    if not speed > 0:
        raise UserError(f"--speed {speed}: must be positive")
    rec = load_scans(scans)
    w = len(rec.data["azimuths"])
    cs = rec.data["lidar_column_stamps"][0]
    rate = int(round((w - 1) / (w * (cs[-1] - cs[0])))) if w > 1 else 0
    if (w, rate) not in MODES:
        raise UserError(f"{scans}: lidar_column_stamps: {w} columns at {rate} Hz is not an OS-1 mode")
    doc = metadata_doc(rec.data["elevations"], w, rate)
    metadata_out.parent.mkdir(parents=True, exist_ok=True)
    metadata_out.write_text(json.dumps(doc, indent=1))
    meta = parse_metadata(doc, str(metadata_out))
    t0 = time.monotonic()
    n = send(rec, meta, host, lidar_port, imu_port, speed)
    Console().print(f"sent {n} packets ({rec.n_sweeps} sweeps) to {host} in {time.monotonic() - t0:.1f} s; "
                    f"metadata in {metadata_out}")


@app.command()
def emulate(mine: Annotated[Path, typer.Option("--mine", help="A mine from `minequad mine generate`.")],
            duration: Annotated[float | None, typer.Option(
                "--duration", help="Seconds of wall time (default: until SIGINT/SIGTERM).")] = None,
            robot: Annotated[str, typer.Option("--robot", help="The robot's name.")] = "robot1",
            links: Annotated[Path, typer.Option(
                "--links", help="Folder for the device links (hc05 -> its pseudo-terminal).")] = Path(
                "/tmp/minequad-emulator"),
            bind: Annotated[str, typer.Option("--bind", help="Address the devices listen on.")] = "127.0.0.1",
            mainboard_port: Annotated[int, typer.Option("--mainboard-port", help="MBLink commands (UDP).")
                                      ] = 14999,
            telemetry_port: Annotated[int, typer.Option(
                "--telemetry-port", help="Where MBLink telemetry goes (UDP, at 127.0.0.<_UPST_ADDRESS>).")
                                      ] = 15000,
            os1_port: Annotated[int, typer.Option("--os1-port", help="The OS-1's TCP command port.")] = 7501,
            lidar_port: Annotated[int, typer.Option("--lidar-port", help="Lidar packets to (UDP).")] = 7502,
            imu_port: Annotated[int, typer.Option("--imu-port", help="IMU packets go here (UDP).")] = 7503,
            camera: Annotated[bool, typer.Option(
                "--camera/--no-camera", help="Emulate the ZED Mini and the Boson (pipes of frames).")
                              ] = True,
            config: Annotated[Path | None, typer.Option(
                "--config", "-c", help="Run config YAML for the simulator (sim section).")] = None,
            set_: Annotated[list[str] | None, typer.Option("--set", help="Override a setting (key=value).")
                            ] = None,
            ) -> None:
    """Run a simulated robot in a mine behind its real device protocols on loopback (MBLink mainboard,
    OS-1 over TCP 7501 + UDP 7502/7503, HC-05 on a pty, ZED Mini and Boson as pipes) for `stack run --backend
    hardware --hardware-config configs/hardware-emulated.yaml`; prints one JSON line of what the robot
    did when it stops."""
    import signal
    import threading

    from minequad.backends.hardware.emulator import Emulator, EmulatorPorts
    from minequad.runconfig import load_run_config
    from minequad.stack.robot import sim_backend
    from minequad.worlds import load_mine

    if duration is not None and not duration > 0:
        raise UserError(f"--duration {duration}: must be positive")
    # the simulated pair only: the ZED driver on the other side matches it, as on the robot
    cfg = load_run_config("stack", config, ["sim.stereo.depth=false", *(set_ or [])])
    world = load_mine(mine)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    streams = ["lidar", "imu", "bluetooth", *(["stereo", "thermal"] if camera else [])]
    be = sim_backend(cfg, [robot], world, streams=streams)
    emu = None
    try:
        ports = EmulatorPorts(bind, mainboard_port, telemetry_port, "127.0.0", os1_port, lidar_port, imu_port)
        emu = Emulator(be, robot, ports, hc05_link=links / "hc05", zed_dir=links if camera else None)
        p = emu.ports
        print(f"emulating {robot} in {mine}: mainboard udp {p.bind}:{emu.mainboard.port} (telemetry to "
              f"{p.upstream_net}.<_UPST_ADDRESS>:{p.telemetry}), OS-1 tcp {p.bind}:{emu.os1.tcp_port} -> udp "
              f"{emu.os1.dest}:{p.os1_lidar}/{p.os1_imu}, HC-05 {links / 'hc05'} -> {emu.hc05.path}"
              + (f", ZED {emu.zed.pipe} (calibration {emu.zed.conf})" if emu.zed is not None else "")
              + (f", Boson {emu.boson.fifo} (control {emu.boson.link})" if emu.boson is not None else ""),
              flush=True)
        emu.run(duration, stop)
    finally:
        if emu is not None:
            print(json.dumps(emu.summary()), flush=True)
            emu.close()
        be.close()
