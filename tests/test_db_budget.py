"""Sync under a byte budget (a radio link's bandwidth x time): rounds stay within it, keep the priority
order across rounds, let newer important rows overtake a backlog, resume after cuts, and repeat
exactly in simulated time; DatabaseNode.add_peer."""

from __future__ import annotations

import random

import pytest

from dbnet import FAST, NODES, channel
from minequad.db import Database, LinkQualityMonitor
from minequad.db import keys as dbkeys
from minequad.db.config import ChannelConfig, DatabaseConfig, LinkConfig
from minequad.db.linkproxy import LinkProxy
from minequad.db.node import DatabaseNode
from minequad.errors import UserError
from minequad.messages import LinkQuality


def backlog(db: Database, n: int, seed: int, size: int = 4000) -> None:
    """``n`` keyframe-like rows (priority 50) with a fixed stamp: the same content, the same hashes."""
    rng = random.Random(seed)
    for i in range(n):
        db.put("keyframe", rng.randbytes(size), key=str(i), priority=50, stamp=float(i))


def test_each_round_moves_at_most_its_budget_plus_one_row_and_the_overshoot_is_paid_back(keys, serve):
    robot, base = Database(None, "robot1"), Database(None, "basestation")
    backlog(robot, 30, 1)
    srv = serve(robot)
    ch = channel(keys, base, "robot1", srv.endpoint)
    budget, one_row = 10_000.0, 4000 + 200  # a row and its request / reply framing
    moved, rounds = [], 0
    while rounds < 100:
        st = ch.step(budget)
        rounds += 1
        moved.append(st.bytes_sent + st.bytes_recv)
        assert moved[-1] <= budget + one_row  # a request starts only while budget is left
        assert sum(moved) <= rounds * budget + one_row  # the overshoot is repaid in the next rounds
        if st.completed:
            break
    assert st.completed and base.hashes() == robot.hashes()
    assert rounds >= sum(moved) / budget - 1 > 10  # it took as many rounds as the bytes need
    assert 0.8 * budget < sum(moved[:-1]) / (rounds - 1) <= budget + one_row / (rounds - 1)
    ch.close()


def test_priority_order_holds_across_budgeted_rounds(keys, serve):
    robot, base = Database(None, "robot1"), Database(None, "basestation")
    rng = random.Random(3)
    for i in range(60):
        robot.put("f", rng.randbytes(rng.choice([200, 3000])), key=str(i), priority=rng.randrange(256))
    srv = serve(robot)
    ch = channel(keys, base, "robot1", srv.endpoint)
    for _ in range(200):
        st = ch.step(5000.0)
        if st.completed:
            break
    assert st.completed
    prios = [robot.get(h).priority for h in sorted(base.hashes(), key=base.seq)]
    assert prios == sorted(prios, reverse=True) and len(prios) == 60
    ch.close()


@pytest.mark.parametrize("preempt", [True, False])
def test_a_new_artifact_overtakes_the_keyframe_backlog(keys, serve, preempt):
    robot, base = Database(None, "robot1"), Database(None, "basestation")
    backlog(robot, 40, 2)
    srv = serve(robot)
    ch = channel(keys, base, "robot1", srv.endpoint, FAST.model_copy(update={"preempt": preempt}))
    for _ in range(3):  # the backlog's round is under way
        assert not ch.step(8000.0).completed
    art = robot.put("artifact", b'{"type": "survivor"}', key="a1", priority=200, stamp=100.0)
    status = robot.put("status", b'{"x": 1}', priority=150, stamp=100.0)
    keyframe = robot.put("keyframe", b"k" * 4000, key="new", priority=50, stamp=100.0)
    rounds = 0
    while art.hash not in base:
        ch.step(8000.0)
        rounds += 1
    left = len(robot.hashes() - base.hashes())
    if preempt:
        assert rounds == 1 and left > 25  # next round, ahead of the old keyframes
    else:
        assert rounds > 10 and left <= 2  # it waited for the whole backlog's round
    for _ in range(100):
        if ch.step(8000.0).completed:
            break
    assert base.hashes() == robot.hashes() and keyframe.hash in base
    if preempt:  # what came after the artifact was written: (priority, write order), as one listing
        order = sorted(base.hashes(), key=base.seq)
        later = order[order.index(art.hash):]
        assert later == sorted(later, key=lambda h: (-robot.get(h).priority, robot.seq(h)))
        assert later[:2] == [art.hash, status.hash] and later[-1] == keyframe.hash
    assert base.peer_since("robot1") == robot.max_seq  # every window in: the cursor moved to the end
    assert ch.step(8000.0).rows_new == 0  # and the next round lists nothing old
    ch.close()


def test_cuts_during_budgeted_rounds_resend_at_most_one_row_each(keys, serve):
    robot, base = Database(None, "robot1"), Database(None, "basestation")
    backlog(robot, 40, 4, size=3000)
    srv = serve(robot)
    with LinkProxy(srv.endpoint) as px:
        px.cut_at(sorted(random.Random(5).sample(range(1000, 120_000), 12)))
        ch = channel(keys, base, "robot1", px.endpoint, ChannelConfig(timeout_s=0.5, retries=1))
        resent, prev = [], 0
        for _ in range(300):
            st = ch.step(7000.0)
            now = srv.counters()["rows_resent"]
            resent.append(now - prev)
            prev = now
            if st.completed:
                break
        assert px.cuts >= 10 and st.completed
        ch.close()
    assert max(resent) <= 1 and base.hashes() == robot.hashes()
    assert all(base.raw(h) == robot.raw(h) for h in robot.hashes())


def _nodes(tmp, keys_dir, run: str, link: LinkConfig):
    nodes = {}
    for n in ("robot1", "basestation"):
        # epoch 0 for both runs, as a simulated mission's stores: a store's epoch is in its rows' bytes
        cfg = DatabaseConfig(node_id=n, path=str(tmp / run / f"{n}.sqlite"), synchronous="NORMAL", link=link,
                             epoch=0)
        k, ring = dbkeys.load(keys_dir / n, n)
        nodes[n] = DatabaseNode(cfg, k, ring).start()
    nodes["basestation"].add_peer("robot1", nodes["robot1"].server.endpoint)
    return nodes


def test_budget_follows_the_radio_in_simulated_time_and_repeats_exactly(tmp_path):
    dbkeys.generate(["robot1", "basestation"], tmp_path / "keys")
    link = LinkConfig(kind="link_quality", up_after=1, down_after=1, up_bandwidth_bps=1e4,
                      down_bandwidth_bps=1e3)
    runs = []
    for run in ("a", "b"):
        nodes = _nodes(tmp_path, tmp_path / "keys", run, link)
        try:
            robot, base = nodes["robot1"], nodes["basestation"]
            backlog(robot.db, 25, 6)
            ch = base.channels["robot1"]
            arrivals, t = [], 0.0
            for k in range(60):
                bps = 80_000.0 if k < 20 else 160_000.0  # 10 kB/s, then 20 kB/s
                base.on_link(LinkQuality(t, "robot1", True, -60.0, bps))
                t += 0.5 if k % 2 else 1.0  # uneven simulated steps
                before = ch.totals.bytes_sent + ch.totals.bytes_recv
                base.tick(t)
                st = base.last["robot1"]
                dt = 0.5 if k % 2 else 1.0
                assert st.budget_bytes is not None and st.budget_bytes <= bps / 8 * dt + 1e-6
                moved = ch.totals.bytes_sent + ch.totals.bytes_recv - before
                assert moved <= bps / 8 * dt + 4300
                arrivals.append(sorted(h.hex() for h in base.db.hashes()))
                if st.completed:
                    break
            assert base.db.hashes() >= robot.db.hashes()
            runs.append(arrivals)
        finally:
            for n in nodes.values():
                n.close()
    assert runs[0] == runs[1]  # same simulated times, same bytes: the same rows in the same rounds
    assert 8 < len(runs[0]) < 40


def test_add_peer_uses_the_nodes_link_config(tmp_path):
    dbkeys.generate(list(NODES), tmp_path / "keys")
    k, ring = dbkeys.load(tmp_path / "keys" / "basestation", "basestation")
    link = LinkConfig(kind="link_quality", up_bandwidth_bps=5e5, down_bandwidth_bps=1e5, up_after=2)
    node = DatabaseNode(DatabaseConfig(path=str(tmp_path / "b.sqlite"), link=link), k, ring)
    try:
        ch = node.add_peer("robot1", "tcp://127.0.0.1:1")
        assert node.channels["robot1"] is ch and ch.cfg == node.cfg.channel
        assert isinstance(ch.monitor, LinkQualityMonitor) and ch.monitor.peer == "robot1"
        assert (ch.monitor.up_bps, ch.monitor.down_bps, ch.monitor.state.up_after) == (5e5, 1e5, 2)
        node.on_link(LinkQuality(0.0, "robot1", True, -60.0, 3e5))
        assert node.budget(ch, 2.0) == pytest.approx(3e5 / 8 * 2)
        assert node.budget(ch, 0.0) == 0.0
        with pytest.raises(ValueError, match="already"):
            node.add_peer("robot1", "tcp://127.0.0.1:2")
        with pytest.raises(UserError, match="robot9"):
            node.add_peer("robot9", "tcp://127.0.0.1:2")
        d = LinkConfig()
        mon = LinkQualityMonitor("robot2", d.up_bandwidth_bps, d.down_bandwidth_bps, d.up_after, d.down_after)
        assert node.add_peer("robot2", "tcp://127.0.0.1:3", monitor=mon).monitor is mon
        capped = node.cfg.model_copy(update={"link": link.model_copy(update={"max_bandwidth_bps": 8e4})})
        node.cfg = capped
        assert node.budget(ch, 1.0) == pytest.approx(1e4)  # the fixed cap under the radio's figure
    finally:
        node.close()


def test_listing_pages_hold_one_priority_and_name_it():
    db = Database(None, "robot1")
    rows = [db.put("f", b"x", key=str(i), priority=p) for i, p in enumerate([50, 200, 50, 150, 200, 50])]
    pages, after = [], None
    while True:
        hashes, last = db.hash_page(0, db.max_seq, after, 2, one_priority=True)
        pages.append({db.cursor(h)[0] for h in hashes})
        if last is None:
            break
        assert {db.cursor(h)[0] for h in hashes} == {last[0]}
        after = last
    assert pages == [{200}, {150}, {50}, {50}]
    assert db.hash_page(0, db.max_seq, None, 10)[0] == [r.hash for r in sorted(
        rows, key=lambda r: (-r.priority, db.seq(r.hash)))]  # without: one page in sync order
