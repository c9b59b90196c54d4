"""High-level tours (eq. 7): 2-opt/Or-opt against the exact Held-Karp optimum."""

import itertools

import networkx as nx
import numpy as np
import pytest

from gdbn.datasets.expert import ExpertPlanner
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.tour import (
    distance_matrix,
    held_karp,
    mission_graph,
    nearest_neighbour_tour,
    solve_tour,
    tour_cost,
    two_opt,
)


def brute_force(cost):
    n = cost.shape[0]
    best = np.inf
    for perm in itertools.permutations(range(1, n)):
        best = min(best, tour_cost(np.array((0, *perm)), cost))
    return best


def is_tour(tour, n):
    return tour[0] == 0 and sorted(tour.tolist()) == list(range(n))


def mission_nodes(n_regions, seed):
    sc = random_scenario(n_regions, 0, seed)
    return np.array([sc.start] + [t.position for t in sc.targets])


def test_two_opt_within_one_percent_of_held_karp_on_average():
    # 20 seeded missions with N = 4..10 regions (5..11 nodes with the start).
    gaps = []
    for k in range(20):
        cost = distance_matrix(mission_nodes(4 + k % 7, seed=100 + k))
        tour = solve_tour(cost)
        assert is_tour(tour, cost.shape[0])
        exact, exact_tour = held_karp(cost)
        assert is_tour(exact_tour, cost.shape[0])
        assert tour_cost(exact_tour, cost) == pytest.approx(exact)
        gap = tour_cost(tour, cost) / exact - 1.0
        assert gap >= -1e-12  # Held-Karp is optimal
        gaps.append(gap)
    assert np.mean(gaps) <= 0.01


@pytest.mark.parametrize("n", [4, 5, 6, 7])
def test_held_karp_matches_brute_force(n):
    rng = np.random.default_rng(n)
    for _ in range(3):
        cost = distance_matrix(rng.uniform(0, 1000, (n, 2)))
        assert held_karp(cost)[0] == pytest.approx(brute_force(cost))


def test_held_karp_on_convex_polygon_is_its_perimeter():
    ang = np.sort(np.random.default_rng(0).uniform(0, 2 * np.pi, 9))
    pts = np.stack([np.cos(ang), np.sin(ang)], 1) * 300.0
    cost = distance_matrix(pts)
    perimeter = tour_cost(np.arange(9), cost)
    assert held_karp(cost)[0] == pytest.approx(perimeter)
    assert tour_cost(solve_tour(cost), cost) == pytest.approx(perimeter)


def test_two_opt_never_worsens_and_keeps_depot():
    rng = np.random.default_rng(1)
    cost = distance_matrix(rng.uniform(0, 1000, (30, 2)))
    start = np.concatenate([[0], rng.permutation(np.arange(1, 30))])
    out = two_opt(start, cost)
    assert is_tour(out, 30)
    assert tour_cost(out, cost) <= tour_cost(start, cost) + 1e-9


def test_nearest_neighbour_tour_is_a_permutation():
    cost = distance_matrix(mission_nodes(12, seed=5))
    tour = nearest_neighbour_tour(cost)
    assert is_tour(tour, 13)
    # each step goes to the nearest unvisited node
    seen = {0}
    for a, b in itertools.pairwise(tour):
        rest = [k for k in range(13) if k not in seen]
        assert cost[a, b] == pytest.approx(min(cost[a, k] for k in rest))
        seen.add(int(b))


def test_tour_cost_is_closed():
    cost = distance_matrix(np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]))
    assert tour_cost(np.array([0, 1, 2]), cost) == pytest.approx(12.0)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_tiny_instances(n):
    cost = distance_matrix(np.arange(2 * n, dtype=float).reshape(n, 2))
    assert solve_tour(cost).tolist() == list(range(n))
    assert held_karp(cost)[1].tolist() == list(range(n))


def test_errors_name_the_parameter():
    with pytest.raises(ValueError, match="cost: expected a square matrix"):
        solve_tour(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="held_karp: n must be <= 16"):
        held_karp(np.zeros((17, 17)))


def test_mission_graph_holds_regions_legs_and_the_tour():
    sc = random_scenario(6, 2, 11)
    planner = ExpertPlanner(sc)
    g = planner.mission_graph(1)
    assert isinstance(g, nx.Graph) and g.number_of_nodes() == 7 and g.number_of_edges() == 21
    pos = nx.get_node_attributes(g, "pos")
    assert pos[0] == tuple(sc.start) and pos[3] == tuple(sc.targets[2].position)
    assert g.nodes[0]["kind"] == "start" and g.nodes[1]["kind"] == "target"
    cost = planner.edge_costs(1)
    dist = distance_matrix(np.array([pos[k] for k in range(7)]))
    for u, v, data in g.edges(data=True):
        assert data["length"] == dist[u, v] and data["cost"] == cost[u, v]
    order = planner.tour(1)
    assert g.graph["order"] == order.tolist()
    legs = sorted((d["leg"], u, v) for u, v, d in g.edges(data=True) if "leg" in d)
    assert [k for k, _, _ in legs] == list(range(7))
    # the legs are the tour: their costs sum to its cost, and they form one Hamiltonian cycle
    assert sum(cost[u, v] for _, u, v in legs) == pytest.approx(tour_cost(order, cost), rel=1e-12)
    cycle = nx.Graph([(u, v) for _, u, v in legs])
    assert nx.is_connected(cycle) and all(d == 2 for _, d in cycle.degree())
    # networkx's own algorithms apply: the MST is a lower bound of the H0 tour's length
    mst = nx.minimum_spanning_tree(g, weight="length").size(weight="length")
    assert mst <= tour_cost(planner.tour(0), dist)


def test_mission_graph_without_a_tour_and_bad_inputs():
    sc = random_scenario(3, 0, 2)
    g = mission_graph(sc)
    assert g.graph["order"] is None
    assert all("leg" not in d and "cost" not in d for _, _, d in g.edges(data=True))
    with pytest.raises(ValueError, match=r"cost: expected shape \(4, 4\)"):
        mission_graph(sc, cost=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="order: expected distinct node ids"):
        mission_graph(sc, order=[1, 0, 2, 3])
    with pytest.raises(ValueError, match="order: expected distinct node ids"):
        mission_graph(sc, order=[0, 1, 1, 9])
