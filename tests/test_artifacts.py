"""Artifact detection: ERFNet, geometry, IR registration, localisation, clustering, Bluetooth, checkpoints."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from minequad.artifacts import localize
from minequad.artifacts.bluetooth import StrongestSignal
from minequad.artifacts.cluster import ClusterFilter, Detection
from minequad.artifacts.config import DEFAULT_CHECKPOINT, ClusterConfig, LocalizeConfig, SegmenterConfig
from minequad.artifacts.erfnet import ERFNet, channels
from minequad.artifacts.geometry import (
    backproject,
    optical_to_site,
    project,
    register_thermal,
    site_to_optical,
    vision60_rig,
)
from minequad.artifacts.segment import Segmenter, load_model, normalise, save_checkpoint
from minequad.errors import UserError
from minequad.messages import ARTIFACT_CLASSES, BluetoothDevice, BluetoothScan, CameraIntrinsics, Pose


def test_erfnet_shapes_and_blocks():
    torch.manual_seed(0)
    net = ERFNet(len(ARTIFACT_CLASSES), 4, 0.25).eval()
    with torch.no_grad():
        y = net(torch.randn(2, 4, 64, 96))
    assert y.shape == (2, 6, 64, 96)
    # the paper's layout: 3 downsamplers, 5 + 8 non-bottleneck-1D, dilations 2, 4, 8, 16 twice
    dil = [m.conv3x1_2.dilation[0] for m in net.encoder if hasattr(m, "conv3x1_2")]
    assert dil == [1] * 5 + [2, 4, 8, 16] * 2
    assert channels(1.0) == (16, 64, 128)
    with pytest.raises(ValueError, match="multiples of 8"):
        net(torch.zeros(1, 4, 60, 96))
    with pytest.raises(ValueError, match="expected"):
        net(torch.zeros(1, 3, 64, 96))


def test_backproject_project_round_trip_and_frames():
    k = CameraIntrinsics(640, 360, 300.0, 300.0, 319.5, 179.5)
    p = backproject(np.array([319.5, 619.5]), np.array([179.5, 29.5]), np.array([2.0, 4.0]), k)
    assert np.allclose(p[0], [0, 0, 2])
    assert np.allclose(p[1], [300 / 300 * 4, -150 / 300 * 4, 4])
    u, v, z = project(p, k)
    assert np.allclose(u, [319.5, 619.5]) and np.allclose(v, [179.5, 29.5]) and np.allclose(z, [2, 4])
    # optical z forward is site x, optical x right is site -y, optical y down is site -z
    assert np.allclose(optical_to_site(np.array([1.0, 2.0, 3.0])), [3, -1, -2])
    assert np.allclose(site_to_optical(optical_to_site(np.array([1.0, 2.0, 3.0]))), [1, 2, 3])
    ks = k.scaled(320, 180)
    assert ks.fx == 150 and ks.cx == pytest.approx(159.5)


def test_camera_to_map_and_keyframe_relative():
    rig = vision60_rig()
    # zed_left is 0.405 m ahead, 0.0315 left and 0.1615 below the LiDAR on the trunk
    assert np.allclose(rig.lidar_from_zed[:3, 3], [0.405, 0.0315, -0.1615])
    lidar = Pose.from_xy_yaw(10.0, 5.0, np.pi / 2, z=1.0).matrix()  # facing +y
    p = localize.camera_to_map(np.array([0.0, 0.0, 3.0]), lidar, rig.lidar_from_zed)  # 3 m ahead
    assert np.allclose(p, [10.0 - 0.0315, 5.0 + 0.405 + 3.0, 1.0 - 0.1615])
    kfs = {0: np.eye(4), 1: Pose.from_xy_yaw(10.0, 6.0, np.pi).matrix()}
    assert localize.nearest_keyframe(kfs, p) == 1
    rel = localize.relative_to(kfs[1], p)
    assert np.allclose(kfs[1][:3, :3] @ rel + kfs[1][:3, 3], p)
    assert localize.nearest_keyframe({}, p) == -1


def test_rig_from_a_backends_extrinsics_is_the_mjcf_rig():
    from minequad.artifacts.geometry import Rig
    from minequad.backends.hardware.backend import ExtrinsicsConfig
    from minequad.backends.sim import SimBackend, SimBackendConfig

    ref = vision60_rig()
    b = SimBackend.from_terrain("flat", fidelity="kinematic", config=SimBackendConfig().only([]))
    sim = Rig.from_extrinsics(b.extrinsics("robot1"))
    b.close()
    hw = ExtrinsicsConfig()
    robot = Rig.from_extrinsics({n: getattr(hw, n).pose() for n in ExtrinsicsConfig.model_fields})
    for rig, tol in ((sim, 1e-9), (robot, 2e-4)):
        np.testing.assert_allclose(rig.lidar_from_zed, ref.lidar_from_zed, atol=tol)
        np.testing.assert_allclose(rig.zed_from_boson, ref.zed_from_boson, atol=tol)
    moved = {**{n: getattr(hw, n).pose() for n in ExtrinsicsConfig.model_fields},
             "boson": Pose(np.array([0.455, 0.0, 0.1]))}  # a Boson mounted higher moves the registration
    assert np.allclose(Rig.from_extrinsics(moved).zed_from_boson[:3, 3], [0.0, -0.0315, 0.05])


def test_components_median_depth_and_rejection():
    k = CameraIntrinsics(40, 30, 20.0, 20.0, 19.5, 14.5)
    mask = np.zeros((30, 40), np.uint8)
    depth = np.zeros((30, 40), np.float32)
    mask[10:16, 20:26] = 2  # 36 px backpack, depth 4 m, a few background-bleed pixels at 12 m
    depth[10:16, 20:26] = 4.0
    depth[10, 20:23] = 12.0
    mask[0:3, 0:3] = 5  # 9 px survivor without any depth: no range, no detection
    mask[25, 35] = 1  # 1 px: below min_pixels
    dets = localize.components(mask, depth, k, LocalizeConfig(min_pixels=4))
    assert len(dets) == 1
    d = dets[0]
    assert d.class_id == 2 and d.pixels == 36 and d.depth_pixels == 36
    assert d.point[2] == pytest.approx(4.0)
    assert d.point[0] == pytest.approx((22.5 - 19.5) / 20 * 4.0)
    with pytest.raises(ValueError):
        localize.components(mask, depth[:, :20], k)


def test_pose_buffer_pairs_sweeps_and_interpolates():
    buf = localize.PoseBuffer()
    buf.add_sweep_stamp(0.0)  # stamp first, then the mapper's pose
    buf.add_pose(Pose.from_xy_yaw(0.0, 0.0, 0.0))
    buf.add_pose(Pose.from_xy_yaw(1.0, 0.0, np.pi / 2))  # pose first (mapper subscribed earlier)
    buf.add_sweep_stamp(0.1)
    m = buf.at(0.05, 0.2)
    assert np.allclose(m[:3, 3], [0.5, 0, 0])
    assert Pose.from_matrix(m).yaw == pytest.approx(np.pi / 4)
    assert np.allclose(buf.at(0.25, 0.2)[:3, 3], [1, 0, 0])
    assert buf.at(0.5, 0.2) is None
    buf.add_sweep_stamp(0.2)  # the mapper dropped this sweep
    buf.add_sweep_stamp(0.3)
    buf.add_pose(Pose.from_xy_yaw(3.0, 0.0, 0.0))
    assert list(buf.stamps) == [0.0, 0.1, 0.3]


def test_register_thermal_hand_made_rig():
    """A warm square seen by a Boson 10 cm to the right: it lands where the left camera sees it."""
    kl = CameraIntrinsics(80, 60, 60.0, 60.0, 39.5, 29.5)
    kb = CameraIntrinsics(40, 30, 20.0, 20.0, 19.5, 14.5)
    zed_from_boson = np.eye(4)
    zed_from_boson[:3, 3] = [0.0, -0.1, 0.0]  # site frame: y left, so the Boson is 0.1 m right
    boson_from_zed = np.linalg.inv(zed_from_boson)
    # a warm point 2 m ahead of the left camera's centre: in the Boson it is 0.1 m to the left
    temp = np.full((30, 40), 12.0, np.float32)
    ub = 19.5 + 20.0 * (-0.1 / 2.0)  # = 18.5
    temp[13:17, int(ub) - 1:int(ub) + 2] = 35.0
    depth = np.full((60, 80), 2.0, np.float32)
    reg = register_thermal(depth, kl, temp, kb, boson_from_zed, fallback_m=5.0)  # every depth valid
    assert reg[29, 39] > 30 and reg[29, 39 + 12] < 13
    # without depth the fallback range is used (here far: the parallax is a fraction of a pixel)
    reg_far = register_thermal(np.zeros_like(depth), kl, temp, kb, boson_from_zed, fallback_m=2.0)
    assert np.allclose(reg_far, reg)
    # outside the Boson's narrower view: the background (median) temperature
    wide = CameraIntrinsics(80, 60, 20.0, 20.0, 39.5, 29.5)
    assert register_thermal(depth, wide, temp, kb, boson_from_zed, 5.0)[0, 0] == pytest.approx(12.0)
    with pytest.raises(ValueError):
        register_thermal(depth[:10], kl, temp, kb, boson_from_zed, 5.0)


def test_cluster_merges_same_class_and_confidence():
    f = ClusterFilter(ClusterConfig(distance_m=1.0, window_s=10.0))
    kfs = {0: Pose.from_xy_yaw(5.0, 0.0, 0.0).matrix()}
    rng = np.random.default_rng(0)
    for i in range(9):  # one backpack seen 9 times, ~0.1 m noise, relative to keyframe 0
        f.add(Detection(float(i) * 0.2, 2, 0, np.array([3.0, 0.0, 0.0]) + 0.1 * rng.standard_normal(3)), kfs)
    f.add(Detection(1.0, 2, -1, np.array([20.0, 5.0, 0.0])), kfs)  # an outlier 12 m away: its own cluster
    f.add(Detection(1.1, 1, 0, np.array([3.0, 0.0, 0.0])), kfs)  # another class at the same place
    assert [(c.class_id, len(c.members)) for c in f.clusters] == [(2, 9), (2, 1), (1, 1)]
    big, outlier, other = f.clusters
    assert np.allclose(big.position, [8.0, 0.0, 0.0], atol=0.15)
    assert big.confidence == pytest.approx(0.9) and outlier.confidence == pytest.approx(0.1)
    assert other.confidence == 1.0
    # a detection far outside every window does not lower the others' confidence
    f.add(Detection(100.0, 2, -1, np.array([50.0, 0, 0])), kfs)
    assert big.confidence == pytest.approx(0.9)
    assert {c.index for c in f.changed()} == {0, 1, 2, 3}
    assert f.changed() == []  # nothing new
    kfs[0] = Pose.from_xy_yaw(6.0, 0.0, 0.0).matrix()  # the pose graph moved the keyframe
    f.refresh(kfs)
    assert np.allclose(big.position, [9.0, 0.0, 0.0], atol=0.15)
    assert [c.index for c in f.changed()] == [0, 2]


def test_bluetooth_strongest_rssi_rule():
    bt = StrongestSignal()
    p1, p2, p3 = (Pose.from_xy_yaw(x, 0.0, 0.0) for x in (1.0, 2.0, 3.0))
    scan = lambda t, rssi: BluetoothScan(t, "bluetooth", (BluetoothDevice("aa:bb", rssi, "phone"),))  # noqa: E731
    assert bt.update(scan(0.0, -80.0), None) == []  # no pose yet: nothing to tag it with
    r = bt.update(scan(1.0, -80.0), p1)
    assert len(r) == 1 and r[0].rssi_dbm == -80.0 and r[0].pose is p1
    assert bt.update(scan(2.0, -85.0), p2) == []  # weaker: no report
    r = bt.update(scan(3.0, -70.0), p3)
    assert len(r) == 1 and r[0].stamp == 3.0
    assert np.allclose(bt.estimate("aa:bb"), [3.0, 0, 0])
    assert bt.estimate("cc:dd") is None


def test_checkpoint_round_trip_and_errors(tmp_path):
    torch.manual_seed(0)
    net = ERFNet(len(ARTIFACT_CLASSES), 4, 0.25).eval()
    path = tmp_path / "m.pt"
    save_checkpoint(path, {"rgb_ir": {"model": net, "meta": {"seed": 0}}})
    m, meta = load_model(path)
    assert meta == {"seed": 0}
    x = torch.randn(1, 4, 32, 48)
    with torch.no_grad():
        assert torch.allclose(m(x), net.half().float()(x), atol=1e-3)
    seg = Segmenter(path)
    out = seg.predict(np.zeros((32, 48, 3), np.uint8), np.full((32, 48), 12.0, np.float32))
    assert out.shape == (32, 48) and out.dtype == np.uint8
    with pytest.raises(UserError, match="missing.pt"):
        load_model(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="bad.pt"):
        load_model(bad)
    with pytest.raises(UserError, match="no model 'rgb'"):
        load_model(path, "rgb")
    ck = torch.load(path, weights_only=True)
    ck["models"]["rgb_ir"]["width"] = 0.5  # weights of another width
    torch.save(ck, tmp_path / "wrong.pt")
    with pytest.raises(UserError, match="wrong.pt.*does not fit"):
        load_model(tmp_path / "wrong.pt")
    ck["classes"] = ["background", "dog"]
    torch.save(ck, tmp_path / "classes.pt")
    with pytest.raises(UserError, match="classes"):
        load_model(tmp_path / "classes.pt")


def test_pack_merges_variants(tmp_path):
    from minequad.artifacts.segment import pack

    torch.manual_seed(0)
    save_checkpoint(tmp_path / "a.pt", {"rgb_ir": {"model": ERFNet(6, 4, 0.25), "meta": {"v": "a"}}})
    save_checkpoint(tmp_path / "b.pt", {"rgb": {"model": ERFNet(6, 3, 0.25), "meta": {"v": "b"}}})
    assert pack(tmp_path / "ab.pt", [tmp_path / "a.pt", tmp_path / "b.pt"]) == ["rgb_ir", "rgb"]
    assert load_model(tmp_path / "ab.pt", "rgb")[0].in_channels == 3
    assert load_model(tmp_path / "ab.pt", "rgb_ir")[1] == {"v": "a"}
    assert pack(tmp_path / "r.pt", [tmp_path / "a.pt"],
                {tmp_path / "a.pt": {"rgb_ir": "erfnet"}}) == ["erfnet"]
    assert load_model(tmp_path / "r.pt", "erfnet")[0].in_channels == 4
    (tmp_path / "junk.pt").write_bytes(b"x")
    with pytest.raises(UserError, match="junk.pt"):
        pack(tmp_path / "c.pt", [tmp_path / "junk.pt"])


@pytest.mark.parametrize(("variant", "batch_norms"), [("erfnet_rgb_ir", 3), ("rgb_ir", None)])
def test_segmenter_runs_the_folded_net_equal_to_the_eager_one(variant, batch_norms):
    """The committed networks as the segmenter runs them (ERFNet's batch norms folded; channels_last)
    give the eager network's scores."""
    seg = Segmenter(DEFAULT_CHECKPOINT, variant)
    if batch_norms is not None:  # ERFNet: only the downsamplers' stay (they follow a concat)
        assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in seg.model.modules()) == batch_norms
    eager, _ = load_model(DEFAULT_CHECKPOINT, variant, dev=seg.device)
    w, h = SegmenterConfig().size
    rng = np.random.default_rng(0)  # dark, smooth images with warm and cold patches, two to a batch
    rgb = np.stack([cv2.resize(rng.integers(0, 90, (h // 8, w // 8, 3), dtype=np.uint8), (w, h))
                    for _ in range(2)])
    ir = np.stack([cv2.resize(rng.normal(13.0, 6.0, (h // 8, w // 8)).astype(np.float32), (w, h))
                   for _ in range(2)])
    got = seg.logits(rgb, ir)
    with torch.no_grad():
        ref = eager(torch.from_numpy(normalise(rgb, ir)).to(seg.device))
    assert float((got - ref).abs().max()) < 1e-3
    assert float((got.argmax(1) == ref.argmax(1)).float().mean()) >= 0.999
    assert len(np.unique(seg.predict(rgb, ir))) > 1  # not one class everywhere: the test means something
    if batch_norms is not None:  # ERFNet's decoder needs sizes that halve three times
        with pytest.raises(ValueError, match="multiples of 8"):
            seg.predict(rgb[0, :h - 4], ir[0, :h - 4])


def _reference_clusters(events, cfg):
    """The cluster filter as first written (every detection re-placed on every add): the reference the
    incremental one must equal exactly."""
    clusters, detections = [], []

    def place(d, kfs):
        if d.keyframe < 0 or d.keyframe not in kfs:
            return d.position
        k = kfs[d.keyframe]
        return k[:3, :3] @ d.position + k[:3, 3]

    def refresh(kfs):
        stamps = np.array([d.stamp for d in detections])
        classes = np.array([d.class_id for d in detections])
        for c in clusters:
            pts = np.array([place(m, kfs) for m in c["members"]])
            c["position"] = np.median(pts, axis=0)
            agree = int(np.sum(np.linalg.norm(pts - c["position"], axis=1) <= cfg.distance_m))
            first, last, half = c["members"][0].stamp, c["members"][-1].stamp, cfg.window_s / 2
            win = (classes == c["class"]) & (stamps >= first - half) & (stamps <= last + half)
            c["confidence"] = agree / max(int(win.sum()), 1)

    out = []
    for kind, x, kfs in events:
        if kind == "add":
            detections.append(x)
            p = place(x, kfs)
            best, best_d = None, cfg.distance_m
            for c in clusters:
                if c["class"] == x.class_id and float(np.linalg.norm(c["position"] - p)) <= best_d:
                    best, best_d = c, float(np.linalg.norm(c["position"] - p))
            if best is None:
                best = {"class": x.class_id, "members": [], "position": np.zeros(3)}
                clusters.append(best)
            best["members"].append(x)
        refresh(kfs)
        out.append([(c["class"], len(c["members"]), c["position"].copy(), c["confidence"]) for c in clusters])
    return out


def test_incremental_cluster_filter_equals_re_placing_everything_every_frame():
    """Placements are kept until their keyframe's pose changes: the result is bit-identical to
    re-placing every detection on every add (new pose graphs, late keyframes, map-frame detections)."""
    cfg = ClusterConfig(distance_m=1.5, window_s=30.0)
    rng = np.random.default_rng(3)
    truth = rng.uniform(-20, 20, (6, 3))
    kfs: dict[int, np.ndarray] = {}
    events = []
    for step in range(300):
        if step % 40 == 0:  # a new keyframe
            kfs[len(kfs)] = Pose.from_xy_yaw(*rng.uniform(-10, 10, 2), rng.uniform(-3, 3)).matrix()
        if step % 25 == 10:  # a pose graph: every keyframe moves a little
            kfs = {k: m @ Pose.from_xy_yaw(*rng.normal(0, 0.1, 2), rng.normal(0, 0.01)).matrix()
                   for k, m in kfs.items()}
            events.append(("refresh", None, dict(kfs)))
        a = int(rng.integers(len(truth)))
        kf = int(rng.integers(-1, len(kfs) + 1))  # -1: map frame; len(kfs): a keyframe not known yet
        rel = truth[a] + rng.normal(0, 0.3, 3) if kf < 0 or kf not in kfs else (
            np.linalg.inv(kfs[kf]) @ np.append(truth[a] + rng.normal(0, 0.3, 3), 1.0))[:3]
        events.append(("add", Detection(step * 0.2, a % 3, kf, rel), dict(kfs)))
    ref = _reference_clusters(events, cfg)
    f = ClusterFilter(cfg)
    for (kind, x, k), want in zip(events, ref, strict=True):
        f.add(x, k) if kind == "add" else f.refresh(k)
        got = [(c.class_id, len(c.members), c.position, c.confidence) for c in f.clusters]
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            assert g[:2] == w[:2] and np.array_equal(g[2], w[2]) and g[3] == w[3]


def test_confidence_fit_is_calibrated_on_its_data_and_files_are_checked(tmp_path):
    from minequad.artifacts import confidence

    rng = np.random.default_rng(0)
    rows = []
    for _ in range(400):  # many detections over many frames: an artifact; one or two: often not
        n = int(rng.integers(1, 30))
        ev = {"detections": n, "frames": max(1, n - int(rng.integers(0, 3))), "span_s": n * 0.3,
              "ratio": float(rng.uniform(0.2, 1)), "spread_m": float(rng.uniform(0, 1.5)),
              "pixels_max": float(rng.uniform(10, 800)), "range_min_m": float(rng.uniform(1, 15)),
              "other_classes": float(rng.uniform(0, 0.5))}
        rows.append((ev, "drill", rng.random() < 1 / (1 + np.exp(-(np.log1p(n) - 2.0) * 3))))
    X = np.stack([confidence.features(e, t) for e, t, _ in rows])
    y = np.array([s for *_, s in rows], float)
    cal = confidence.fit(X, y)
    p = np.array([cal.probability(e, t) for e, t, _ in rows])
    assert confidence.brier(p, y) < confidence.brier(np.full(len(y), y.mean()), y)
    for b in confidence.reliability(p, y):  # calibrated in sample: each bin near the diagonal
        assert b["n"] < 20 or abs(b["predicted"] - b["observed"]) < 0.15, b
    assert (cal.probability({"detections": 25, "frames": 24}, "drill")
            > cal.probability({"detections": 1}, "drill"))
    path = tmp_path / "cal.json"
    confidence.save(path, {"rgb_ir": cal})
    back = confidence.Calibration.load(path, "rgb_ir")
    assert np.allclose(back.coef, cal.coef, atol=1e-6)
    with pytest.raises(UserError, match="rgb"):
        confidence.Calibration.load(path, "rgb")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(UserError, match="bad.json"):
        confidence.Calibration.load(tmp_path / "bad.json", "rgb_ir")
    with pytest.raises(ValueError, match="both outcomes"):
        confidence.fit(X[:5], np.zeros(5))
