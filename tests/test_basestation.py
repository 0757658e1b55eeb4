"""minequad.basestation: the global cloud from keyframe PNGs at their newest poses, artifact placement
with a moved keyframe, acks, the SubT scoring rule, and the CLI (a snapshot to .rrd; bad input)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from minequad.basestation.scoring import score
from minequad.basestation.view import Basestation, downsample_steps, place
from minequad.db.config import DatabaseConfig
from minequad.db.store import Database
from minequad.db.translators import Translators
from minequad.geometry import pose_to_matrix
from minequad.mapping import export
from minequad.mapping.geometry import Projection
from minequad.messages import ArtifactReport, BluetoothReport, Keyframe, Pose, PoseGraph
from minequad.sensors.lidar import LidarConfig, beam_angles

RNG = np.random.default_rng(11)
TR = Translators(DatabaseConfig().features)


def _quat(yaw):
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _graph(stamp, poses):
    ids = np.array(sorted(poses), np.int64)
    arr = np.array([[*poses[i][0], *_quat(poses[i][1])] for i in ids], float)
    edges = np.array([(a, b) for a, b in zip(ids[:-1], ids[1:], strict=True)], np.int64).reshape(-1, 2)
    return PoseGraph(stamp, ids, arr, edges)


class Robot:
    """A robot's own table, whose rows reach the basestation the way a sync delivers them."""

    def __init__(self, name, base):
        self.db = Database(None, name)
        self.name, self.base = name, base

    def write(self, msg, feature=None):
        row = TR.write(self.db, msg, feature)
        new, rejected = self.base.insert([row], source=self.name)
        assert new == 1 and not rejected
        return row


@pytest.fixture
def base_db():
    db = Database(None, "basestation")
    yield db
    db.close()


def test_global_cloud_from_keyframe_pngs_matches_the_direct_transform(base_db):
    robot = Robot("robot1", base_db)
    proj = Projection(*beam_angles(LidarConfig()))
    sent = {0: ([0.0, 0.0, 0.5], 0.0), 1: ([3.0, 0.2, 0.5], 0.2), 2: ([6.0, 1.0, 0.6], 0.5)}
    depths = {}
    for i, (p, yaw) in sent.items():
        d = RNG.uniform(0.8, 30.0, proj.shape)
        d[RNG.random(proj.shape) < 0.2] = 0.0  # no return
        png = export.depth_to_png(d, 1, 2)
        depths[i] = export.png_to_depth(png)
        robot.write(Keyframe(i, float(i), Pose(np.array(p), _quat(yaw)), png))
    # the newest pose graph moves keyframes 0 and 1; keyframe 2 is not in it yet
    newest = {0: ([0.0, 0.0, 0.5], 0.0), 1: ([3.4, -0.3, 0.5], 0.35)}
    robot.write(_graph(1.0, {0: sent[0], 1: sent[1]}))
    robot.write(_graph(2.0, newest))
    base = Basestation(base_db)
    view = base.snapshot().robots["robot1"]
    cloud = base.cloud(view, thin=False)
    expect = []
    dirs = proj.directions[:, ::2]
    for i in range(3):
        p, yaw = newest.get(i, sent[i])
        T = pose_to_matrix(np.array(p), _quat(yaw))
        m = depths[i] > 0
        expect.append((dirs[m] * depths[i][m][:, None]) @ T[:3, :3].T + T[:3, 3])
    assert cloud.shape == np.concatenate(expect).shape
    assert np.allclose(cloud, np.concatenate(expect), atol=1e-6)
    assert base.cloud(view).shape[0] < cloud.shape[0]  # the display cloud is thinned
    assert view.topology.number_of_edges() == 1  # from the newest pose graph


def test_recorded_keyframe_steps_win_over_the_shape_and_edges_keep_their_kind(base_db):
    robot = Robot("robot1", base_db)
    proj = Projection(*beam_angles(LidarConfig()))
    d = RNG.uniform(0.8, 30.0, proj.shape)
    png = export.depth_to_png(d, 2, 130)  # a shape that 2 x 128 would give as well
    assert downsample_steps(proj.shape, export.png_to_depth(png).shape) == (2, 128)
    robot.write(Keyframe(0, 0.0, Pose(np.array([0.0, 0, 0.5]), _quat(0.0)), png, 2, 130))
    robot.write(Keyframe(1, 1.0, Pose(np.array([2.0, 0, 0.5]), _quat(0.0)), export.depth_to_png(d, 1, 2)))
    g = _graph(2.0, {0: ([0.0, 0, 0.5], 0.0), 1: ([2.0, 0, 0.5], 0.0)})
    robot.write(PoseGraph(g.stamp, g.node_ids, g.poses, np.array([[0, 1], [0, 1]]), ("loop", "odom")))
    base = Basestation(base_db)
    view = base.snapshot().robots["robot1"]
    cloud = base.cloud(view, thin=False)
    dd = export.png_to_depth(png)
    m = dd > 0
    first = proj.directions[::2, ::130][m] * dd[m][:, None] + [0.0, 0, 0.5]
    assert np.allclose(cloud[: len(first)], first, atol=1e-6)  # keyframe 0 at the steps it was sent with
    assert len(cloud) == len(first) + np.count_nonzero(export.png_to_depth(export.depth_to_png(d, 1, 2)))
    assert view.topology.edges[0, 1]["kind"] == "loop"  # odometry does not hide the loop closure


def test_downsample_steps():
    assert downsample_steps((64, 1024), (64, 512)) == (1, 2)
    assert downsample_steps((64, 1024), (22, 342)) == (3, 3)
    with pytest.raises(ValueError):
        downsample_steps((64, 1024), (64, 1025))


def test_artifacts_move_with_their_keyframe_and_shown_reports_are_acked(base_db):
    robot = Robot("robot1", base_db)
    png = export.depth_to_png(np.full((64, 1024), 5.0), 1, 2)
    robot.write(Keyframe(1, 1.0, Pose(np.array([2.0, 0.0, 0.5]), _quat(0.0)), png))
    rel = np.array([1.5, -0.5, 0.2])
    art = robot.write(ArtifactReport("robot1/a1", "backpack", rel, 2.0, 0.7, keyframe=1))
    fixed = robot.write(
        ArtifactReport("robot1/a2", "drill", np.array([9.0, 1.0, 0.3]), 2.5, 0.9, keyframe=-1)
    )
    lost = robot.write(ArtifactReport("robot1/a3", "survivor", rel, 2.6, 0.9, keyframe=7))  # pose not here
    phone = robot.write(
        BluetoothReport(3.0, "aa:bb:cc:dd:ee:ff", -70.0, Pose(np.array([4.0, 0, 0.5]), _quat(0)))
    )
    base = Basestation(base_db)
    snap = base.snapshot(3.0)
    pos = {a.report.id: a.position for a in snap.artifacts}
    assert np.allclose(pos["robot1/a1"], [3.5, -0.5, 0.7])  # keyframe pose as sent
    assert np.allclose(pos["robot1/a2"], [9.0, 1.0, 0.3]) and pos["robot1/a3"] is None
    assert base.ack_shown(snap) == 3  # two placed artifacts and the phone
    assert base_db.is_acked(art.hash) and base_db.is_acked(fixed.hash) and base_db.is_acked(phone.hash)
    assert not base_db.is_acked(lost.hash)
    assert base.ack_shown(base.snapshot(3.5)) == 0  # acked once
    # the robot re-optimises its map: keyframe 1 turns by 90 degrees and moves; the report moves with it
    robot.write(_graph(4.0, {1: ([2.5, 1.0, 0.5], np.pi / 2)}))
    snap = base.snapshot(4.0)
    pos = {a.report.id: a.position for a in snap.artifacts}
    assert np.allclose(pos["robot1/a1"], [2.5 + 0.5, 1.0 + 1.5, 0.7])
    assert np.allclose(pos["robot1/a2"], [9.0, 1.0, 0.3])
    T = pose_to_matrix(np.array([2.5, 1.0, 0.5]), _quat(np.pi / 2))
    assert np.allclose(
        place(ArtifactReport("x", "drill", rel, 0.0, 1.0, 3), {3: T}), T[:3, :3] @ rel + T[:3, 3]
    )


def test_subt_scoring_same_type_within_5_m_each_artifact_once():
    truth = [
        ("backpack", np.zeros(3)),
        ("backpack", np.array([20.0, 0, 0])),
        ("drill", np.array([10.0, 0, 0])),
    ]
    reports = [
        ("backpack", np.array([3.0, 4.0, 0.0])),  # exactly 5 m: no (the testbed's distToArtifact < 5)
        ("backpack", np.array([3.0, 3.9, 0.0])),  # 4.92 m: scores artifact 0
        ("backpack", np.array([1.0, 0.0, 0.0])),  # artifact 0 again: no second point
        ("drill", np.array([10.0, 5.1, 0.0])),  # 5.1 m: no
        ("survivor", np.zeros(3)),  # wrong type
        ("backpack", np.array([17.0, 0.0, 0.0])),  # artifact 1
    ]
    m = score(reports, truth, 5.0)
    assert [x.artifact for x in m] == [None, 0, None, None, None, 1]
    assert m[3].distance_m == pytest.approx(5.1) and m[4].distance_m == np.inf
    # a report is judged against the nearest artifact of its type only: once that one has scored, a
    # second artifact within 5 m does not take its place
    m = score(
        [("backpack", np.array([1.0, 0, 0])), ("backpack", np.array([1.5, 0, 0])),
         ("backpack", np.array([3.0, 0, 0]))],
        [("backpack", np.array([0.0, 0, 0])), ("backpack", np.array([4.0, 0, 0]))],
        5.0,
    )
    assert [x.artifact for x in m] == [0, None, 1]


def test_snapshot_scores_placed_reports_against_the_mine(base_db):
    robot = Robot("robot2", base_db)
    robot.write(ArtifactReport("robot2/a1", "drill", np.array([10.5, 0.5, 0.0]), 5.0, 0.9))
    robot.write(ArtifactReport("robot2/a2", "drill", np.array([10.0, 0.0, 0.0]), 6.0, 0.9))
    meta = {"artifacts": [{"id": 0, "type": "drill", "position": [10.0, 0.0, 0.3]}]}
    s = Basestation(base_db, meta).snapshot(7.0).summary()
    assert s["clusters_scoring"] == 1 and s["reports"] == 2 and s["scoring"][0]["id"] == "robot2/a1"


def _cli(*args):
    env = {**os.environ, "COLUMNS": "400"}
    return subprocess.run(
        [sys.executable, "-m", "minequad.cli", *args], capture_output=True, text=True, timeout=120, env=env
    )


def test_basestation_cli_renders_a_database_directory(tmp_path):
    d = tmp_path / "db"
    db = Database(d / "basestation.sqlite", "basestation", synchronous="NORMAL")
    robot = Robot("robot1", db)
    png = export.depth_to_png(RNG.uniform(1.0, 10.0, (64, 1024)), 1, 2)
    robot.write(Keyframe(0, 1.0, Pose(np.array([0.0, 0, 0.5]), _quat(0.0)), png))
    robot.write(ArtifactReport("robot1/a1", "backpack", np.array([1.0, 0, 0]), 2.0, 0.8, keyframe=0))
    art = db.latest("robot1", "artifact", "robot1/a1")
    db.close()
    rrd = tmp_path / "view.rrd"
    r = _cli("basestation", "--db", str(d), "--rrd", str(rrd))
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["robots"]["robot1"]["keyframes"] == 1 and s["acked"] == 1
    assert rrd.stat().st_size > 5_000
    rerun = Path(sys.executable).with_name("rerun")
    assert (
        subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, timeout=60).returncode
        == 0
    )
    db = Database(d / "basestation.sqlite", "basestation")
    assert db.is_acked(art.hash)  # the ack is stored: the robots get it on their next sync
    db.close()
    r = _cli("basestation", "--db", str(tmp_path / "nowhere"), "--rrd", str(rrd))
    assert r.returncode == 2 and "no basestation.sqlite there" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_report_keeps_the_thumbnail_an_older_version_carried(base_db):
    robot = Robot("robot2", base_db)
    at = np.array([10.0, 0.0, 0.0])
    robot.write(ArtifactReport("robot2/a1", "drill", at, 5.0, 0.4, thumbnail=b"jpeg1"))
    robot.write(ArtifactReport("robot2/a1", "drill", np.array([10.2, 0.0, 0.0]), 6.0, 0.6))  # no new view
    base = Basestation(base_db, None)
    (a,) = base.snapshot(7.0).artifacts
    assert a.report.confidence == 0.6 and a.report.thumbnail == b"jpeg1"
    robot.write(ArtifactReport("robot2/a1", "drill", at, 8.0, 0.7, thumbnail=b"jpeg2"))
    robot.write(ArtifactReport("robot2/a1", "drill", np.array([10.2, 0.0, 0.0]), 9.0, 0.8))
    (a,) = base.snapshot(10.0).artifacts
    assert a.report.thumbnail == b"jpeg2"
