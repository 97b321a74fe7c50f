"""The metrics of MODEL.md 10 on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.baselines import RandomAgent
from sb3_satgraph.evaluation import metrics, run_episode
from sb3_satgraph.world import model
from sb3_satgraph.world.graph import LatticeGraph


def test_entropy_decrease_rate_and_fraction_discovered():
    assert np.allclose(metrics.entropy_decrease_rate([10, 5, 0], 10.0), [0, 0.5, 1])
    assert np.allclose(metrics.entropy_decrease_rate([0, 0], 0.0), [0, 0])
    assert np.allclose(metrics.fraction_discovered([0, 1, 4], 4), [0, 0.25, 1])


def test_candidates_and_threshold_split():
    belief = np.zeros(30)
    belief[:6] = [0.5, 0.2, 0.1, 0.1, 0.05, 0.05]  # 0.95 needs 5 nodes
    spread = np.full(30, 1 / 30)  # 0.95 needs 29 nodes
    beliefs = np.stack([belief, np.eye(30)[3], spread, np.zeros(30)])
    counts = metrics.candidate_counts(beliefs, np.array([True, True, True, False]))
    assert counts.tolist() == [5, 1, 29, -1]
    assert metrics.threshold_split(counts) == {
        "tracked": 1,
        "not_lost": 1,
        "almost_lost": 0,
        "lost": 2,
    }
    assert metrics.threshold_split([4, 8, 15, 16]) == {
        "tracked": 1,
        "not_lost": 1,
        "almost_lost": 1,
        "lost": 1,
    }


def test_no_observation_entropy_by_hand():
    # A 1x2 corridor: each node stays with prob 4/5 and crosses with 1/5.
    graph = LatticeGraph(np.array([[False, False], [True, True]]), 1.0)
    beliefs = np.array([[1.0, 0.0], [0.0, 0.0]])
    known = np.array([True, False])
    total = metrics.no_observation_entropy(beliefs, known, 4, 2, graph.transition_t)
    h1 = -(0.8 * math.log2(0.8) + 0.2 * math.log2(0.2))
    p = 0.8 * 0.8 + 0.2 * 0.2  # two ticks: stay-stay or cross-cross
    h2 = -(p * math.log2(p) + (1 - p) * math.log2(1 - p))
    # Steps 1..4, ticks after steps 2 and 4; the unknown target counts log2(2) = 1 bit.
    assert total == pytest.approx((0 + h1 + h1 + h2) + 4 * 1.0)


def test_jbar_is_zero_when_nothing_is_ever_seen():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=3, p_detect=1e-300, max_steps=60)
    result = run_episode(env, RandomAgent(), seed=4)
    assert result.n_discovered.max() == 0
    assert result.jbar == pytest.approx(0.0, abs=1e-12)


def test_jbar_is_one_when_every_target_is_always_seen():
    env = SATGraphEnv(
        task="sat", grid_size=3, obstacles="empty", num_targets=4, sensor_range=100.0, max_steps=40
    )
    result = run_episode(env, RandomAgent(), seed=4)
    assert result.jbar == pytest.approx(1.0)
    assert result.split()["tracked"] == 4


@pytest.mark.parametrize("p_detect", [1.0, 0.6])
def test_expected_entropy_after_sensing_matches_enumeration(p_detect, rng):
    beliefs = rng.random((3, 12)) * (rng.random((3, 12)) < 0.7)
    beliefs /= beliefs.sum(axis=1, keepdims=True)
    views = rng.random((5, 12)) < 0.3
    expected = model.expected_entropy_after_sensing(beliefs, sp.csr_matrix(views), p_detect)
    for v, view in enumerate(views):
        posterior, detected = model.miss_update(beliefs, view, p_detect)
        brute = (1 - detected) * model.belief_entropy(posterior)  # a detection leaves 0 bits
        assert np.allclose(expected[v], brute, atol=1e-9)
