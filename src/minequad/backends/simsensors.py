"""The simulator's measurement of each stream: the ``sim`` functions :data:`minequad.backend.SENSORS` names.

A per-robot sensor (tick ``own`` or ``motion``) is ``f(sim, s, t, rng) -> message | None``: ``sim`` the
SimBackend, ``s`` the robot's sensor state (:class:`minequad.backends.sim.RobotSensors`), ``t`` the
world time, ``rng`` the robot's random stream for that sensor; None means nothing to send yet. A
network sensor (tick ``network``) is ``f(sim, t, rng)`` yielding ``(robot index, message)`` in the
order they are delivered. Each is called only when someone subscribed (a network sensor checks
per pair) and its config section is enabled.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from minequad.messages import LinkQuality
from minequad.sensors import bluetooth as bt
from minequad.sensors import radio
from minequad.sensors.camera import camera_intrinsics
from minequad.sensors.imu import ImuModel
from minequad.sensors.lidar import column_stamps, lidar_scan
from minequad.sensors.motion import body_rates, specific_force
from minequad.sensors.propagation import propagation_path
from minequad.sensors.segmentation import segmentation_image
from minequad.sensors.stereo import stereo_frame
from minequad.sensors.t265 import T265Model
from minequad.sensors.thermal import thermal_image
from minequad.sensors.tof import tof_depth

if TYPE_CHECKING:
    from minequad.backends.sim import RobotSensors, SimBackend

Rng = np.random.Generator


def imu(sim: SimBackend, s: RobotSensors, t: float, rng: Rng) -> Any:
    """Gyro and specific force differentiated from the last three IMU site poses of the motion tick."""
    if len(s.imu_hist) < 3:
        return None
    model = s.model("imu", lambda: ImuModel(sim.cfg.imu, rng))
    ts, ps, qs = s.imu_hist.last(3)
    gyro = body_rates(qs[1], qs[2], ts[2] - ts[1])
    return model.measure(t, gyro, specific_force(ts, ps, qs[2]), frame="imu")


def lidar(sim: SimBackend, s: RobotSensors, t: float, rng: Rng) -> Any:
    cfg = sim.cfg.lidar
    lp = s.robot.site_pose("lidar")
    s.lidar_hist.add(t, lp.position, lp.quaternion)
    if cfg.distortion:
        pos, rot = s.lidar_hist.interpolate(column_stamps(t, cfg))
    else:
        pos = np.repeat(lp.position[None], cfg.columns, 0)
        rot = np.repeat(lp.rotation_matrix()[None], cfg.columns, 0)
    return lidar_scan(sim.caster, pos, rot, t, cfg, sim.reflectivity, rng, "lidar", s.index)


def tof(sim: SimBackend, s: RobotSensors, t: float, rng: Rng, kind: str) -> Any:
    p = s.robot.site_pose(kind)
    return tof_depth(sim.caster, p.position, p.rotation_matrix(), t, sim.cfg.tof, sim.reflectivity, rng,
                     kind, s.index)


def tof_left(sim: SimBackend, s: RobotSensors, t: float, rng: Rng) -> Any:
    return tof(sim, s, t, rng, "tof_left")


def tof_right(sim: SimBackend, s: RobotSensors, t: float, rng: Rng) -> Any:
    return tof(sim, s, t, rng, "tof_right")


def odom(sim: SimBackend, s: RobotSensors, t: float, rng: Rng) -> Any:
    model = s.model("odom", lambda: T265Model(sim.cfg.odom, rng))
    return model.update(t, s.robot.site_pose("t265"))


def stereo(sim: SimBackend, s: RobotSensors, t: float, rng: Rng) -> Any:
    cfg, robot = sim.cfg.stereo, s.robot
    w, h = cfg.size
    cam_l, cam_r = robot.camera_name("zed_left"), robot.camera_name("zed_right")
    k = camera_intrinsics(sim.world.model, cam_l, w, h)
    base = float(np.linalg.norm(robot.site_pose("zed_left").position - robot.site_pose("zed_right").position))
    return stereo_frame(t, sim.rig.rgb(cam_l, w, h), sim.rig.rgb(cam_r, w, h), k, base, cfg, rng, "zed_left")


def segmentation(sim: SimBackend, s: RobotSensors, t: float, rng: Rng) -> Any:
    cfg = sim.cfg
    w, h = cfg.stereo.size if cfg.segmentation.camera == "zed_left" else cfg.thermal.size
    ids = sim.rig.segmentation(s.robot.camera_name(cfg.segmentation.camera), w, h)
    return segmentation_image(t, ids, sim.geom_class, sim.geom_instance, cfg.segmentation.camera)


def thermal(sim: SimBackend, s: RobotSensors, t: float, rng: Rng) -> Any:
    cfg = sim.cfg.thermal
    w, h = cfg.size
    cam = s.robot.camera_name("boson")
    ids = sim.rig.segmentation(cam, w, h)
    return thermal_image(t, ids, sim.geom_temperature, camera_intrinsics(sim.world.model, cam, w, h), cfg,
                         rng, "boson")


def bluetooth(sim: SimBackend, s: RobotSensors, t: float, rng: Rng) -> Any:
    here = s.robot.site_pose("imu").position
    phones = []
    for i, pos in sim.phones:
        dist, bends, _ = propagation_path(sim.network, sim.caster.mesh, here, pos, margin_m=0.5)
        phones.append((i, dist, bends))
    return bt.inquiry(t, phones, sim.cfg.bluetooth, rng, "bluetooth")


def links(sim: SimBackend, t: float, rng: Rng) -> Iterator[tuple[int, Any]]:
    """Every radio link a robot at either end subscribed to, between robots and the basestation; both
    ends hear the same measurement (one random draw per pair)."""
    names = sim.robots()
    nodes = [*names, "basestation"]
    for i, a in enumerate(nodes):
        for b in nodes[i + 1:]:
            ia = names.index(a)
            ib = names.index(b) if b in names else -1
            if not (sim.wanted(ia, "link") or (ib >= 0 and sim.wanted(ib, "link"))):
                continue
            dist, bends, _ = propagation_path(sim.network, sim.caster.mesh, sim.node_position(a),
                                              sim.node_position(b))
            q = radio.link_quality(t, b, dist, bends, sim.cfg.radio, rng)
            yield ia, q
            if ib >= 0:
                yield ib, LinkQuality(t, a, q.connected, q.rssi_dbm, q.bandwidth_bps)
