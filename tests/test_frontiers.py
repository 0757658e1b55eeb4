"""Global frontier memory, the choice of the next frontier, the team's rows (exploration beyond the paper)."""

import networkx as nx
import numpy as np
import pytest

from minequad.db.config import DatabaseConfig
from minequad.db.store import Database
from minequad.db.translators import Translators
from minequad.exploration import frontiers as fr
from minequad.exploration.behaviour import Explorer
from minequad.exploration.config import BehaviourConfig, FrontierConfig
from minequad.exploration.ekf import Track
from minequad.exploration.return_to_base import GoToNode
from minequad.exploration.team import TeamLink
from minequad.messages import FrontierSet, Trail

P = FrontierConfig()


def line_graph(n: int, spacing: float = 2.0) -> nx.Graph:
    """Keyframes 0..n-1 along +x: the drift walked from the start."""
    g = nx.Graph()
    for i in range(n):
        g.add_node(i, position=np.array([i * spacing, 0.0, 0.0]))
        if i:
            g.add_edge(i - 1, i)
    fr.edge_lengths(g)
    return g


def arrays(g: nx.Graph) -> tuple[np.ndarray, np.ndarray]:
    ids = np.array(sorted(g.nodes))
    return ids, np.array([g.nodes[i]["position"][:2] for i in ids])


def side_branch(x: float) -> float:
    """Bearing from (x, 0) to a point 15 m down a branch leaving the drift at x=10 toward +y."""
    return float(np.arctan2(15.0, 10.0 - x))


def test_a_branch_not_taken_is_kept_as_seen_from_nearest_the_opening_and_merged_across_tracks():
    mem, cov = fr.FrontierMemory(P), fr.Coverage()
    # walking up to the junction the view sharpens; walking on past it, it would only get worse
    for x in (4.0, 7.0, 10.0, 12.0, 14.0):
        mem.observe(x, np.array([x, 0.0]), [(7, side_branch(x), 20.0, 0.3)], cov)
    (f,) = mem.open()
    assert np.allclose(f.seen_from, [10.0, 0.0]) and np.allclose(f.xy, [10.0, P.lookahead_m])
    assert f.sightings == 5 and f.last_s == 14.0
    # the tracker lost the track and re-tracked the same opening under a new id: the same frontier
    mem.forget_tracks(set())
    new = mem.observe(15.0, np.array([10.5, 0.0]), [(9, np.radians(95.0), 18.0, 0.3)], cov)
    assert new == [] and len(mem.items) == 1
    # a tunnel the other way is another frontier
    mem.observe(16.0, np.array([10.5, 0.0]), [(10, -np.pi / 2, 18.0, 0.3)], cov)
    assert len(mem.open()) == 2


def test_a_tunnel_into_walked_ground_is_no_frontier_and_a_trail_covers_one():
    mem, cov = fr.FrontierMemory(P), fr.Coverage()
    cov.set("robot2", 0, np.array([[0.0, 8.0], [0.0, 12.0]]))  # a teammate walked the drift at x=0
    assert mem.observe(1.0, np.zeros(2), [(1, np.pi / 2, 30.0, 0.2)], cov) == []
    (f,) = mem.observe(2.0, np.zeros(2), [(2, -np.pi / 2, 30.0, 0.2)], cov)
    v = mem.version
    assert mem.close_covered(cov) == [] and f.status == fr.OPEN
    cov.set("robot3", 0, np.array([[0.5, -7.0]]))
    assert mem.close_covered(cov) == [f] and f.status == fr.COVERED and f.closed_by == "robot3"
    assert mem.version > v and mem.open() == []


def test_coverage_stretch_rewritten_replaces_the_older_version():
    cov = fr.Coverage()
    cov.set("r", 0, np.array([[0.0, 0.0]]))
    cov.set("r", 0, np.array([[0.0, 0.0], [5.0, 0.0]]))
    cov.set("r", 1, np.array([[10.0, 0.0]]))
    assert len(cov) == 3
    assert cov.near(np.array([[5.5, 0.0], [20.0, 0.0]]), 1.0).tolist() == [True, False]


def test_choose_takes_the_nearest_over_the_graph_that_still_gets_home_in_time():
    g = line_graph(31)  # 60 m of drift
    ids, pos = arrays(g)
    here = 30  # the robot at x=60, at the dead end
    mk = lambda i, x: fr.Frontier(i, np.array([x, 8.0]), np.pi / 2, np.array([x, 0.0]), 0.0, 0.0)  # noqa: E731
    near_start, middle = mk(0, 4.0), mk(1, 40.0)
    from_here, from_home = fr.graph_lengths(g, here), fr.graph_lengths(g, 0)
    c = fr.choose([near_start, middle], ids, pos, from_here, from_home, 0.0, 1.0, None, P)
    assert c.frontier is middle and c.vertex == 20 and c.distance_m == pytest.approx(20.0 + 8.0)
    assert c.home_m == pytest.approx(40.0 + 8.0)
    # 28 m there at 1 m/s, exploring there, 48 m home at 1 m/s with the margin
    need = 28.0 + P.explore_min_s + 48.0 * P.return_factor + P.return_margin_s
    assert fr.choose([middle], ids, pos, from_here, from_home, 0.0, 1.0, need + 1, P).frontier is middle
    assert fr.choose([middle], ids, pos, from_here, from_home, 0.0, 1.0, need - 1, P) is None
    # a frontier off a part of the graph the robot's vertex does not reach is skipped
    g2 = line_graph(31)
    g2.remove_edge(14, 15)
    c = fr.choose([near_start, middle], ids, pos, fr.graph_lengths(g2, here), fr.graph_lengths(g2, 0), 0.0,
                  1.0, None, P)
    assert c is None  # middle (x=40) is on the robot's side but cut off from home; the other from here


def test_time_home_uses_the_measured_speed_with_a_floor_and_the_margin():
    k, m = P.return_factor, P.return_margin_s
    assert k > 1.0 and m > 0.0
    assert fr.time_home(100.0, 0.8, P) == pytest.approx(100.0 / 0.8 * k + m)
    assert fr.time_home(30.0, 0.0, P) == pytest.approx(30.0 / P.min_speed_mps * k + m)


def test_go_to_node_tells_the_metres_left_along_its_path():
    g = line_graph(6)
    nav = GoToNode(g, 0, 3, 2.5, 2.5)
    assert nav.remaining(np.array([0.0, 1.0])) == pytest.approx(1.0 + 6.0)
    nav.step(np.array([2.5, 0.0]), np.zeros(0), 0.5)  # vertices 1 and 2 within reach: steering for 3
    assert nav.i == 3 and nav.remaining(np.array([2.5, 0.0])) == pytest.approx(3.5)
    assert nav.step(np.array([5.5, 0.0]), np.zeros(0), 0.5).arrived


def tracks(*bearings_deg: float) -> list[Track]:
    return [Track(i, float(np.radians(b)), 1e-4, 0.0, 0.0, frontier=True, depth=20.0)
            for i, b in enumerate(bearings_deg)]


def test_explorer_leaves_a_walked_tunnel_for_a_fresh_one_but_follows_it_when_nothing_else_is_left():
    ex = Explorer([], BehaviourConfig(start_radius_m=0.0))
    t = tracks(0.0, 80.0)
    ex.step(0.0, t[:1], t[:1], 0.0, np.array([10.0, 0.0]), 0.0)
    assert ex.current == 0
    # only the tunnel ahead, walked by a teammate: keep to it (it leads to their frontiers)
    d = ex.step(0.1, t[:1], [], 0.0, np.array([10.0, 0.0]), 0.0, avoid=frozenset({0}))
    assert ex.current == 0 and not d.exhausted
    # a junction: the fresh branch is taken once it has persisted
    ex.step(0.2, t, [t[1]], 0.0, np.array([11.0, 0.0]), 0.0, avoid=frozenset({0}))
    assert ex.current == 0
    d = ex.step(1.0, t, [], 0.0, np.array([11.5, 0.0]), 0.0, avoid=frozenset({0}))
    assert ex.current == 1 and "walked already" in d.reason and d.bearing == pytest.approx(np.radians(80.0))


def test_explorer_resume_heads_for_the_tunnel_nearest_the_frontier_bearing():
    ex = Explorer([], BehaviourConfig(start_radius_m=0.0))
    ex.resume(np.radians(90.0))
    t = tracks(-90.0, 85.0)
    d = ex.step(0.0, t, t, 0.0, np.array([0.0, 0.0]))
    assert ex.current == 1 and d.bearing == pytest.approx(np.radians(85.0))


def test_frontier_and_trail_rows_round_trip_and_teammates_are_read_from_the_database(tmp_path):
    tr = Translators(DatabaseConfig().features)
    fs = FrontierSet(3.0, np.array([0, 1]), np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([0.5, -1.0]),
                     ("open", "covered"), claim=0)
    back = tr.read(tr.write(mate := Database(tmp_path / "r2.sqlite", "robot2"), fs))
    assert back.ids.tolist() == [0, 1] and np.allclose(back.xy, fs.xy) and back.status == fs.status
    assert np.allclose(back.claim_xy(), [1.0, 2.0]) and np.allclose(back.open_xy(), [[1.0, 2.0]])
    tr.write(mate, Trail(1.0, 0, np.array([[0.0, 0.0], [1.0, 0.0]])))
    tr.write(mate, Trail(2.0, 0, np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])))  # the stretch grew
    tr.write(mate, Trail(3.0, 1, np.array([[3.0, 0.0]])))
    mine = Database(tmp_path / "r1.sqlite", "robot1")
    link, cov = TeamLink(mine, "robot1", tr), fr.Coverage()
    assert not link.poll(cov) and link.claims() == []  # nothing has come over the radio yet
    new, rejected = mine.insert(mate.list(), source="robot2")
    assert new == 4 and not rejected
    assert link.poll(cov)
    assert cov.points("robot2").tolist() == [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]
    assert [(m, c.tolist()) for m, c in link.claims()] == [("robot2", [1.0, 2.0])]
    assert not link.poll(cov)  # nothing new
    tr.write(mate, Trail(4.0, 1, np.array([[3.0, 0.0], [4.0, 0.0]])))
    mine.insert(mate.list(), source="robot2")
    assert link.poll(cov) and len(cov.points("robot2")) == 5
    mate.close()
    mine.close()
