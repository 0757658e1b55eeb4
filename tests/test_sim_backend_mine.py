"""SimBackend in a small generated mine: artifacts in the cameras, Bluetooth, radio, tiles."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # noqa: E402 - before mujoco's first import

import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from minequad.backends.sim import SimBackend, SimBackendConfig  # noqa: E402
from minequad.backends.tiles import tile_render_meshes  # noqa: E402
from minequad.messages import ARTIFACT_CLASSES  # noqa: E402
from minequad.robot.arena import load_mine_arena  # noqa: E402
from minequad.robot.world import RobotSpec, World  # noqa: E402
from minequad.sensors.propagation import TunnelNetwork  # noqa: E402
from minequad.worlds import load_mine  # noqa: E402


@pytest.fixture(scope="module")
def mine_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("mine") / "small"
    cmd = [sys.executable, "-m", "minequad.cli", "mine", "generate", "--length-m", "80", "--seed", "3",
           "--out",
           str(out)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return out


def on_drift(meta: dict, drift: int, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit tangent at arc length ``s`` of a drift's centreline."""
    poly = np.asarray(next(e for e in meta["edges"] if e["id"] == drift)["polyline"], float)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    s = float(np.clip(s, 0.0, cum[-1]))
    p = np.array([np.interp(s, cum, poly[:, k]) for k in range(3)])
    i = min(int(np.searchsorted(cum, s)), len(poly) - 1)
    t = poly[i] - poly[max(i - 1, 0)]
    return p, t / np.linalg.norm(t)


def facing(meta: dict, artifact: dict, back_m: float) -> tuple[float, float, float]:
    """A robot pose on the artifact's drift ``back_m`` before it, looking at it."""
    p, _ = on_drift(meta, artifact["drift"], artifact["s_m"] - back_m)
    d = np.asarray(artifact["position"], float) - p
    return float(p[0]), float(p[1]), float(np.arctan2(d[1], d[0]))


def backend_at(mine_dir: Path, poses: list[tuple[float, float, float]], streams: list[str]) -> SimBackend:
    mine = load_mine(mine_dir)
    arena = load_mine_arena(mine_dir)
    tile_render_meshes(arena.mjcf_root, 20.0)
    specs = [RobotSpec(f"robot{i + 1}", "kinematic", pose=p) for i, p in enumerate(poses)]
    return SimBackend(World(arena, specs), SimBackendConfig().only(streams), mine)


def test_survivor_seen_hot_and_segmented_in_the_mine(mine_dir):
    meta = load_mine(mine_dir).meta
    survivor = next(a for a in meta["artifacts"] if a["type"] == "survivor" and a["placement"] == "floor")
    b = backend_at(mine_dir, [facing(meta, survivor, 3.0)], ["segmentation", "thermal", "stereo", "lidar"])
    got = {s: [] for s in ("segmentation", "thermal", "stereo", "lidar")}
    for s in got:
        b.subscribe("robot1", s, got[s].append)
    b.advance(0.2)
    seg = got["segmentation"][-1]
    mask = seg.instance_id == survivor["id"]
    assert mask.mean() > 0.005
    assert (seg.class_id[mask] == ARTIFACT_CLASSES.index("survivor")).all()
    t = got["thermal"][-1].temperature_c
    assert np.percentile(t, 99.5) > 30.0 and np.median(t) < 14.0
    left = got["stereo"][-1].left
    assert left.mean() > 5  # the headlight lights the tunnel
    scan = got["lidar"][-1]
    assert (scan.ranges > 0).mean() > 0.9  # a tunnel all around: nearly every beam returns
    b.close()


def test_bluetooth_and_radio_in_the_mine(mine_dir):
    meta = load_mine(mine_dir).meta
    phone = next(a for a in meta["artifacts"] if a["type"] == "cell_phone")
    near = facing(meta, phone, 2.0)
    # The drift end farthest from the phone along the tunnels, 2 m inside the drift.
    net = TunnelNetwork(meta)
    ends = [(e["id"], s) for e in meta["edges"] for s in (2.0, e["length_m"] - 2.0)]
    spots = [on_drift(meta, d, s)[0] for d, s in ends]
    far_p = max(spots, key=lambda p: net.path(p, np.asarray(phone["position"])).length_m)
    far = (float(far_p[0]), float(far_p[1]), 0.0)
    assert net.path(far_p, np.asarray(phone["position"])).length_m > 35.0
    b = backend_at(mine_dir, [near, far], ["bluetooth", "link"])
    scans = {r: [] for r in b.robots()}
    links = {r: [] for r in b.robots()}
    for r in b.robots():
        b.subscribe(r, "bluetooth", scans[r].append)
        b.subscribe(r, "link", links[r].append)
    b.advance(10.0)
    heard = [d for s in scans["robot1"] for d in s.devices if d.name == f"phone-{phone['id']}"]
    assert len(heard) >= 3 and all(d.rssi_dbm > b.cfg.bluetooth.sensitivity_dbm - 1 for d in heard)
    assert not any(d.name == f"phone-{phone['id']}" for s in scans["robot2"] for d in s.devices)
    peers = {q.peer for q in links["robot1"]}
    assert peers == {"robot2", "basestation"}
    to_r2 = [q for q in links["robot1"] if q.peer == "robot2"]
    from_r1 = [q for q in links["robot2"] if q.peer == "robot1"]
    assert [q.rssi_dbm for q in to_r2] == [q.rssi_dbm for q in from_r1]  # one reciprocal link
    b.close()


def test_stereo_depth_at_the_network_size_is_the_full_size_depth_downsampled(mine_dir):
    """What a run with artifacts on matches (the network's 336x192): the same rock as full-size SGBM
    resampled the way the network's inputs are, about as much of it, within the stereo error model
    of the smaller image (half the disparity per metre: twice the depth error)."""
    import cv2

    from minequad.sensors.camera import camera_intrinsics
    from minequad.sensors.stereo import add_pixel_noise, stereo_depth

    meta = load_mine(mine_dir).meta
    drift = meta["edges"][0]
    p, t = on_drift(meta, drift["id"], 0.5 * drift["length_m"])
    b = backend_at(mine_dir, [(float(p[0]), float(p[1]), float(np.arctan2(t[1], t[0])))], ["stereo"])
    robot, rig, st = b.world.robot("robot1"), b.rig, b.cfg.stereo
    zl, zr = robot.camera_name("zed_left"), robot.camera_name("zed_right")
    w, h = st.size
    k = camera_intrinsics(b.world.model, zl, w, h)
    rng = np.random.default_rng(0)
    left = add_pixel_noise(rig.rgb(zl, w, h), st.pixel_noise_std, rng)
    right = add_pixel_noise(rig.rgb(zr, w, h), st.pixel_noise_std, rng)
    gt = rig.depth(zl, 336, 192)
    b.close()
    full = cv2.resize(stereo_depth(left, right, k, 0.063, st), (336, 192), interpolation=cv2.INTER_NEAREST)
    half = stereo_depth(left, right, k, 0.063, st.model_copy(update={"depth_size": (336, 192)}))
    assert half.shape == (192, 336)
    both = (full > 0) & (half > 0)
    assert (full > 0).mean() > 0.4 and both.sum() > 0.85 * (full > 0).sum()
    assert abs((half > 0).mean() - (full > 0).mean()) < 0.05
    assert np.median(np.abs(half[both] / full[both] - 1)) < 0.05
    ok = (half > 0) & (gt > 0.3) & (gt < 15.0)
    dz = gt[ok] ** 2 * 0.5 / (k.scaled(336, 192).fx * 0.063)
    err = np.abs(half[ok] - gt[ok])
    assert np.median(err / dz) < 1.0 and (err > 3 * dz).mean() < 0.05


def _walk_past_a_survivor(mine_dir, streams, overrides=()):
    """An ArtifactNode (default config) on a robot with only ``streams``, walked past a survivor, with
    stereo depth at the network's size as a run with artifacts on gets it: (node, meta, artifact, cfg)."""
    from minequad.artifacts.config import ArtifactsConfig
    from minequad.artifacts.evaluate import walk_past
    from minequad.artifacts.node import ArtifactNode
    from minequad.config import load_config
    from minequad.runtime import Bus

    meta = load_mine(mine_dir).meta
    i = next(j for j, a in enumerate(meta["artifacts"]) if a["type"] == "survivor" and "drift" in a)
    cfg = load_config(ArtifactsConfig, None, list(overrides))
    sensors = SimBackendConfig().only(streams)
    sensors.stereo.depth_size = cfg.segmenter.size
    b = SimBackend.from_mine(mine_dir, 1, "kinematic", sensors)
    try:
        node = ArtifactNode(b, "robot1", Bus(), cfg)
        walk_past(mine_dir, [node], b, [i])
    finally:
        b.close()
    return node, meta, i, cfg


def test_artifact_node_reports_with_depth_at_the_network_size(mine_dir):
    """With the stereo depth a run with artifacts on gets, walking past a survivor: a survivor report
    within 5 m of it (the committed network never saw this mine)."""
    from minequad.artifacts.evaluate import node_reports

    node, meta, i, cfg = _walk_past_a_survivor(mine_dir, ["stereo", "thermal", "segmentation"])
    truth = np.asarray(meta["artifacts"][i]["position"], float)
    near = [np.linalg.norm(p - truth) for t, p, _ in node_reports(node) if t == "survivor"]
    assert near and min(near) < 5.0, near
    assert node.variant == "rgb_ir" and "RGB + IR" in node.note
    # each report carries its cluster's evidence and a JPEG of its largest view
    rep = max(node.reports.values(), key=lambda r: r.evidence["detections"])
    assert rep.evidence["detections"] >= 2 and rep.evidence["frames"] >= 1 and "ir_max_c" in rep.evidence
    _, jpeg = node.views[int(rep.id.split("/a")[1])]  # sent with the version that first had this view
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and max(img.shape[:2]) == cfg.thumbnail_px


def test_artifact_node_on_onnxruntime_reports_the_survivor(mine_dir, tmp_path, monkeypatch):
    """The config's runtime switch: the node runs the checkpoint's export on ONNX Runtime (exported on
    first use into the cache), says so, and finds the survivor as the torch path does."""
    from minequad.artifacts.evaluate import node_reports
    from minequad.artifacts.onnx_runtime import OrtSegmenter

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    node, meta, i, _ = _walk_past_a_survivor(mine_dir, ["stereo", "thermal", "segmentation"],
                                             ["segmenter.runtime=onnxruntime"])
    assert isinstance(node.segmenter, OrtSegmenter) and "onnxruntime on CPUExecutionProvider" in node.note
    truth = np.asarray(meta["artifacts"][i]["position"], float)
    near = [np.linalg.norm(p - truth) for t, p, _ in node_reports(node) if t == "survivor"]
    assert near and min(near) < 5.0, near


def test_artifact_node_runs_rgb_only_without_a_thermal_camera(mine_dir):
    node, *_ = _walk_past_a_survivor(mine_dir, ["stereo", "segmentation"])  # no Boson
    assert node.variant == "rgb" and not node.segmenter.uses_ir and "RGB only" in node.note
    assert node.frames > 10  # it segments every frame: no waiting for a thermal image that never comes
    assert all("ir_max_c" not in r.evidence for r in node.reports.values())


def test_render_tiles_keep_the_image(mine_dir):
    mine = load_mine(mine_dir)
    start = mine.meta["start"]
    pose = (start["position"][0], start["position"][1], start["yaw"])
    images = []
    for tile in (0.0, 10.0):
        arena = load_mine_arena(mine_dir)
        n = tile_render_meshes(arena.mjcf_root, tile) if tile else 0
        world = World(arena, [RobotSpec("robot1", "kinematic", pose=pose)])
        cfg = SimBackendConfig().only([])
        cfg.render_range_m = 15.0 if tile else 0.0
        b = SimBackend(world, cfg, mine)
        images.append(b.rig.rgb("robot1/zed_left", 336, 188).astype(float))
        b.close()
        if tile:
            assert n > 8
    # Same picture with the far tiles culled (what is culled is beyond the headlight anyway).
    assert np.abs(images[0] - images[1]).mean() < 2.0


def test_stereo_matches_the_rock_in_the_mine(mine_dir):
    """The generated rock textures carry fine grain: SGBM matches most of the lit rock, within the
    stereo error model, against the rendered ground-truth depth."""
    from minequad.sensors.camera import camera_intrinsics
    from minequad.sensors.stereo import add_pixel_noise, stereo_depth

    meta = load_mine(mine_dir).meta
    drift = meta["edges"][0]
    p, t = on_drift(meta, drift["id"], 0.5 * drift["length_m"])
    b = backend_at(mine_dir, [(float(p[0]), float(p[1]), float(np.arctan2(t[1], t[0])))], ["stereo"])
    robot, model, rig, st = b.world.robot("robot1"), b.world.model, b.rig, b.cfg.stereo
    zl, zr = robot.camera_name("zed_left"), robot.camera_name("zed_right")
    w, h = st.size
    k = camera_intrinsics(model, zl, w, h)
    rng = np.random.default_rng(0)
    left = add_pixel_noise(rig.rgb(zl, w, h), st.pixel_noise_std, rng)
    right = add_pixel_noise(rig.rgb(zr, w, h), st.pixel_noise_std, rng)
    depth = stereo_depth(left, right, k, 0.063, st)
    seg, gt = rig.segmentation(zl, w, h), rig.depth(zl, w, h)
    rock_geom = (model.geom_group == 0) & (model.body_weldid[model.geom_bodyid] == 0)
    rock = (seg >= 0) & rock_geom[np.maximum(seg, 0)] & (gt > 0.3) & (gt < 15.0)
    rock[:, :96] = False  # SGBM's unmatched left band (numDisparities)
    ok = rock & (depth > 0)
    assert rock.mean() > 0.5 and ok.sum() / rock.sum() > 0.5
    dz = gt[ok] ** 2 * 0.5 / (k.fx * 0.063)
    err = np.abs(depth[ok] - gt[ok])
    assert np.median(err / dz) < 1.0
    assert (err > 3 * dz).mean() < 0.05
    b.close()
