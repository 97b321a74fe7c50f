"""The maths of MODEL.md 4-5: diffusion, beliefs and entropies."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from sb3_satgraph.world import model
from sb3_satgraph.world.graph import DIRECTIONS, LatticeGraph
from sb3_satgraph.world.maps import cluttered_map

from .conftest import make_world, random_valid_action


def test_entropy_in_bits():
    beliefs = np.array([[0.5, 0.5, 0, 0], [0.25] * 4, [1, 0, 0, 0], [0, 0, 0, 0]])
    assert np.allclose(model.belief_entropy(beliefs), [1.0, 2.0, 0.0, 0.0])


def test_diffusion_stays_in_unit_interval_and_obeys_the_maximum_principle(rng):
    graph = LatticeGraph(cluttered_map(12, 0.2, rng), 1.0)
    for _ in range(50):
        h = rng.random(graph.num_nodes) * (rng.random(graph.num_nodes) < 0.5)
        out = model.diffuse_search_map(h.copy(), graph.mean_adjacency, 0.7)
        assert ((out >= 0) & (out <= 1)).all()
        assert (out >= h - 1e-15).all()  # never lowers a node
        nbr_max = np.array(
            [max([h[k]] + [h[b] for b in graph.neighbors[k] if b >= 0]) for k in range(len(h))]
        )
        assert (out <= nbr_max + 1e-15).all()  # never above its highest neighbour


def test_diffusion_value_matches_hand_computation():
    graph = LatticeGraph(np.zeros((3, 3), dtype=bool), 1.0)
    h = np.ones(9)
    centre = graph.node_of_cell[1, 1]
    h[centre] = 0.0
    out = model.diffuse_search_map(h, graph.mean_adjacency, 0.7)
    assert np.isclose(out[centre], 0.7)  # mean of its 4 neighbours is 1
    edge = graph.node_of_cell[0, 1]  # neighbours: centre (0) and two corners (1)
    assert np.isclose(out[edge], 1.0)


def test_beliefs_stay_probability_vectors_in_a_long_episode(rng):
    world = make_world(3, task="sat", num_targets=6, grid_size=11, p_detect=0.8)
    for _ in range(600):
        world.step(random_valid_action(world.action_mask(), rng))
        rows = world.beliefs[world.known]
        assert (rows >= 0).all()
        assert np.allclose(rows.sum(axis=1), 1.0)
        assert not world.beliefs[~world.known].any()
        assert np.allclose(world.belief_entropies, model.belief_entropy(world.beliefs))


def test_observed_nodes_are_zero_after_sensing_and_beliefs_lose_them(rng):
    world = make_world(1, task="sat", num_targets=4, p_detect=1.0)
    for _ in range(300):
        world.step(random_valid_action(world.action_mask(), rng))
        assert not world.search_entropy[world.fov_nodes].any()
        for j in np.flatnonzero(world.known):
            if world.detected_at[j] >= 0:
                assert world.beliefs[j, world.detected_at[j]] == 1.0
            else:
                assert not world.beliefs[j, world.fov_nodes].any()


def test_update_with_nothing_left_becomes_uniform_outside_the_view():
    beliefs = np.array([[0.0, 1.0, 0.0, 0.0]])
    out = model.update_beliefs(beliefs, np.array([True]), np.array([1, 2]), np.array([-1]))
    assert np.allclose(out, [[0.5, 0.0, 0.0, 0.5]])


def test_candidate_count():
    assert model.candidate_count(np.array([1.0, 0, 0])) == 1
    assert model.candidate_count(np.array([0.5, 0.3, 0.15, 0.05])) == 3
    assert model.candidate_count(np.full(20, 0.05)) == 19


def _walk_kernel(occupied: np.ndarray, graph: LatticeGraph) -> np.ndarray:
    """The random walk from its definition (5 equally likely draws, blocked = stay)."""
    n, g = graph.num_nodes, occupied.shape[0]
    kernel = np.zeros((n, n))
    for k, (r, c) in enumerate(graph.cells):
        kernel[k, k] += 0.2
        for dr, dc in DIRECTIONS:
            rr, cc = r + dr, c + dc
            free = 0 <= rr < g and 0 <= cc < g and not occupied[rr, cc]
            kernel[k, graph.node_of_cell[rr, cc] if free else k] += 0.2
    return kernel


@pytest.mark.parametrize("p_detect", [1.0, 0.6])
def test_one_target_belief_equals_brute_force_bayes(p_detect):
    """Enumerate every target trajectory on a tiny map and condition on what was sensed."""
    occupied = np.zeros((3, 3), dtype=bool)
    occupied[2, 2] = True
    world = make_world(
        11,
        task="track",
        obstacles=occupied,
        num_targets=1,
        n_vel=1,
        sensor_range=1.0,
        resolution=1.0,
        p_detect=p_detect,
    )
    graph = world.graph
    kernel = _walk_kernel(occupied, graph)
    fov = [world.fov_nodes.copy()]
    detections = [int(world.detected_at[0])]
    start = int(np.flatnonzero(world.beliefs[0])[0])
    actions = [1, 0, 3, 2, 1, 1]
    for a in actions:
        world.step(a)
        fov.append(world.fov_nodes.copy())
        detections.append(int(world.detected_at[0]))

    def likelihood(node, t):
        seen = node in fov[t]
        if detections[t] >= 0:
            return p_detect if node == detections[t] else 0.0
        return 1.0 - p_detect if seen else 1.0

    posterior = np.zeros(graph.num_nodes)
    n = graph.num_nodes
    for path in itertools.product(range(n), repeat=len(actions)):
        weight, prev = likelihood(start, 0), start
        for t, node in enumerate(path, start=1):
            weight *= kernel[prev, node] * likelihood(node, t)
            if weight == 0.0:
                break
            prev = node
        posterior[path[-1]] += weight
    posterior /= posterior.sum()
    assert np.allclose(world.beliefs[0], posterior, atol=1e-12)


def test_target_moves_match_the_transition_matrix():
    """Chi-square goodness of fit of simulated moves to each row of T (fixed seed)."""
    world = make_world(
        2024,
        task="sat",
        grid_size=6,
        obstacles="cluttered",
        obstacle_density=0.2,
        num_targets=3000,
        n_vel=1,
        sensor_range=0.1,
    )
    graph = world.graph
    counts = np.zeros((graph.num_nodes, graph.num_nodes))
    for _ in range(20):
        before = world.targets.copy()
        world.step(0)
        np.add.at(counts, (before, world.targets), 1)
    T = graph.transition.toarray()
    assert np.array_equal(counts > 0, T > 0)  # no move T forbids, every move it allows
    p_values = []
    for k in range(graph.num_nodes):
        support = T[k] > 0
        observed = counts[k, support]
        p_values.append(stats.chisquare(observed, observed.sum() * T[k, support]).pvalue)
    # All rows together: under the null the p-values are uniform (Fisher's method).
    combined = stats.combine_pvalues(p_values).pvalue
    assert combined > 1e-3
    assert min(p_values) > 1e-4


@pytest.mark.parametrize("columns", [1, 2, 5, 7, 8, 13])
def test_row_sums_are_numpys_bit_for_bit(columns):
    rng = np.random.default_rng(columns)
    # Gains span magnitudes, with exact zeros, as a batch's information gains do.
    values = rng.random((3001, columns)) * 10.0 ** rng.integers(-12, 3, (3001, columns))
    values[rng.random(values.shape) < 0.4] = 0.0
    values[:5] = -0.0  # rows of negative zeros: numpy's sum gives +0.0
    fast = model.row_sums(values)
    assert np.array_equal(fast.view(np.int64), values.sum(axis=1).view(np.int64))
    # Not merely close: the sum of the columns in another order differs in the last bits.
    if columns > 2:
        assert not np.array_equal(fast, np.roll(values, 1, axis=1).sum(axis=1))
