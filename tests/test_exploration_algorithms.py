"""Exploration algorithms on hand-made inputs: detection, EKF tracks, backtrack suppression, behaviours,
return to base and the state machine (paper Sec. III-A, IV)."""

import functools

import networkx as nx
import numpy as np
import pytest

from minequad.errors import UserError
from minequad.exploration import synthetic as sy
from minequad.exploration import tunnels as tu
from minequad.exploration.behaviour import Explorer, parse_turns
from minequad.exploration.config import BehaviourConfig, TrackingConfig
from minequad.exploration.ekf import BearingTracker, Track
from minequad.exploration.return_to_base import Breadcrumbs, GoToNode, bfs_path, nearest_vertex
from minequad.exploration.state_machine import State, StateMachine
from minequad.geometry import wrap_angle

TH, AREA, WIDTH = 7.0, 150, np.radians(4.0)


@functools.cache
def _sweep(layout: str, x: float, y: float = 0.0, yaw: float = 0.0):
    return sy.sweep(getattr(sy, layout)(), x, y, yaw)


def bearings(layout, x, y=0.0, yaw=0.0):
    _, cands = tu.detect_scan(_sweep(layout, x, y, yaw), TH, AREA, WIDTH)
    return sorted(float(np.degrees(wrap_angle(c.azimuth + yaw))) for c in cands)


def near(got, want, tol=6.0):
    assert len(got) == len(want), (got, want)
    for w in want:  # each wanted bearing has a detection within tol (angles compared across the seam)
        assert min(abs(wrap_angle(np.radians(g - w))) for g in got) < np.radians(tol), (got, want)


def test_straight_drift_gives_ahead_and_behind_with_the_seam_merged():
    got = bearings("straight", 0.0)
    near(got, [-180.0, 0.0])  # behind straddles the azimuth seam (+-pi): one tunnel, not two


def test_seam_merge_joins_components_cut_by_the_image_edges():
    img = np.zeros((10, 40), np.float32)
    img[2:8, :3] = 50.0
    img[2:8, -3:] = 50.0
    az = np.pi - 2 * np.pi * np.arange(40) / 40
    c = tu.detect(img, az, 7.0, 1)
    assert len(c) == 1 and abs(abs(c[0].azimuth) - np.pi) < 0.1 and c[0].area == 36


def test_t_junction_three_branches_x_junction_four():
    near(bearings("tee", 20.0), [-180.0, -90.0, 90.0])
    near(bearings("cross", 20.0), [-180.0, -90.0, 0.0, 90.0])


def test_dead_end_shows_only_the_way_back():
    near(bearings("dead_end", 17.0), [-180.0])


def test_junction_seen_while_turning_keeps_its_world_bearings():
    for yaw in (0.0, np.radians(35.0), np.radians(80.0), np.radians(-120.0)):
        near(bearings("tee", 20.0, 0.0, yaw), [-180.0, -90.0, 90.0])


def test_tracks_survive_a_turn_and_become_frontiers():
    tr = BearingTracker(TrackingConfig())
    ids = None
    new_total = 0
    for k, yaw in enumerate(np.radians(np.linspace(0, 90, 10))):
        _, cands = tu.detect_scan(sy.sweep(sy.tee(), 20.0, 0.0, float(yaw)), TH, AREA, WIDTH)
        up = tr.update(0.1 * k, np.array([wrap_angle(c.azimuth + yaw) for c in cands]))
        new_total += len(up.new_frontiers)
        if ids is None:
            ids = set(tr.tracks)
    assert set(tr.tracks) == ids and len(ids) == 3  # same three tunnels throughout the turn
    assert new_total == 3 and len(tr.frontiers()) == 3


def test_ekf_association_gate_wrap_frontier_threshold_and_deletion():
    p = TrackingConfig(
        init_sigma_deg=20.0,
        meas_sigma_deg=5.0,
        process_sigma_deg_per_sqrt_s=0.0,
        gate_sigmas=3.0,
        frontier_sigma_deg=3.0,
        max_age_s=0.5,
    )
    tr = BearingTracker(p)
    assert tr.frontier_var == pytest.approx(np.radians(3.0) ** 2)  # the config speaks degrees
    tr.update(0.0, np.radians([179.0]))
    assert len(tr.tracks) == 1
    up = tr.update(0.1, np.radians([-179.0]))  # 2 deg away across the seam: same track
    assert up.associated == {0: 0} and len(tr.tracks) == 1
    assert abs(wrap_angle(tr.tracks[0].bearing - np.pi)) < np.radians(2)
    up = tr.update(0.2, np.radians([120.0]))  # far outside the gate: a new track
    assert up.associated[0] == 1 and len(tr.tracks) == 2
    # Frontier: published once, on the update that takes the variance below the threshold.
    news = []
    for k in range(3, 10):
        up = tr.update(0.1 * k, np.radians([180.0, 120.0]))
        news.append([t.id for t in up.new_frontiers])
        var = tr.tracks[0].var
        if news[-1] and 0 in news[-1]:
            assert var < tr.frontier_var
    flat = [i for n in news for i in n]
    assert flat.count(0) == 1 and flat.count(1) == 1
    # Unobserved for longer than max_age_s: deleted.
    tr.update(1.2, np.radians([180.0]))
    assert set(tr.tracks) == {0, 1}  # 0.3 s unseen: kept
    up = tr.update(1.5, np.radians([180.0]))
    assert [t.id for t in up.deleted] == [1] and set(tr.tracks) == {0}


def test_ekf_gate_is_the_bearing_uncertainty():
    p = TrackingConfig(
        init_sigma_deg=10.0, meas_sigma_deg=2.0, process_sigma_deg_per_sqrt_s=0.0, gate_sigmas=2.0
    )
    tr = BearingTracker(p)
    tr.update(0.0, np.array([0.0]))
    for _ in range(20):
        tr.update(0.0, np.array([0.0]))
    s = np.sqrt(tr.tracks[0].var + tr.meas_var)
    up = tr.update(0.0, np.array([2.5 * s]))
    assert up.associated[0] != 0  # outside 2 sigma of a confident track: not this tunnel
    tr2 = BearingTracker(p)
    tr2.update(0.0, np.array([0.0]))
    up = tr2.update(0.0, np.array([np.radians(15.0)]))  # within 2 sigma of a fresh, uncertain track
    assert up.associated[0] == 0


def test_backtrack_suppression_removes_the_way_back_only():
    history = np.column_stack([np.linspace(0, 19.5, 40), np.zeros(40)])  # walked along +x to (20, 0)
    back = tu.backtrack_bearings(history, np.array([20.0, 0.0]), 2.0, 20.0)
    assert len(back) and np.all(np.abs(wrap_angle(back - np.pi)) < 1e-6)
    b = np.radians([-180.0, -90.0, 90.0])
    keep = tu.suppress_backtrack(b, back, np.radians(25.0))
    assert keep.tolist() == [False, True, True]
    # Poses too near are not projected (their bearing is meaningless), nor ones beyond the horizon.
    assert len(tu.backtrack_bearings(history, np.array([19.6, 0.0]), 2.0, 1.0)) == 0


def _track(i, deg, frontier=True):
    return Track(i, float(np.radians(deg)), 1e-4, 0.0, 0.0, frontier=frontier)


def test_turn_queue_pops_on_a_new_tunnel_on_the_right_side():
    ex = Explorer(["L", "R"], BehaviourConfig(start_radius_m=0.0))
    xy = np.zeros(2)
    ahead = _track(0, 0.0)
    d = ex.step(0.0, [ahead], [ahead], 0.0, xy)
    assert ex.current == 0 and abs(d.bearing) < 1e-9
    right = _track(1, -90.0)
    ex.step(0.1, [ahead, right], [right], 0.0, xy)  # a right branch while the next turn is L: ignored
    assert ex.current == 0 and list(ex.queue) == ["L", "R"]
    left = _track(2, 85.0)
    ex.step(0.2, [ahead, right, left], [left], 0.0, xy)
    assert ex.current == 0 and ex.taken == []  # a junction needs both tunnels to persist first
    d = ex.step(0.8, [ahead, right, left], [], 0.0, xy)
    assert ex.current == 2 and ex.taken == ["L"] and list(ex.queue) == ["R"]
    assert abs(d.bearing - np.radians(85.0)) < 1e-9
    # Next turn R is judged against the new tunnel's direction (85 deg): -5 deg is to its right.
    far = np.array([30.0, 30.0])
    new_right = _track(3, -5.0)
    ex.step(0.9, [left, new_right], [new_right], np.radians(85.0), far)
    d = ex.step(1.5, [left, new_right], [], np.radians(85.0), far)
    assert ex.current == 3 and ex.taken == ["L", "R"] and not ex.queue
    # Queue empty: a new branch does not pull it away from its tunnel.
    other = _track(4, 80.0)
    ex.step(2.0, [new_right, other], [other], np.radians(-5.0), far + 20)
    ex.step(3.0, [new_right, other], [], np.radians(-5.0), far + 20)
    assert ex.current == 3


def test_turn_waits_while_the_branch_bends_off_and_not_in_the_staging_area():
    ex = Explorer(["L"], BehaviourConfig(start_radius_m=6.0))
    a, b = _track(0, 0.0), _track(1, 60.0)
    ex.step(0.0, [a, b], [a, b], 0.0, np.zeros(2))  # the open staging area: no decisions
    assert ex.taken == [] and ex.current == 0
    x = np.array([10.0, 0.0])
    cur, right = _track(0, 30.0), _track(2, -60.0)
    ex.step(1.0, [cur, right], [right], 0.0, x, approach=0.0)  # right branch appears; current at +30
    assert ex.taken == []
    cur = _track(0, 50.0)  # walking on, the current tunnel turns out to be the left branch
    ex.step(2.0, [cur, right], [], 0.0, x + [1.0, 0.5], approach=0.0)
    assert ex.taken == ["L"] and ex.current == 0
    far_left = _track(3, 90.0)
    ex.step(3.0, [cur, far_left], [far_left], 0.0, x + [2.0, 1.0], approach=0.0)
    assert ex.taken == ["L"]  # the queue is empty now


def test_junctions_are_recorded_with_the_branch_chosen():
    ex = Explorer(["R"], BehaviourConfig(start_radius_m=0.0))
    a, r, s = _track(0, 0.0), _track(1, -90.0), _track(2, 0.0)
    ex.step(0.0, [a], [a], 0.0, np.zeros(2))
    ex.step(0.1, [a, r], [r], 0.0, np.array([1.0, 0.0]))
    ex.step(0.7, [a, r], [], 0.0, np.array([1.5, 0.0]))
    assert len(ex.junctions) == 1 and ex.junctions[0].action == "R"
    assert abs(ex.junctions[0].chosen + np.pi / 2) < 1e-9
    assert len(ex.junctions[0].branches) == 2
    del s


def test_bend_with_a_spurious_side_region_does_not_pop_the_turn():
    ex = Explorer(["R"], BehaviourConfig(start_radius_m=0.0))
    x = np.array([10.0, 0.0])
    cur = _track(0, 0.0)
    ex.step(0.0, [cur], [cur], 0.0, x, approach=0.0)
    # The drift bends right; a small side region on the left flickers in and out (a new track each time).
    for k in range(12):
        t = 0.1 * (k + 1)
        cur = _track(0, -10.0 * (k + 1) / 2)  # the tunnel ahead sweeps round to -60 deg
        fr = [cur] + ([_track(10 + k, 70.0)] if k % 3 == 0 else [])
        ex.step(t, fr, fr[1:], 0.0, x + [0.1 * k, 0.0], approach=0.0)
    assert ex.taken == [] and list(ex.queue) == ["R"] and ex.current == 0


def test_real_t_junction_pops_the_turn_once_both_branches_persist():
    ex = Explorer(["L"], BehaviourConfig(start_radius_m=0.0))
    x = np.array([10.0, 0.0])
    ahead = _track(0, 0.0)
    ex.step(0.0, [ahead], [ahead], 0.0, x, approach=0.0)
    left, right = _track(1, 90.0), _track(2, -90.0)
    ex.step(0.1, [ahead, left, right], [left, right], 0.0, x, approach=0.0)
    assert ex.taken == []
    for t in (0.3, 0.5):
        ex.step(t, [left, right], [], 0.0, x, approach=0.0)
    assert ex.taken == []  # 0.4 s of both: not yet
    ex.step(0.7, [left, right], [], 0.0, x, approach=0.0)
    assert ex.taken == ["L"] and ex.current == 1 and not ex.queue
    # The branch's track is lost, then re-tracked nearer under a new id: the turn keeps to that side.
    ex.step(0.9, [right], [], 0.0, x + [0.5, 0.0], approach=0.0)
    assert ex.current == 2
    left2 = _track(3, 80.0)
    ex.step(1.1, [right, left2], [left2], 0.0, x + [1.0, 0.0], approach=0.0)
    assert ex.current == 3 and ex.taken == ["L"]


def test_fork_takes_the_outer_branch_on_the_queued_side():
    ex = Explorer(["R"], BehaviourConfig(start_radius_m=0.0))
    x = np.array([10.0, 0.0])
    left, right = _track(0, 35.0), _track(1, -35.0)  # a Y: neither branch past turn_min (40 deg)
    ex.step(0.0, [left, right], [left, right], 0.0, x, approach=0.0)
    ex.step(0.6, [left, right], [], 0.0, x, approach=0.0)
    assert ex.taken == ["R"] and ex.current == 1
    # A lone bend 35 deg to the right is no fork.
    ex = Explorer(["R"], BehaviourConfig(start_radius_m=0.0))
    ex.step(0.0, [right], [right], 0.0, x, approach=0.0)
    ex.step(0.6, [right], [], 0.0, x, approach=0.0)
    assert ex.taken == [] and ex.current == 1


def test_blocked_branch_gives_the_turn_back():
    ex = Explorer(["L", "R"], BehaviourConfig(start_radius_m=0.0, blocked_cycles=3))
    x = np.array([10.0, 0.0])
    ahead, left = _track(0, 0.0), _track(1, 90.0)
    ex.step(0.0, [ahead], [ahead], 0.0, x, approach=0.0)
    ex.step(0.1, [ahead, left], [left], 0.0, x, approach=0.0)
    ex.step(0.7, [ahead, left], [], 0.0, x, approach=0.0)
    assert ex.taken == ["L"] and ex.current == 1
    for _ in range(3):
        ex.planner_status(False)
    d = ex.step(0.8, [ahead, left], [], 0.0, x + [0.5, 0.5], approach=0.0)
    assert 1 in ex.blocked_ids and ex.current == 0 and abs(d.bearing) < 1e-9
    assert ex.taken == [] and list(ex.queue) == ["L", "R"] and "back on the queue" in d.reason
    # The next real junction takes it.
    y = x + [30.0, 0.0]
    left2 = _track(3, 95.0)
    ex.step(5.0, [ahead, left2], [left2], 0.0, y, approach=0.0)
    ex.step(5.6, [ahead, left2], [], 0.0, y, approach=0.0)
    assert ex.taken == ["L"] and ex.current == 3 and list(ex.queue) == ["R"]
    # Blocked well past the junction: the turn stands.
    for _ in range(3):
        ex.planner_status(False)
    ex.step(8.0, [ahead, left2], [], 0.0, y + [0.0, 12.0], approach=0.0)
    assert ex.taken == ["L"] and list(ex.queue) == ["R"]


def test_cost_too_high_marks_untraversable_takes_next_then_returns():
    ex = Explorer([], BehaviourConfig(blocked_cycles=3))
    xy = np.zeros(2)
    a, b = _track(0, 10.0), _track(1, 60.0)
    ex.step(0.0, [a, b], [a, b], 0.0, xy)
    assert ex.current == 0
    for _ in range(3):
        ex.planner_status(False)
    d = ex.step(0.1, [a, b], [], 0.0, xy)
    assert ex.current == 1 and 0 in ex.blocked_ids and not d.exhausted
    # The same tunnel re-tracked under a new id is still the blocked one.
    a2 = _track(5, 12.0)
    ex.step(0.2, [a2, b], [a2], 0.0, xy)
    assert ex.current == 1
    ex.planner_status(True)
    for _ in range(3):
        ex.planner_status(False)
    d = ex.step(0.3, [a2, b], [], 0.0, xy)
    assert d.exhausted and d.reason == "no traversable frontier left"


def test_parse_turns():
    assert parse_turns("L,R,R") == ["L", "R", "R"]
    assert parse_turns(" left, Right ") == ["L", "R"]
    assert parse_turns("") == []
    with pytest.raises(UserError, match="item 2"):
        parse_turns("L,X")


def test_every_state_transition():
    sm = StateMachine(60.0, ["L"])
    assert sm.state is State.START
    assert sm.set_time_limit(0.0, 30.0, in_contact=False)  # in START it is always settable
    assert not sm.resume(0.5)  # nothing to resume
    assert sm.go(1.0) and sm.state is State.EXPLORE and not sm.go(1.1)
    assert not sm.set_turns(["R"])  # the turn spec is set in START only
    assert not sm.set_time_limit(2.0, 10.0, in_contact=False)  # out of contact: unchanged
    assert sm.set_time_limit(2.0, 40.0, in_contact=True) and sm.time_limit == 40.0
    sm.tick(30.0)
    assert sm.state is State.EXPLORE
    assert sm.stop(31.0) and sm.state is State.STOP and not sm.stop(31.5)
    assert sm.estop(32.0) and sm.state is State.ESTOP  # STOP -> ESTOP keeps EXPLORE to resume to
    assert sm.resume(33.0) and sm.state is State.EXPLORE
    sm.tick(41.5)  # elapsed 40.5 s > 40 s
    assert sm.state is State.MOVEBASE and "time limit" in sm.log[-1].reason
    assert sm.estop(42.0) and sm.resume(43.0) and sm.state is State.MOVEBASE
    assert not sm.return_to_base(44.0, "x")
    assert sm.arrived(60.0, 1.2) and sm.state is State.ATBASE
    assert not sm.arrived(61.0, 1.0)
    assert sm.stop(62.0) and sm.resume(63.0) and sm.state is State.ATBASE
    states = [t["state"] for t in sm.history()]
    assert states == [
        "START",
        "START",
        "EXPLORE",
        "EXPLORE",
        "STOP",
        "ESTOP",
        "EXPLORE",
        "MOVEBASE",
        "ESTOP",
        "MOVEBASE",
        "ATBASE",
        "STOP",
        "ATBASE",
    ]
    assert all(t["reason"] for t in sm.history())


def test_no_frontier_left_enters_movebase_before_the_time_limit():
    sm = StateMachine(100.0)
    sm.go(0.0)
    assert sm.return_to_base(5.0, "no traversable frontier left") and sm.state is State.MOVEBASE
    with pytest.raises(ValueError):
        sm.set_time_limit(6.0, -1.0)


def _loop_graph():
    """Keyframes every ~3 m: out along x, round a loop (4..11) and on; 0 is the start."""
    pts = [(0, 0), (3, 0), (6, 0), (9, 0), (12, 0), (15, 3), (15, 6), (12, 9), (9, 9), (6, 6), (6, 3)]
    g = nx.Graph()
    for i, p in enumerate(pts):
        g.add_node(i, position=np.array([*p, 0.0], float))
        if i:
            g.add_edge(i - 1, i)
    g.add_edge(10, 2)  # the loop closure: 10 is next to 2
    return g


def test_bfs_over_a_keyframe_graph_with_a_loop_takes_the_short_way():
    g = _loop_graph()
    assert bfs_path(g, 10, 0) == [10, 2, 1, 0]
    assert bfs_path(g, 7, 0) in ([7, 8, 9, 10, 2, 1, 0], [7, 6, 5, 4, 3, 2, 1, 0])[:1]
    assert nearest_vertex(g, np.array([8.8, 9.3])) == 8
    g.add_node(99, position=np.zeros(3))
    assert bfs_path(g, 99, 0) == []


def test_go_to_node_brings_a_point_robot_back_and_follows_tunnels_near_the_vector():
    g = _loop_graph()
    nav = GoToNode(g, 9, 0, reach_m=1.5, arrive_m=1.0)
    xy = np.array(g.nodes[9]["position"][:2])
    for _ in range(400):
        s = nav.step(xy, np.array([]), np.radians(30))
        if s.arrived:
            break
        xy = xy + 0.2 * np.array([np.cos(s.bearing), np.sin(s.bearing)])
    assert s.arrived and np.hypot(*xy) < 1.0
    nav = GoToNode(g, 3, 0, reach_m=2.0, arrive_m=1.5)
    s = nav.step(np.array([9.0, 0.0]), np.radians([175.0, 90.0]), np.radians(30))
    assert s.follow_tunnel and abs(s.bearing - np.radians(175.0)) < 1e-9
    s = nav.step(np.array([9.0, 0.0]), np.radians([90.0]), np.radians(30))
    assert not s.follow_tunnel and abs(abs(s.bearing) - np.pi) < 1e-6  # turn round: plan straight back


def test_breadcrumb_trail_is_a_chain_back_to_the_start():
    bc = Breadcrumbs(2.0)
    for x in np.linspace(0, 10, 101):
        bc.add(np.array([x, 0.5 * x]))
    g = bc.graph()
    assert nx.is_path(g, list(range(g.number_of_nodes()))) and g.number_of_nodes() >= 5
    assert bfs_path(g, g.number_of_nodes() - 1, 0) == list(range(g.number_of_nodes()))[::-1]
    assert Breadcrumbs(2.0).length_home(np.zeros(2)) is None
    trail = sum(g.edges[e]["length_m"] for e in g.edges)
    assert bc.length_home(bc.points[-1]) == pytest.approx(trail)
    assert bc.length_home(bc.points[-1] + [0.0, 1.0]) == pytest.approx(trail + 1.0)
    assert bc.length_home(np.array([0.5, -0.5])) == pytest.approx(np.hypot(0.5, 0.5))  # near the start


def test_ekf_motion_model_keeps_a_side_branch_one_track_while_walking_past():
    # A branch whose far region is 5 m off to the left, 6 m ahead; the robot walks 12 m at 0.2 m per
    # sweep, past it. Its bearing sweeps from 40 deg to 140 deg: the prediction carries the track along.
    target = np.array([6.0, 5.0])
    p = TrackingConfig(process_sigma_deg_per_sqrt_s=2.0)
    tr = BearingTracker(p)
    prev = None
    for k, x in enumerate(np.arange(0.0, 12.0, 0.2)):
        here = np.array([x, 0.0])
        d = target - here
        z = np.arctan2(d[1], d[0])
        motion = None if prev is None else here - prev
        tr.update(0.1 * k, np.array([z]), depths=np.array([np.hypot(*d)]), motion=motion)
        prev = here
    assert len(tr.tracks) == 1 and tr.tracks[0].hits == 60 and tr.tracks[0].frontier
    assert abs(wrap_angle(tr.tracks[0].bearing - z)) < np.radians(1.0)
    # Without the motion model the estimate lags behind the sweeping bearing.
    tr2 = BearingTracker(p)
    for k, x in enumerate(np.arange(0.0, 12.0, 0.2)):
        d = target - np.array([x, 0.0])
        tr2.update(0.1 * k, np.array([np.arctan2(d[1], d[0])]), depths=np.array([np.hypot(*d)]))
    lag = abs(wrap_angle(tr2.tracks[0].bearing - z)) if 0 in tr2.tracks else np.pi
    assert lag > 3 * abs(wrap_angle(tr.tracks[0].bearing - z))


def _tee_topology():
    """Staging 1 -> 2 (a T at (20, 0)) -> 3 (left, +y) and 4 (right, -y)."""
    g = nx.Graph()
    for n, p in {1: (0, 0), 2: (20, 0), 3: (20, 30), 4: (20, -30)}.items():
        g.add_node(n, position=np.array([*p, 0.0], float))
    for a, b in ((1, 2), (2, 3), (2, 4)):
        pa, pb = g.nodes[a]["position"], g.nodes[b]["position"]
        g.add_edge(a, b, polyline=np.linspace(pa, pb, 31))
    return g


def test_ground_truth_junction_pass_action_compliance_and_branch_scores():
    from minequad.exploration import groundtruth as gt

    g = _tee_topology()
    path = np.vstack(
        [
            np.column_stack([np.arange(0, 20, 0.5), np.zeros(40)]),
            np.column_stack([np.full(40, 20.0), np.arange(0.5, 20.5, 0.5)]),
        ]
    )
    t = np.arange(len(path)) * 0.5
    turn_min = np.radians(BehaviourConfig().turn_min_deg)
    passes = gt.junction_passes(g, t, path, turn_min)
    assert len(passes) == 1
    p = passes[0]
    assert (p["node"], p["came_from"], p["went_to"], p["action"]) == (2, 1, 3, "L")
    assert p["branches_deg"] == {3: 90.0, 4: -90.0}
    assert gt.turn_compliance(passes, ["L"], turn_min) == (1, 1)
    assert gt.turn_compliance(passes, ["R"], turn_min) == (0, 1)
    assert gt.turn_compliance(passes, [], turn_min) == (0, 0)  # no branch straight ahead: nothing asked
    k = p["index"]
    yaw = np.zeros(len(path))
    fr = [[] for _ in path]
    fr[k] = [np.radians(90.0), np.radians(-88.0), np.radians(180.0)]  # the way back is a false positive
    assert gt.branch_matches(g, passes, path, yaw, yaw, fr) == (2, 1, 0)
    fr[k] = [np.radians(90.0)]
    assert gt.branch_matches(g, passes, path, yaw, yaw, fr) == (1, 0, 1)


def test_configs_exploration_yaml_is_the_defaults():
    from pathlib import Path

    from minequad.config import load_config
    from minequad.runconfig import MissionConfig

    yaml = Path(__file__).resolve().parents[1] / "configs" / "exploration.yaml"
    assert load_config(MissionConfig, yaml).model_dump() == MissionConfig().model_dump()


def test_fall_recovery_lies_still_stands_up_retries_and_hands_back():
    from minequad.exploration.config import RecoveryConfig
    from minequad.exploration.recovery import FallRecovery

    rec = FallRecovery(RecoveryConfig(settle_s=1.0, retry_s=4.0, stand_s=2.0))
    assert rec.step(0.0, False).hold is False and not rec.active
    first = rec.step(10.0, True)
    assert first.hold and not first.stand and first.event.startswith("fell (fall 1)")
    assert not rec.step(10.5, True).stand  # settling
    assert rec.step(11.0, True).stand  # then the stand-up
    assert not rec.step(12.0, True).stand and rec.step(15.0, True).stand  # still down: again after retry_s
    assert rec.tries == 2
    up = [rec.step(t, False) for t in (15.5, 16.5, 17.6)]
    assert up[0].hold and up[1].hold and not up[2].hold and up[2].resume and "7.6 s down" in up[2].event
    assert not rec.active and rec.falls == 1
    assert rec.step(20.0, True).event.startswith("fell (fall 2)")
