"""The expert's tangent graph as a networkx graph, and its tie-stable shortest path."""

import heapq
import math

import networkx as nx
import numpy as np
import pytest

from gdbn.datasets.expert import ExpertPlanner
from gdbn.datasets.expert.tangent import (
    _tangent_graph_path,
    shortest_tangent_path,
    tangent_graph,
)
from gdbn.datasets.scenario import parse_scenario


def heap_dijkstra(graph):
    """The expert's former hand-written Dijkstra: a heap of (distance, node), strict "<"."""
    best = {0: 0.0}
    prev = {}
    heap = [(0.0, 0)]
    done = set()
    while heap:
        d_u, u = heapq.heappop(heap)
        if u in done:
            continue
        done.add(u)
        if u == 1:
            break
        for v, parallel in graph[u].items():
            for data in parallel.values():
                nd = d_u + data["length"]
                if nd < best.get(v, math.inf):
                    best[v] = nd
                    prev[v] = (u, data)
                    heapq.heappush(heap, (nd, v))
    if 1 not in prev:
        return None
    chain, v = [], 1
    while v != 0:
        u, data = prev[v]
        chain.append((u, v, data))
        v = u
    return chain[::-1]


def test_one_disk_graph_has_positions_lengths_and_the_closed_form_path():
    a, b = np.array([0.0, 0.0]), np.array([300.0, 0.0])
    c, r = np.array([[150.0, 10.0]]), np.array([40.0])
    g = tangent_graph(a, b, c, r)
    assert isinstance(g, nx.MultiGraph)
    pos = nx.get_node_attributes(g, "pos")
    assert pos[0] == (0.0, 0.0) and pos[1] == (300.0, 0.0)
    for k, p in pos.items():
        if g.nodes[k]["circle"] >= 0:  # tangent points lie on their circle
            assert math.hypot(p[0] - 150.0, p[1] - 10.0) == pytest.approx(40.0, rel=1e-12)
    for u, v, data in g.edges(data=True):
        if data["kind"] == "segment":
            assert data["length"] == pytest.approx(math.dist(pos[u], pos[v]), rel=1e-12)
        else:
            assert data["length"] == pytest.approx(40.0 * data["delta"], rel=1e-12)
    assert not g.has_edge(0, 1)  # the straight leg cuts the disk
    # shortest path around one disk: two tangents and the arc between them
    length = sum(d["length"] for _, _, d in shortest_tangent_path(g))
    d_a, d_b = math.dist(a, c[0]), math.dist(b, c[0])
    t_a, t_b = math.sqrt(d_a**2 - 40.0**2), math.sqrt(d_b**2 - 40.0**2)
    angle = math.pi - math.acos(40.0 / d_a) - math.acos(40.0 / d_b)
    angle -= math.atan2(10.0, 150.0) * 2  # the disk sits above the leg: the short side is below
    assert length == pytest.approx(t_a + t_b + 40.0 * angle, rel=1e-9)


def test_clear_leg_is_one_segment_and_separated_ends_have_no_path():
    g = tangent_graph([0.0, 0.0], [100.0, 0.0], [[50.0, 80.0]], [20.0])
    assert [(u, v) for u, v, _ in shortest_tangent_path(g)] == [(0, 1)]
    # a ring of overlapping disks around b: no free path
    ring = [
        [500.0 + 60.0 * math.cos(t), 500.0 + 60.0 * math.sin(t)] for t in np.arange(8) * np.pi / 4
    ]
    g = tangent_graph([0.0, 0.0], [500.0, 500.0], ring, [30.0] * 8)
    assert shortest_tangent_path(g) is None
    assert (
        _tangent_graph_path(np.zeros(2), np.full(2, 500.0), np.array(ring), np.full(8, 30.0), 0.02)
        is None
    )


def test_ties_are_resolved_as_the_former_heap_dijkstra():
    # Mirror-symmetric layouts make both sides of a disk exactly as long (float ties);
    # the path must be the one the expert always flew, not networkx's queue order.
    rng = np.random.default_rng(1)
    ties = cases = 0
    for k in range(200):
        m = int(rng.integers(1, 6))
        r, c = rng.uniform(30, 90, m), rng.uniform(300, 700, (m, 2))
        a, b = np.array([500.0, 100.0]), np.array([500.0, 900.0])
        if k % 2:
            a, b = rng.uniform(100, 900, (2, 2))
        else:
            c[:, 0] = 500.0
        if (np.hypot(*(a - c).T) <= r).any() or (np.hypot(*(b - c).T) <= r).any():
            continue
        g = tangent_graph(a, b, c, r)
        got, want = shortest_tangent_path(g), heap_dijkstra(g)
        cases += 1
        if want is None:
            assert got is None
            continue
        assert [(u, v, d["length"]) for u, v, d in got] == [(u, v, d["length"]) for u, v, d in want]
        pred, _ = nx.dijkstra_predecessor_and_distance(g, 0, weight="length")
        ties += any(len(pred[v]) > 1 for _, v, _ in got)
    assert cases > 150 and ties > 20  # the tie rule was exercised, not just generic layouts


def test_symmetric_leg_keeps_the_side_it_always_took():
    # Pinned before networkx replaced the heap: the symmetric detour goes round the left.
    poly = _tangent_graph_path(
        np.array([500.0, 0.0]),
        np.array([500.0, 800.0]),
        np.array([[500.0, 400.0]]),
        np.array([51.0]),
        0.02,
    )
    np.testing.assert_allclose(poly[len(poly) // 2], [449.0166711, 401.30390748], atol=1e-6)
    g = tangent_graph([500.0, 0.0], [500.0, 800.0], [[500.0, 400.0]], [51.0])
    assert nx.dijkstra_path(g, 0, 1, weight="length") != [
        u for u, _, _ in shortest_tangent_path(g)
    ] + [1]


def test_planner_tangent_path_uses_the_graph():
    sc = parse_scenario(
        {
            "schema": 1,
            "uav": {"start": [500.0, 0.0]},
            "targets": [{"position": [500.0, 800.0]}],
            "jammers": [{"position": [505.0, 400.0], "power_w": 0.5, "radius_m": 50.0}],
        }
    )
    planner = ExpertPlanner(sc)
    a, b = np.array([500.0, 0.0]), np.array([500.0, 800.0])
    poly = planner._tangent_path(a, b, np.arange(1))
    g = tangent_graph(a, b, [[505.0, 400.0]], [50.0 + planner.margin_m])
    length = sum(d["length"] for _, _, d in shortest_tangent_path(g))
    # the chords of the arcs are a little shorter than the arcs (arc_tol_m)
    flown = np.linalg.norm(np.diff(poly, axis=0), axis=1).sum()
    assert length - 0.05 <= flown <= length
    # the planner hands out the same graph for users to look at
    mine = planner.tangent_graph(a, b)
    assert dict(mine.nodes(data="pos")) == dict(g.nodes(data="pos"))
    assert list(mine.edges(keys=True, data=True)) == list(g.edges(keys=True, data=True))
    assert sum(d["length"] for _, _, d in shortest_tangent_path(mine)) == length


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"a": [0.0]}, "a: expected 2 finite"),
        ({"b": [np.nan, 0.0]}, "b: expected 2 finite"),
        ({"radii": [1.0, 2.0]}, "radii: expected one radius per centre"),
        ({"radii": [-1.0]}, "positive finite radii"),
    ],
)
def test_bad_input_names_the_parameter(kwargs, match):
    args = {"a": [0.0, 0.0], "b": [10.0, 0.0], "centers": [[5.0, 5.0]], "radii": [1.0], **kwargs}
    with pytest.raises(ValueError, match=match):
        tangent_graph(**args)
