"""IMU, T265, Bluetooth and radio models: noise statistics, drift scale, path loss."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from minequad.messages import Pose
from minequad.sensors import bluetooth, radio
from minequad.sensors.imu import ImuConfig, ImuModel
from minequad.sensors.motion import PoseHistory, body_rates, specific_force
from minequad.sensors.propagation import TunnelNetwork, count_bends, propagation_path
from minequad.sensors.raycast import MeshScene
from minequad.sensors.t265 import T265Config, T265Model


def test_finite_difference_kinematics():
    dt = 0.005
    # Turning at 0.5 rad/s about z while accelerating at 2 m/s^2 along world x.
    ts = np.array([1.0, 1.0 + dt, 1.0 + 2 * dt])
    yaw = 0.5 * ts
    q = np.stack([np.cos(yaw / 2), 0 * ts, 0 * ts, np.sin(yaw / 2)], 1)
    p = np.stack([ts**2, 0 * ts, 0 * ts], 1)
    np.testing.assert_allclose(body_rates(q[1], q[2], dt), [0, 0, 0.5], atol=1e-9)
    f = specific_force(ts, p, q[2])
    c, s = np.cos(yaw[2]), np.sin(yaw[2])
    np.testing.assert_allclose(f, [2 * c, -2 * s, 9.81], atol=1e-6)
    uneven = np.array([1.0, 1.004, 1.01])  # a dynamic world samples on its physics grid
    f = specific_force(uneven, np.stack([uneven**2, 0 * uneven, 0 * uneven], 1), [1.0, 0, 0, 0])
    np.testing.assert_allclose(f, [2.0, 0, 9.81], atol=1e-6)


def test_pose_history_interpolation():
    h = PoseHistory()
    h.add(0.0, [0, 0, 0], [1, 0, 0, 0])
    h.add(1.0, [2, 0, 0], [np.cos(0.5), 0, 0, np.sin(0.5)])  # yaw 1 rad
    pos, rot = h.interpolate(np.array([0.25, 0.5, 2.0]))
    np.testing.assert_allclose(pos[:, 0], [0.5, 1.0, 2.0])
    np.testing.assert_allclose(np.arctan2(rot[:, 1, 0], rot[:, 0, 0]), [0.25, 0.5, 1.0], atol=1e-12)
    with pytest.raises(ValueError):
        h.add(0.5, [0, 0, 0], [1, 0, 0, 0])


def test_imu_noise_statistics_match_settings():
    cfg = ImuConfig(gyro_bias_walk=0.0, accel_bias_walk=0.0)
    m = ImuModel(cfg, np.random.default_rng(7))
    n = 20_000
    g = np.zeros((n, 3))
    a = np.zeros((n, 3))
    for i in range(n):
        msg = m.measure(i / cfg.rate_hz, np.zeros(3), np.array([0, 0, 9.81]))
        g[i], a[i] = msg.angular_velocity, msg.linear_acceleration
    np.testing.assert_allclose(g.std(0), cfg.gyro_noise_density * np.sqrt(cfg.rate_hz), rtol=0.03)
    np.testing.assert_allclose(a.std(0), cfg.accel_noise_density * np.sqrt(cfg.rate_hz), rtol=0.03)
    np.testing.assert_allclose(g.mean(0), m.gyro_bias, atol=5 * g.std(0).max() / np.sqrt(n))
    np.testing.assert_allclose(a.mean(0) - [0, 0, 9.81], m.accel_bias, atol=5 * a.std(0).max() / np.sqrt(n))
    # Bias random walk: the spread of the bias after T seconds is walk * sqrt(T) over many IMUs.
    cfg = ImuConfig(gyro_bias_std=0.0, gyro_bias_walk=1e-3)
    finals = []
    for seed in range(200):
        m = ImuModel(cfg, np.random.default_rng(seed))
        for i in range(400):  # 2 s
            m.measure(i / cfg.rate_hz, np.zeros(3), np.zeros(3))
        finals.append(m.gyro_bias)
    assert np.std(finals) == pytest.approx(1e-3 * np.sqrt(2.0), rel=0.1)


def walk_straight(model: T265Model, distance: float, speed: float = 1.0, rate: float = 20.0):
    n = int(distance / speed * rate)
    out = None
    for i in range(n + 1):
        t = i / rate
        out = model.update(t, Pose(np.array([speed * t, 0.0, 0.0])))
    return out


def test_t265_drift_is_about_one_percent_of_distance():
    errs = []
    for seed in range(20):  # fed at 20 Hz: the drift model is per metre and per second, not per sample
        odom = walk_straight(T265Model(T265Config(jump_rate_hz=0.0), np.random.default_rng(seed)), 100.0)
        errs.append(np.linalg.norm(odom.pose.position - [100.0, 0, 0]))
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert 0.5 < rms < 2.0, rms  # metres after 100 m: 0.5-2 %
    exact = walk_straight(T265Model(T265Config(noise=False), np.random.default_rng(0)), 10.0)
    np.testing.assert_allclose(exact.pose.position, [10, 0, 0], atol=1e-9)
    np.testing.assert_allclose(exact.linear_velocity, [1, 0, 0], atol=1e-9)


def l_mine(leg: float = 60.0) -> dict:
    """Two straight tunnels meeting at a right angle at node b, plus a long straight c-d."""
    return {
        "nodes": [{"id": "a", "position": [0, 0, 0]}, {"id": "b", "position": [leg, 0, 0]},
                  {"id": "c", "position": [leg, leg, 0]}, {"id": "d", "position": [leg, 500, 0]}],
        "edges": [{"from": "a", "to": "b", "polyline": [[0, 0, 0], [leg / 2, 0, 0], [leg, 0, 0]]},
                  {"from": "b", "to": "c", "polyline": [[leg, 0, 0], [leg, leg, 0]]},
                  {"from": "c", "to": "d", "polyline": [[leg, leg, 0], [leg, 500, 0]]}],
    }


def l_rock(leg: float = 60.0, w: float = 4.0) -> MeshScene:
    """Solid rock around the L: two boxes filling the inside and outside of the corner."""
    inner = trimesh.creation.box((leg - w, leg - w, 10), trimesh.transformations.translation_matrix(
        [(leg - w) / 2, (leg + w) / 2, 0]))
    return MeshScene(inner.vertices, inner.faces)


def test_tunnel_path_and_bends():
    net = TunnelNetwork(l_mine())
    p = net.path(np.array([10.0, 1.0, 0]), np.array([59.0, 40.0, 0]))
    assert p.length_m == pytest.approx(50 + 40 + 1, abs=1.5)
    assert p.bends == pytest.approx(1.0, abs=0.1)
    same = net.path(np.array([5.0, 0, 0]), np.array([45.0, 0, 0]))
    assert same.length_m == pytest.approx(40.0) and same.bends == pytest.approx(0.0)
    # A smooth quarter circle counts as one bend too.
    arc = np.stack([30 * np.cos(np.linspace(0, np.pi / 2, 50)), 30 * np.sin(np.linspace(0, np.pi / 2, 50)),
                    np.zeros(50)], 1)
    assert count_bends(arc) == pytest.approx(1.0, abs=0.1)


def test_link_lost_around_corners_and_past_range():
    cfg = radio.RadioConfig()
    net = TunnelNetwork(l_mine())
    rock = l_rock()
    base = np.array([2.0, 0, 0])

    def link(b):
        d, bends, los = propagation_path(net, rock, base, np.asarray(b, float))
        return radio.link_quality(0.0, "basestation", d, bends, cfg, None), los

    near, los = link([40, 0, 0])
    assert los and near.connected and near.bandwidth_bps == cfg.bandwidth_cap_bps
    straight, _ = link([60, 0, 0])  # 58 m down the straight tunnel: still fine
    corner, los = link([60, 40, 0])  # ~98 m along the tunnel, one bend, no line of sight
    assert straight.connected and not los and not corner.connected
    # The same tunnel distance without the bend still connects: the bend did it.
    d, bends, _ = propagation_path(net, rock, base, np.array([60.0, 40, 0]))
    assert bends == pytest.approx(1.0, abs=0.1)
    assert radio.link_quality(0, "x", d, 0.0, cfg, None).connected
    # Past range in a straight line.
    far = radio.link_quality(0.0, "x", 400.0, 0.0, cfg, None)
    assert not far.connected and far.bandwidth_bps == 0.0
    # Monotone in distance and bends.
    r = [radio.rssi_dbm(x, 0, cfg, None) for x in (5, 20, 80, 200)]
    assert all(np.diff(r) < 0)
    assert radio.rssi_dbm(50, 1, cfg, None) < radio.rssi_dbm(50, 0, cfg, None)


def test_bluetooth_rssi_falls_with_distance_and_bends():
    cfg = bluetooth.BluetoothConfig()
    r = [bluetooth.rssi_dbm(d, 0, cfg, None) for d in (1, 5, 10, 20)]
    assert all(np.diff(r) < 0)
    assert bluetooth.rssi_dbm(10, 1, cfg, None) == pytest.approx(r[2] - cfg.bend_loss_db)
    rng = np.random.default_rng(0)
    # Discovery only above sensitivity: near phones heard (mostly), far or around a bend not.
    heard = [len(bluetooth.inquiry(0.0, [(3, 5.0, 0.0)], cfg, rng).devices) for _ in range(200)]
    assert 0.8 < np.mean(heard) <= 1.0
    far = bluetooth.inquiry(0.0, [(3, 60.0, 0.0), (4, 15.0, 1.0)], cfg, rng)
    assert far.devices == ()
    scan = bluetooth.inquiry(1.0, [(3, 5.0, 0.0)], cfg, None)
    assert scan.devices[0].mac == bluetooth.phone_mac(3) and scan.devices[0].rssi_dbm < -40
    # Noise spread matches the shadowing setting.
    vals = [bluetooth.rssi_dbm(10, 0, cfg, rng) for _ in range(4000)]
    assert np.std(vals) == pytest.approx(cfg.shadowing_std_db, rel=0.08)


def test_t265_rare_jumps_flagged():
    cfg = T265Config(jump_rate_hz=0.5, jump_std_m=0.5)
    model = T265Model(cfg, np.random.default_rng(4))
    out = [model.update(i / 200, Pose(np.array([0.5 * i / 200, 0.0, 0.0]))) for i in range(200 * 20)]
    low = [i for i, o in enumerate(out) if o.confidence < 3]
    assert 3 <= len(low) <= 25  # ~10 jumps in 20 s at 0.5 Hz
    steps = np.linalg.norm(np.diff([o.pose.position for o in out], axis=0), axis=1)
    big = np.flatnonzero(steps > 0.05)
    assert set(big + 1) <= set(low)  # every jump in position is reported with low confidence
