"""``minequad sensors``: walk robots through a mine (or a test terrain) and record every sensor to Rerun."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Annotated, Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import typer  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402

from minequad.config import load_config, parse_floats, save_config  # noqa: E402
from minequad.errors import UserError  # noqa: E402
from minequad.messages import ARTIFACT_CLASSES, Mode, Twist  # noqa: E402
from minequad.resources import config_path  # noqa: E402

DEFAULT_CONFIG = config_path("sensors.yaml")


class Recorder:
    """Logs every message of one robot to a Rerun recording, on the simulated-time timeline."""

    def __init__(self, rec: Any, backend: Any, robot: str) -> None:
        self.rec, self.backend, self.robot = rec, backend, robot
        self.counts: Counter[str] = Counter()

    def _at(self, stamp: float) -> None:
        self.rec.set_time("sim_time", duration=float(stamp))

    def __call__(self, stream: str, msg: Any) -> None:
        import rerun as rr

        self.counts[stream] += 1
        self._at(getattr(msg, "stamp", self.backend.clock.now()))
        r = self.robot
        robot = self.backend.world.robot(r)
        if stream == "lidar":
            pose = robot.site_pose("lidar")
            pts = msg.points() @ pose.rotation_matrix().T + pose.position
            inten = msg.intensity[msg.ranges > 0]
            colors = cv2.applyColorMap(np.clip(inten, 0, 255).astype(np.uint8)[:, None], cv2.COLORMAP_TURBO)
            self.rec.log(f"world/{r}/lidar", rr.Points3D(pts, colors=colors[:, 0, ::-1], radii=0.02))
            self.rec.log(f"{r}/lidar/range_image", rr.DepthImage(msg.ranges, meter=1.0))
        elif stream == "imu":
            self.rec.log(f"{r}/imu/gyro", rr.Scalars(msg.angular_velocity))
            self.rec.log(f"{r}/imu/accel", rr.Scalars(msg.linear_acceleration))
        elif stream in ("tof_left", "tof_right"):
            self.rec.log(f"{r}/{stream}", rr.DepthImage(msg.depth, meter=1.0))
        elif stream == "odom":
            self.rec.log(f"{r}/odom/position", rr.Scalars(msg.pose.position))
            self.rec.log(f"{r}/odom/yaw", rr.Scalars(msg.pose.yaw))
        elif stream == "stereo":
            self.rec.log(f"{r}/stereo/left", rr.Image(msg.left).compress(jpeg_quality=85))
            self.rec.log(f"{r}/stereo/right", rr.Image(msg.right).compress(jpeg_quality=85))
            self.rec.log(f"{r}/stereo/depth", rr.DepthImage(msg.depth, meter=1.0))
        elif stream == "thermal":
            t = np.clip((msg.temperature_c - 5.0) / 40.0 * 255, 0, 255).astype(np.uint8)
            self.rec.log(f"{r}/thermal", rr.Image(cv2.applyColorMap(t, cv2.COLORMAP_INFERNO)[:, :, ::-1]))
        elif stream == "segmentation":
            self.rec.log(f"{r}/segmentation", rr.SegmentationImage(msg.class_id))
        elif stream == "bluetooth":
            for dev in msg.devices:
                self.rec.log(f"{r}/bluetooth/{dev.name}", rr.Scalars(dev.rssi_dbm))
        elif stream == "link":
            self.rec.log(f"{r}/link/{msg.peer}/rssi_dbm", rr.Scalars(msg.rssi_dbm))
            self.rec.log(f"{r}/link/{msg.peer}/bandwidth_mbps", rr.Scalars(msg.bandwidth_bps / 1e6))


def command(
    rrd: Annotated[Path, typer.Option("--rrd", help="Rerun recording to write.")],
    mine: Annotated[Path | None, typer.Option("--mine", help="Mine directory to walk.")] = None,
    terrain: Annotated[str | None, typer.Option("--terrain", help="Or a test terrain: flat, ...")] = None,
    duration: Annotated[float, typer.Option("--duration", help="Simulated seconds.")] = 10.0,
    twist: Annotated[str, typer.Option("--twist", help="Body twist vx,vy,wz every robot walks with.")]
    = "0.6,0,0.1",
    robots: Annotated[int, typer.Option("--robots", help="Number of robots.")] = 1,
    fidelity: Annotated[str, typer.Option("--fidelity", help="kinematic or dynamic.")] = "kinematic",
    config: Annotated[Path, typer.Option("--config", help="Sensor config YAML.")] = DEFAULT_CONFIG,
    overrides: Annotated[list[str] | None, typer.Option("--set", help="Override key.sub=value (repeatable).")]
    = None,
) -> None:
    """Walk robots and record every sensor stream to a Rerun file."""
    from minequad.backend import STREAMS
    from minequad.backends.sim import SimBackend, SimBackendConfig
    from minequad.viz import open_recording

    if (mine is None) == (terrain is None):
        raise UserError("give exactly one of --mine DIR or --terrain NAME")
    if not duration > 0:
        raise UserError(f"--duration {duration}: must be positive")
    if robots < 1:
        raise UserError(f"--robots {robots}: need at least one robot")
    if fidelity not in ("kinematic", "dynamic"):
        raise UserError(f"--fidelity {fidelity!r}: choose kinematic or dynamic")
    tw = Twist(*parse_floats(twist, 3, "--twist", "vx,vy,wz"))
    cfg = load_config(SimBackendConfig, config, overrides)
    if mine is not None:
        if not (Path(mine) / "mine.json").is_file():
            raise UserError(f"--mine {mine}: no mine.json there (make one with `minequad mine generate`)")
        backend = SimBackend.from_mine(mine, robots, fidelity, cfg)
    else:
        backend = SimBackend.from_terrain(terrain, robots, fidelity, cfg)
    save_config(cfg, Path(rrd).parent, Path(rrd).stem + ".sensors.yaml")

    import rerun as rr

    rec = open_recording("minequad_sensors", rrd)
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if mine is not None:
        rec.log("world/mine", rr.Mesh3D(vertex_positions=backend.caster.vertices,
                                        triangle_indices=backend.caster.faces,
                                        albedo_factor=[0.45, 0.42, 0.38]), static=True)
    classes = [rr.AnnotationInfo(id=i, label=n) for i, n in enumerate(ARTIFACT_CLASSES)]
    recorders = {}
    for r in backend.robots():
        rec.log(f"{r}/segmentation", rr.AnnotationContext(classes), static=True)
        recorders[r] = Recorder(rec, backend, r)
        for s in STREAMS:
            if cfg.stream_config(s).enabled:
                backend.subscribe(r, s, lambda m, s=s, rc=recorders[r]: rc(s, m))
        backend.set_mode(r, Mode.WALK)
        backend.send_twist(r, tw)
    console = Console()
    t0 = time.perf_counter()
    path: dict[str, list[np.ndarray]] = {r: [] for r in backend.robots()}
    steps = int(np.ceil(duration / 0.1))
    with Progress(*Progress.get_default_columns(), console=console, transient=True) as bar:
        task = bar.add_task("simulating", total=steps)
        for k in range(1, steps + 1):
            t = min(k * 0.1, duration)
            backend.advance(t)
            rec.set_time("sim_time", duration=t)
            for r in backend.robots():
                st = backend.state(r)
                path[r].append(st.pose.position)
                rec.log(f"world/{r}/path", rr.LineStrips3D([np.array(path[r])], radii=0.03))
                rec.log(f"world/{r}/body", rr.Transform3D(translation=st.pose.position,
                                                          quaternion=st.pose.quaternion[[1, 2, 3, 0]]))
            bar.advance(task)
    backend.close()
    wall = time.perf_counter() - t0
    for r, rc in recorders.items():
        counts = ", ".join(f"{s} {n}" for s, n in sorted(rc.counts.items()))
        fell = " (fell)" if backend.state(r).fallen else ""
        console.print(f"{r}{fell}: {counts}")
    console.print(f"{duration:.1f} s simulated in {wall:.1f} s; recording {rrd}")
