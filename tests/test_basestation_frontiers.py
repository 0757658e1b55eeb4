"""minequad.basestation: each robot's global frontier set, its claim and its walked trail in the operator's
view (the newest versions, a bad row skipped), the summary's figures, and the Rerun entities."""

import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from minequad.basestation.render import Recorder
from minequad.basestation.view import Basestation, join_trail
from minequad.db.config import DatabaseConfig
from minequad.db.row import DataType
from minequad.db.store import Database
from minequad.db.translators import Translators
from minequad.geometry import polyline_length
from minequad.messages import FrontierSet, Mode, Pose, RobotState, Trail

TR = Translators(DatabaseConfig().features)
RERUN = Path(sys.executable).with_name("rerun")


class Robot:
    """A robot's own table, whose rows reach the basestation the way a sync delivers them."""

    def __init__(self, name, base):
        self.db = Database(None, name)
        self.name, self.base = name, base

    def send(self, row):
        new, rejected = self.base.insert([row], source=self.name)
        assert new == 1 and not rejected
        return row

    def write(self, msg, feature=None):
        return self.send(TR.write(self.db, msg, feature))


def _frontiers(stamp, ids, xy, status, claim=-1):
    ids = np.asarray(ids, np.int64)
    xy = np.asarray(xy, float).reshape(-1, 2)
    return FrontierSet(stamp, ids, xy, np.zeros(len(ids)), tuple(status), claim)


@pytest.fixture
def base_db(tmp_path):
    db = Database(tmp_path / "basestation.sqlite", "basestation", synchronous="NORMAL")
    yield db
    db.close()


def _explored(base_db):
    """robot1 with two frontier versions (the second claims f7) and two trail stretches, the second
    rewritten once it grew (written before stretch 0 arrived: the view orders by index)."""
    robot = Robot("robot1", base_db)
    robot.write(_frontiers(1.0, [3], [[2.0, 0.0]], ["open"], claim=3))
    robot.write(
        _frontiers(
            5.0,
            [3, 5, 7, 8, 9],
            [[2.0, 0.0], [4.0, 1.0], [10.0, 2.0], [6.0, -3.0], [8.0, 5.0]],
            ["covered", "open", "open", "untraversable", "unreachable"],
            claim=7,
        )
    )
    robot.write(Trail(2.0, 1, np.array([[4.0, 5.0]])))
    robot.write(Trail(3.0, 0, np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])))
    robot.write(Trail(4.0, 1, np.array([[4.0, 5.0], [4.0, 9.0]])))
    robot.write(RobotState(5.0, Pose(np.array([4.0, 9.0, 0.5])), Mode.WALK, False))
    return robot


def test_frontiers_claim_and_trail_are_the_newest_versions(base_db):
    _explored(base_db)
    snap = Basestation(base_db).snapshot(6.0)
    v = snap.robots["robot1"]
    assert v.frontiers is not None and v.frontiers.stamp == 5.0
    assert v.frontiers.ids.tolist() == [3, 5, 7, 8, 9] and v.frontiers.claim == 7
    assert np.allclose(v.frontiers.claim_xy(), [10.0, 2.0])
    assert np.allclose(v.frontiers.open_xy(), [[4.0, 1.0], [10.0, 2.0]])
    # stretch 0, then stretch 1's newest version (stretch 1's first version ended at (4, 5))
    assert np.allclose(v.trail, [[0, 0], [3, 0], [3, 4], [4, 5], [4, 9]])
    s = snap.summary()["robots"]["robot1"]
    assert s["frontiers_open"] == 2 and s["claim"] == 7
    assert s["trail_m"] == round(3 + 4 + np.sqrt(2) + 4, 1) == 12.4


def test_a_robot_without_frontier_rows_has_none_and_an_empty_trail(base_db):
    Robot("robot2", base_db).write(RobotState(1.0, Pose(np.zeros(3)), Mode.SIT, False))
    snap = Basestation(base_db).snapshot(2.0)
    v = snap.robots["robot2"]
    assert v.frontiers is None and v.trail.shape == (0, 2)
    s = snap.summary()["robots"]["robot2"]
    assert (s["frontiers_open"], s["claim"], s["trail_m"]) == (0, None, 0.0)
    assert join_trail([]).shape == (0, 2) and polyline_length(np.zeros((1, 2))) == 0.0


def test_a_corrupt_frontier_or_trail_row_is_logged_and_skipped(base_db, caplog):
    robot = _explored(base_db)
    prio = DatabaseConfig().features["frontier"].priority
    robot.send(robot.db.put("frontier", b'{"stamp": 6.0, "ids": [1', dtype=DataType.JSON, priority=prio))
    robot.send(robot.db.put("trail", b'{"stamp": 6.0, "index": 2}', key="2", dtype=DataType.JSON))
    with caplog.at_level(logging.WARNING, logger="minequad.basestation.view"):
        snap = Basestation(base_db).snapshot(7.0)
    v = snap.robots["robot1"]
    assert v.frontiers is None  # the newest frontier row is the bad one
    assert len(v.trail) == 5  # the bad stretch is left out, the good ones stay
    assert sum("does not decode" in r.getMessage() for r in caplog.records) == 2
    s = snap.summary()["robots"]["robot1"]
    assert (s["frontiers_open"], s["claim"], s["trail_m"]) == (0, None, 12.4)


def test_recorder_logs_frontiers_claim_and_trail(base_db, tmp_path):
    robot = _explored(base_db)
    # robot3: no status yet, so its claim starts at its trail's end
    other = Robot("robot3", base_db)
    other.write(_frontiers(2.0, [1, 2], [[-5.0, 0.0], [-6.0, 2.0]], ["open", "covered"], claim=1))
    other.write(Trail(2.0, 0, np.array([[0.0, 0.0], [-2.0, 0.0]])))
    base = Basestation(base_db)
    rrd = tmp_path / "view.rrd"
    rec = Recorder(rrd)
    rec.snapshot(base.snapshot(6.0), base, clouds=False)
    # the claim is released and every frontier closes: the entities are emptied, not left as they were
    robot.write(_frontiers(8.0, [5, 7], [[4.0, 1.0], [10.0, 2.0]], ["covered", "covered"]))
    rec.snapshot(base.snapshot(8.0), base, clouds=False)
    rec.close()
    printed = subprocess.run(
        [str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=60
    ).stdout
    for space in ("world", "topdown"):
        for name in ("robot1", "robot3"):
            for part in ("frontiers/open", "frontiers/closed", "frontiers/claim", "trail"):
                assert f"/{space}/robots/{name}/{part}" in printed, (space, name, part)

    def logged(entity):  # the archetypes of the chunks logged to ``entity``
        return " ".join(line for line in printed.splitlines() if f"{entity} " in line)

    assert "Arrows3D" in logged("/world/robots/robot3/frontiers/claim")  # from the trail's end
    assert "Arrows2D" in logged("/topdown/robots/robot1/frontiers/claim")
    assert "Clear" in logged("/world/robots/robot1/frontiers/claim")  # released
    assert "Points2D" in logged("/topdown/robots/robot1/frontiers/open")
