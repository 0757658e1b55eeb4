"""The report manager: merging, ranking and submitting through a real command post on loopback."""

from __future__ import annotations

import numpy as np
import pytest

from minequad.basestation.config import ReportsConfig
from minequad.basestation.reports import (
    Cluster,
    ReportManager,
    Submission,
    choose,
    command_post_submitter,
    merge,
)
from minequad.darpa.client import CommandPostClient
from minequad.darpa.post import CommandPost
from minequad.darpa.server import serve

TRUTH = [("backpack", [10.0, 0.0, 0.0]), ("drill", [30.0, 2.0, 0.0]), ("survivor", [50.0, 0.0, 0.0])]


def cl(robot, i, typ, xyz, p, stamp=0.0, n=5):
    return Cluster(robot, f"{robot}/a{i}", typ, np.asarray(xyz, float), p, stamp, n)


@pytest.fixture
def post():
    clock = {"t": 0.0}
    p = CommandPost(TRUTH, budget=4, duration_s=100.0, clock=lambda: clock["t"])
    server = serve(p, "tok")
    client = CommandPostClient(server.url, "tok")
    yield p, client, clock
    client.close()
    server.close()


def test_merge_joins_robots_on_one_artifact_and_keeps_types_apart():
    cands = merge([cl("robot1", 0, "backpack", [10.5, 0, 0], 0.6),
                   cl("robot2", 0, "backpack", [9.0, 1, 0], 0.5),
                   cl("robot1", 1, "backpack", [10.0, 0.5, 0], 0.3),
                   cl("robot1", 2, "drill", [10, 0, 0], 0.9)],
                  merge_m=4.0)
    assert sorted(c.type for c in cands) == ["backpack", "drill"]
    bp = next(c for c in cands if c.type == "backpack")
    assert len(bp.members) == 3
    # its best member's confidence: two robots seeing one thing with one detector are not independent
    assert bp.confidence == pytest.approx(0.6)
    assert 9.0 < bp.position[0] < 10.5


def test_choose_holds_back_low_confidence_until_the_endgame():
    cfg = ReportsConfig(submit_confidence=0.5, floor_confidence=0.15, endgame_fraction=0.2, pace_slack=0.0)
    cands = merge([cl("robot1", 0, "backpack", [10, 0, 0], 0.7), cl("robot1", 1, "drill", [30, 2, 0], 0.3),
                   cl("robot1", 2, "survivor", [50, 0, 0], 0.1)], 4.0)
    # at 10 % of the run the pace allows 1 of 10 reports: the strong one has it
    assert [c.type for c in choose(cands, [], 10, t=10, run_s=100, cfg=cfg, budget=10)] == ["backpack"]
    assert ([c.type for c in choose(cands, [], 10, t=30, run_s=100, cfg=cfg, budget=10)]
            == ["backpack", "drill"])
    # with 8 of 10 spent by then, the pace holds the doubtful one back until the endgame
    assert [c.type for c in choose(cands, [], 2, t=30, run_s=100, cfg=cfg, budget=10)] == ["backpack"]
    assert ([c.type for c in choose(cands, [], 2, t=85, run_s=100, cfg=cfg, budget=10)]
            == ["backpack", "drill"])
    assert [c.type for c in choose(cands, [], 1, t=85, run_s=100, cfg=cfg)] == ["backpack"]  # budget
    # covered: a scored report within merge_m, a failed one within the scoring radius
    done = [Submission(5, "backpack", np.array([12.0, 0, 0]), 0.7, [], True),
            Submission(5, "drill", np.array([33.0, 2, 0]), 0.3, [], False)]
    assert [c.type for c in choose(cands, done, 10, t=85, run_s=100, cfg=cfg)] == []
    # a single detection is no candidate, unless the operator forces it
    lone = merge([cl("robot1", 3, "survivor", [50, 0, 0], 0.9, n=1)], 4.0)
    assert choose(lone, [], 10, 10, 100, cfg) == []
    assert len(choose(lone, [], 10, 10, 100, cfg, forced={lone[0].key})) == 1
    assert choose(cands, [], 10, 85, 100, cfg, forbidden={cands[0].key})[0].type == "drill"


def test_manager_never_spends_two_reports_on_one_artifact(post):
    p, client, clock = post
    m = ReportManager(command_post_submitter(client), budget=4, run_s=100.0)
    for t, dx in ((5, 0.0), (10, 0.6), (15, -0.8)):  # the same clusters, re-placed by new pose graphs
        clock["t"] = t
        m.update([cl("robot1", 0, "backpack", [10 + dx, 0, 0], 0.8, t),
                  cl("robot2", 4, "backpack", [11 + dx, 1, 0], 0.7, t)], t)
    assert len(m.submissions) == 1 and m.submissions[0].scored and p.score == 1 and p.reports == 1
    # a wrong report is not repeated in place; after it moves beyond the radius it may try again
    clock["t"] = 20
    m.update([cl("robot1", 1, "drill", [20, 2, 0], 0.9, 20)], 20)
    m.update([cl("robot1", 1, "drill", [22, 2, 0], 0.9, 25)], 25)
    assert [s.scored for s in m.submissions] == [True, False]
    m.update([cl("robot1", 1, "drill", [29, 2, 0], 0.9, 30)], 30)
    assert [s.scored for s in m.submissions] == [True, False, True] and p.score == 2
    assert m.summary()["reports_submitted"] == 3 == p.reports


def test_every_cluster_baseline_spends_the_budget_on_duplicates_and_stops_at_it(post):
    p, client, clock = post
    m = ReportManager(command_post_submitter(client), budget=4, run_s=100.0,
                      cfg=ReportsConfig(policy="every_cluster"))
    cls = [cl("robot1", i, "backpack", [10 + 0.1 * i, 0, 0], 0.8, stamp=i) for i in range(5)]
    cls.append(cl("robot2", 9, "survivor", [50, 0, 0], 0.9, stamp=9))
    clock["t"] = 10
    m.update(cls, 10)
    assert p.reports == 4 and p.score == 1  # four reports on one backpack; the survivor never reported
    m.update(cls, 11)
    assert p.reports == 4 and m.left == 0


def test_manager_stops_when_the_command_post_closes(post):
    p, client, clock = post
    m = ReportManager(command_post_submitter(client), budget=4, run_s=100.0)
    clock["t"] = 100.0  # the run is over on the command post
    m.update([cl("robot1", 0, "backpack", [10, 0, 0], 0.9)], 100.0)
    assert m.exhausted and m.submissions == [] and p.reports == 0


def test_a_scored_artifact_is_not_reported_again_when_its_clusters_drift_away(post):
    p, client, clock = post
    m = ReportManager(command_post_submitter(client), budget=4, run_s=100.0)
    clock["t"] = 5
    m.update([cl("robot1", 0, "backpack", [10, 0, 0], 0.8)], 5)
    clock["t"] = 10  # a new pose graph moves it 6 m: still the artifact that scored
    m.update([cl("robot1", 0, "backpack", [16, 0, 0], 0.8)], 10)
    assert p.reports == 1 and p.score == 1


def test_each_phone_heard_is_a_candidate_with_the_signal_models_confidence():
    from minequad.artifacts.confidence import SignalCalibration
    from minequad.basestation.node import clusters_of
    from minequad.basestation.view import RobotView, Snapshot
    from minequad.messages import BluetoothReport, Pose

    sig = SignalCalibration.fit(np.array([-45.0, -50, -55, -58, -62, -66, -70, -75]),
                                np.array([1, 1, 1, 0, 1, 0, 0, 0], float))
    assert sig.probability(-45) > 0.8 > 0.2 > sig.probability(-75)
    pose = Pose(np.array([30.0, 2.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    snap = Snapshot(1.0, {"robot1": RobotView("robot1",
                                              bluetooth=[(BluetoothReport(1.0, "02:00", -48.0, pose),
                                                          b"h")])},
                    [], 5.0)
    assert clusters_of(snap) == []  # without the signal model: the camera's clusters only
    (c,) = clusters_of(snap, sig)
    assert (c.type == "cell_phone" and np.allclose(c.position, [30, 2, 0])
            and c.confidence == sig.probability(-48))


def test_choose_with_several_strong_and_weak_candidates_of_one_type():
    cfg = ReportsConfig(submit_confidence=0.5, floor_confidence=0.15, pace_slack=0.0)
    cands = merge([cl("robot1", i, "drill", [20.0 * i, 0, 0], p)
                   for i, p in enumerate((0.9, 0.6, 0.3, 0.2))], 4.0)
    got = choose(cands, [], 10, t=30, run_s=100, cfg=cfg, budget=10)
    assert [round(c.confidence, 1) for c in got] == [0.9, 0.6, 0.3]  # 3 of 10 by 30 % of the run
