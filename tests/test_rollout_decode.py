"""A rollout decoded once (``DecodedRollout``, ``GraphRolloutBuffer``) gives what decoding
each minibatch gives: the same graphs field by field, the same features, the same PPO run.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib import MaskablePPO
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.env_util import make_vec_env

from sb3_satgraph.envs import SATGraphEnv
from sb3_satgraph.envs.observation import EXTRA_CHANNELS, IS_ABSTRACT, TARGET_XI
from sb3_satgraph.policies import MaskableSATGraphPolicy, SATGraphPolicy, decode_observation
from sb3_satgraph.policies.decode import ROLLOUT_SAMPLES, DecodedRollout, RolloutSamples
from sb3_satgraph.training.buffers import GraphRolloutBuffer, MaskableGraphRolloutBuffer

from .conftest import random_walk_observations


def _observations(n: int = 40, seed: int = 3, **options) -> dict[str, th.Tensor]:
    """``n`` observations of random walks, over several episodes (so several graphs)."""
    _, rows = random_walk_observations(
        n, seed, grid_size=9, obstacles="cluttered", max_steps=12, **options
    )
    return {k: th.as_tensor(np.stack([r[k] for r in rows])) for k in rows[0]}


def _assert_same_graph(got, want, edges: bool = True) -> None:
    for node_type in ("place", "abstract"):
        th.testing.assert_close(got[node_type].x, want[node_type].x, rtol=0, atol=0)
    assert th.equal(got["place"].batch, want["place"].batch)
    assert th.equal(got["neighbor"].place_index, want["neighbor"].place_index)
    for edge_type in want.edge_types:
        if edge_type == ("place", "adjacent", "place") and not edges:
            assert "edge_index" not in got[edge_type]
            continue
        assert th.equal(got[edge_type].edge_index, want[edge_type].edge_index), edge_type
    a, b = got["place", "adjacent", "place"].adjacency, want["place", "adjacent", "place"].adjacency
    assert th.equal(a.crow_indices(), b.crow_indices())
    assert th.equal(a.col_indices(), b.col_indices())
    assert th.equal(a.values(), b.values())
    for key in ("neighbor_index", "neighbor_mask", "action_mask"):
        assert th.equal(got[key], want[key]), key
    assert got.num_graphs == want.num_graphs
    assert th.equal(got.place_segments.counts, want.place_segments.counts)
    assert th.equal(got.place_segments.ptr, want.place_segments.ptr)


@pytest.mark.parametrize("chunk, graph", [(7, None), (1024, None), (1024, "prm")])
def test_minibatches_equal_decoding_them(chunk, graph):
    # A PRM has 12 move slots: the native assembly takes any K.
    obs = _observations(**({"graph": graph} if graph else {}))
    assert obs["neighbors"].shape[1] == (12 if graph else 4)
    rollout = DecodedRollout(obs, chunk=chunk)  # 7: samples decoded in several chunks
    rng = np.random.default_rng(0)
    for indices in (rng.permutation(40)[:16], np.array([5, 5, 0, 39]), np.arange(40)):
        indices = th.as_tensor(indices)
        want = decode_observation({k: v[indices] for k, v in obs.items()})
        _assert_same_graph(rollout.batch(indices), want)
        _assert_same_graph(rollout.batch(indices, edges=False), want, edges=False)


def test_each_run_of_one_graph_is_decoded_once():
    obs = _observations()  # random walks: consecutive samples of an episode share a graph
    rollout = DecodedRollout(obs)
    keys = [obs[k].flatten(1) for k in ("node_mask", "edge_index", "edge_mask")]
    changed = th.stack([(key[1:] != key[:-1]).any(1) for key in keys]).any(0)
    runs = 1 + int(changed.sum())
    assert 1 < len(rollout.graph_counts) == runs < 40


@pytest.mark.parametrize("change", ["edge_mask", "edge_index", "abstract"])
def test_a_graph_that_differs_in_one_array_is_its_own_graph(change):
    """Two consecutive samples whose graphs differ in a single array are decoded apart."""
    obs = _observations(n=2)
    obs = {k: v[:1].repeat(2, *[1] * (v.dim() - 1)).clone() for k, v in obs.items()}
    real_edges = int(obs["edge_mask"][0].sum())
    if change == "edge_mask":  # drop the last edge
        obs["edge_mask"][1, real_edges - 1] = 0.0
    elif change == "edge_index":  # the last edge ends at another real node
        obs["edge_index"][1, 1, real_edges - 1] = obs["edge_index"][1, 0, 0]
    else:  # the abstract node moves to a padding slot made real
        nodes = int(obs["node_mask"][0].sum())
        obs["node_mask"][1, nodes] = 1.0
        obs["x"][1, nodes - 1, :] = 0.0
        obs["x"][1, nodes, IS_ABSTRACT] = 1.0
    rollout = DecodedRollout(obs)
    assert len(rollout.graph_counts) == 2
    for indices in (th.tensor([0, 1]), th.tensor([1, 1, 0])):
        want = decode_observation({k: v[indices] for k, v in obs.items()})
        _assert_same_graph(rollout.batch(indices), want)


def test_indices_outside_the_rollout_are_refused():
    rollout = DecodedRollout(_observations(n=5))
    with pytest.raises(ValueError, match=r"indices must lie in \[0, 5\)"):
        rollout.batch(th.tensor([0, 5]))
    with pytest.raises(ValueError, match="chunk must be a positive integer"):
        DecodedRollout(_observations(n=5), chunk=0)


def _policy(gnn: str, channels: tuple = (), **options) -> SATGraphPolicy:
    """A small policy for 9x9 cluttered maps, with the pooled abstract input."""
    env = SATGraphEnv(grid_size=9, obstacles="cluttered", observation_channels=list(channels))
    return SATGraphPolicy(
        env.observation_space,
        env.action_space,
        lambda _: 1e-3,
        gnn=gnn,
        hidden_dim=16,
        observation_channels=channels,
        abstract_input="pooled",
        **options,
    )


@pytest.mark.parametrize("gnn", ["hetero", "gcn"])
def test_features_from_rollout_samples_equal_those_from_arrays(gnn):
    options = dict(observation_channels=list(EXTRA_CHANNELS))
    obs = _observations(**options)
    limit = float(obs["x"][..., TARGET_XI].max()) / 2
    assert limit > 0
    policy = _policy(gnn, EXTRA_CHANNELS, max_target_xi=limit)  # clamped on both paths
    policy.set_training_mode(True)
    indices = th.cat([th.arange(39, -1, -1), th.tensor([17])])  # every sample, one twice
    actions = th.as_tensor(np.random.default_rng(1).integers(4, size=len(indices)))
    rollout = DecodedRollout(obs)
    samples = {ROLLOUT_SAMPLES: RolloutSamples(rollout, indices)}
    arrays = {k: v[indices] for k, v in obs.items()}
    for got, want in zip(
        policy.evaluate_actions(samples, actions),
        policy.evaluate_actions(arrays, actions),
        strict=True,
    ):
        th.testing.assert_close(got, want, rtol=0, atol=0)
    # The decoded rollout's own rows are not clamped in place (the next epoch reads them).
    assert float(rollout.place_x[:, TARGET_XI].max()) == 2 * limit


@pytest.mark.parametrize("gnn", ["hetero", "static_attention", "gcn"])
def test_observation_terms_come_once_per_rollout(gnn):
    """The network's observation-only terms (layer 1's ``[A x, 1]``, the pooled abstract
    row) are computed once per rollout, chunk by chunk, and each minibatch carries exactly
    the rows that decoding the minibatch itself would give."""
    obs = _observations()
    network = _policy(gnn).features_extractor.network
    rollout = DecodedRollout(obs, chunk=16)  # three chunks
    calls = []

    def compute(data):
        calls.append(data.num_graphs)
        return network.observation_terms(data)

    rng = np.random.default_rng(2)
    for _ in range(3):
        indices = th.as_tensor(rng.choice(40, size=12))
        got = rollout.batch(indices, terms=rollout.terms("key", compute)).observation_terms
        places, samples = network.observation_terms(
            decode_observation({k: v[indices] for k, v in obs.items()})
        )
        assert set(got) == set(places) | set(samples)
        assert ("place_spread" in got) == (gnn != "gcn")
        for name, value in {**places, **samples}.items():
            assert th.equal(got[name], value), name
    assert calls == [16, 16, 8]  # once per chunk, not once per minibatch
    rollout.terms("other key", compute)
    assert calls == [16, 16, 8, 16, 16, 8]


def _trained_parameters(algo, rollout_buffer_class) -> tuple[th.Tensor, th.Tensor]:
    """The policy's parameters before and after a short run."""
    env = make_vec_env("SATGraph-SAT-v0", n_envs=2, seed=0, env_kwargs=dict(grid_size=9))
    options = dict(batch_size=16, n_epochs=2) if algo is not A2C else {}
    model = algo(
        MaskableSATGraphPolicy if algo is MaskablePPO else SATGraphPolicy,
        env,
        n_steps=32,
        seed=0,
        device="cpu",
        rollout_buffer_class=rollout_buffer_class,
        policy_kwargs=dict(hidden_dim=16),
        **options,
    )
    before = th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().clone()
    model.learn(128)
    return before, th.nn.utils.parameters_to_vector(model.policy.parameters()).detach()


@pytest.mark.parametrize("algo", [PPO, A2C, MaskablePPO])
def test_training_with_the_graph_buffer_is_the_same_run(algo):
    buffer = MaskableGraphRolloutBuffer if algo is MaskablePPO else GraphRolloutBuffer
    before, graph = _trained_parameters(algo, buffer)
    _, arrays = _trained_parameters(algo, None)
    assert not th.equal(graph, before)  # the updates happened
    assert th.equal(graph, arrays)


@pytest.mark.parametrize("buffer", [GraphRolloutBuffer, MaskableGraphRolloutBuffer])
def test_the_graph_buffers_refuse_other_observations(buffer):
    space = spaces.Dict({"x": spaces.Box(0, 1, (3,))})
    with pytest.raises(ValueError, match=f"{buffer.__name__} needs a SATGraph env"):
        buffer(8, space, spaces.Discrete(4), device="cpu")
