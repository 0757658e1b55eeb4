"""Layout constraints: listed lengths honoured, drifts never cross, networks connected."""

from __future__ import annotations

from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from minequad.worlds.layout import layout_topology, wavy
from minequad.worlds.network import crossings, find_conflicts
from minequad.worlds.random_mine import grow_mine
from minequad.worlds.topology import read_edgelist

NIOSH = Path(__file__).resolve().parents[1] / "assets" / "mines" / "niosh"


def _check_listed(topo, net):
    built = np.array([d.length_m for d in net.drifts])
    listed = np.array([d.listed_m for d in net.drifts])
    err = built / listed - 1
    assert np.all(err >= -1e-9), "a drift is shorter than listed"
    assert np.mean(err <= 0.10) >= 0.90
    # the same topology: every listed edge once, connected, node 1 and 2 present
    want = {frozenset((e.a, e.b)) for e in topo.edges}
    assert {frozenset((d.a, d.b)) for d in net.drifts} == want
    g = net.graph()
    assert nx.is_connected(g) and set(g.nodes) == set(topo.nodes)
    # polylines start and end at their nodes
    for d in net.drifts:
        assert np.allclose(d.polyline[0], net.nodes[d.a]) and np.allclose(d.polyline[-1], net.nodes[d.b])
    assert crossings(net.drifts) == []
    return err


def test_niosh_ex_layout():
    topo = read_edgelist(NIOSH / "ex_edgelist.csv")
    rng = np.random.default_rng(0)
    widths = {k: float(rng.uniform(4.0, 5.5)) for k in range(len(topo.edges))}
    net, info = layout_topology(topo, rng, widths, wall_m=1.0)
    err = _check_listed(topo, net)
    assert np.percentile(err, 90) <= 0.10
    # tunnel volumes (half widths + 1 m rock) stay apart on every pair of drifts
    assert find_conflicts(net.drifts, 1.0) == [], info
    for d in net.drifts:  # gentle ramps
        assert abs(d.polyline[-1, 2] - d.polyline[0, 2]) / d.length_m < 0.12


@pytest.mark.slow
def test_niosh_sr_layout():
    # SR (71 nodes, 90 drifts, many ~10 m) needs the fold repair and a second start (~20 s CPU)
    topo = read_edgelist(NIOSH / "sr_edgelist.csv")
    rng = np.random.default_rng(0)
    widths = {k: float(rng.uniform(4.0, 5.5)) for k in range(len(topo.edges))}
    net, info = layout_topology(topo, rng, widths, wall_m=1.0)
    err = _check_listed(topo, net)
    assert np.percentile(err, 90) <= 0.10
    assert find_conflicts(net.drifts, 1.0) == [], info


def test_wavy_never_shorter():
    for lobes in (1, 2, 3):
        p = wavy(np.zeros(3), np.array([30.0, 5.0, 1.0]), 40.0, lobes, 1.0)
        ln = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
        assert 40.0 <= ln < 40.0 * 1.001


def test_random_mine_structure():
    rng = np.random.default_rng(5)
    net = grow_mine(1500.0, rng, lambda r: float(r.uniform(4.0, 5.5)), wall_m=1.0)
    g = net.graph()
    total = sum(d.length_m for d in net.drifts)
    assert 1450.0 <= total <= 1600.0
    assert nx.is_connected(g)
    deg = np.array([g.degree(v) for v in g.nodes])
    assert (deg == 3).any() and (deg == 4).any(), "3- and 4-way junctions"
    assert (deg == 1).sum() >= 2, "dead ends (and the staging pad)"
    assert len(nx.cycle_basis(g)) >= 1, "loops"
    assert find_conflicts(net.drifts, 1.0) == [] and crossings(net.drifts) == []
    # curved drifts and ramps
    def turn(d):
        t = np.diff(d.polyline[:, :2], axis=0)
        h = np.unwrap(np.arctan2(t[:, 1], t[:, 0]))
        return np.ptp(h)
    assert any(turn(d) > np.radians(20) for d in net.drifts)
    assert any(abs(d.polyline[-1, 2] - d.polyline[0, 2]) / d.length_m > 0.03 for d in net.drifts)
