"""The networks' fast path computes what PyG's layers compute (issue: training throughput).

``SATGraphNetwork.forward`` (training and acting) and ``SATGraphNetwork.reference`` (the
``HeteroConv`` / ``GCNConv`` / ``GATv2Conv`` path as PyG designed it) share parameters; these
tests hold them to the same outputs and the same gradients, on every shipped model and on
real observations of 11x11, 15x15 and 21x21 maps.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th

from sb3_satgraph.envs import SATGraphEnv
from sb3_satgraph.policies import SATGraphNetwork, decode_observation
from sb3_satgraph.policies.networks import MASKED_LOGIT
from sb3_satgraph.pretrained import available_models, load_pretrained

SHIPPED = sorted(available_models())
GRIDS = {11: "cluttered", 15: "cluttered", 21: "empty"}


def _observations(model_meta: dict, grid_size: int, obstacles: str, n: int = 12) -> dict:
    """``n`` observations of a random walk, batched as the policy receives them (for a
    team model, of both robots of a two-robot team)."""
    if model_meta.get("team_column"):
        return _team_observations(model_meta, grid_size, obstacles, n)
    env = SATGraphEnv(
        task=model_meta["task"],
        grid_size=grid_size,
        obstacles=obstacles,
        num_targets=4,
        observation_channels=model_meta.get("observation_channels", []),
        w_search=model_meta.get("w_search", 1.0),
        w_track=model_meta.get("w_track", 1.0),
    )
    rng = np.random.default_rng(grid_size)
    obs, _ = env.reset(seed=grid_size)
    rows = []
    for _ in range(n):
        rows.append(obs)
        for _ in range(7):  # spread the samples over the episode
            valid = np.flatnonzero(obs["action_mask"])
            obs, *_ = env.step(int(valid[rng.integers(len(valid))]))
    return {k: th.as_tensor(np.stack([r[k] for r in rows])) for k in rows[0]}


def _team_observations(model_meta: dict, grid_size: int, obstacles: str, n: int) -> dict:
    from sb3_satgraph.envs import SATGraphTeamEnv

    env = SATGraphTeamEnv(
        num_robots=2,
        task=model_meta["task"],
        grid_size=grid_size,
        obstacles=obstacles,
        num_targets=4,
        observation_channels=model_meta.get("observation_channels", []),
    )
    rng = np.random.default_rng(grid_size)
    observations, _ = env.reset(seed=grid_size)
    rows = []
    while len(rows) < n:
        rows.extend(observations.values())
        for _ in range(7):
            actions = {
                a: int(rng.choice(np.flatnonzero(o["action_mask"])))
                for a, o in observations.items()
            }
            observations, *_ = env.step(actions)
    return {k: th.as_tensor(np.stack([r[k] for r in rows[:n]])) for k in rows[0]}


def _compare(a, b, mask, tolerance: float = 1e-5):
    (logits, latent), (ref_logits, ref_latent) = a, b
    assert th.equal(logits == MASKED_LOGIT, ref_logits == MASKED_LOGIT)
    assert th.equal(logits == MASKED_LOGIT, ~mask)
    th.testing.assert_close(logits[mask], ref_logits[mask], atol=tolerance, rtol=tolerance)
    th.testing.assert_close(latent, ref_latent, atol=tolerance, rtol=tolerance)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_models_give_the_same_logits_and_values(name):
    """Both paths in float64, so that the comparison sees the function and not float32
    rounding: in float32 the two orders of summation differ by up to ~1.5e-5 on some
    machines (MKL's AVX2 kernels on AMD EPYC) and less on others. The float32 fast path,
    the one that acts and trains, is then held to the float64 result to float32's
    precision."""
    model = load_pretrained(name)
    meta = available_models()[name]
    policy = model.policy.eval()
    network = policy.features_extractor.network
    exact = copy.deepcopy(network).double()
    value_net = copy.deepcopy(policy.value_net).double()
    for grid_size, obstacles in GRIDS.items():
        obs = _observations(meta, grid_size, obstacles)
        mask = obs["action_mask"] > 0.5
        obs64 = {key: value.double() for key, value in obs.items()}
        with th.no_grad():
            fast = exact(decode_observation(obs64))
            reference = exact.reference(decode_observation(obs64))
            single = network(decode_observation(obs))
        _compare(fast, reference, mask)
        th.testing.assert_close(value_net(fast[1]), value_net(reference[1]), atol=1e-5, rtol=1e-5)
        _compare(tuple(t.double() for t in single), fast, mask, tolerance=1e-4)
        values = policy.value_net(single[1]).double()
        th.testing.assert_close(values, value_net(fast[1]), atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("gnn", ["hetero", "gcn", "static_attention"])
@pytest.mark.parametrize("abstract_input", ["constant", "pooled"])
@pytest.mark.parametrize("heads", [1, 2])
def test_gradients_match_the_reference(gnn, abstract_input, heads):
    th.manual_seed(3)
    meta = {"task": "sat", "observation_channels": ["belief_mass", "view_gain"]}
    obs = _observations(meta, 11, "cluttered", n=6)
    network = SATGraphNetwork(
        gnn, hidden_dim=16, heads=heads, in_dim=8, abstract_input=abstract_input
    )
    mask = obs["action_mask"] > 0.5
    grads = []
    for path in (network.forward, network.reference):
        network.zero_grad()
        logits, latent = path(decode_observation(obs))
        loss = th.log_softmax(logits, -1)[:, 0].sum() + latent.square().sum()
        loss.backward()
        grads.append(
            {n: p.grad.clone() for n, p in network.named_parameters() if p.grad is not None}
        )
        if path == network.forward:
            outputs = logits.detach(), latent.detach()
        else:
            _compare(outputs, (logits.detach(), latent.detach()), mask)
    fast, reference = grads
    assert fast.keys() == reference.keys()
    for name in fast:
        # float32 sums in another order: within 1e-5 of the largest entry of the gradient
        scale = max(1.0, float(reference[name].abs().max()))
        gap = float((fast[name] - reference[name]).abs().max())
        assert gap <= 1e-5 * scale, f"{name}: gradients differ by {gap:.2e} (scale {scale:.1f})"


def test_a_robot_without_neighbours_gets_no_attention():
    """A sample whose robot has no neighbour: the abstract node gets no messages (PyG's
    sum over no edges), not NaN."""
    meta = {"task": "sat"}
    obs = _observations(meta, 11, "cluttered", n=3)
    obs["neighbors"][1] = -1.0
    obs["action_mask"][1] = 0.0
    obs["action_mask"][1, 0] = 1.0  # a mask with no neighbour behind it: still finite
    network = SATGraphNetwork("hetero", hidden_dim=8)
    with th.no_grad():
        fast = network(decode_observation(obs))
        reference = network.reference(decode_observation(obs))
    assert all(bool(th.isfinite(t).all()) for t in fast)
    th.testing.assert_close(fast[1], reference[1], atol=1e-5, rtol=1e-5)


def _same_data(a, b) -> None:
    from sb3_satgraph.policies.decode import PLACE, PLACE_TO_PLACE

    assert th.equal(a[PLACE].x, b[PLACE].x)
    assert th.equal(a[PLACE_TO_PLACE].edge_index, b[PLACE_TO_PLACE].edge_index)
    assert th.equal(a.neighbor_index, b.neighbor_index)
    assert th.equal(a.action_mask, b.action_mask)
    dense = a[PLACE_TO_PLACE].adjacency.to_dense()
    assert th.equal(dense, b[PLACE_TO_PLACE].adjacency.to_dense())


def test_graph_cache_reuses_only_identical_graphs():
    from sb3_satgraph.policies.decode import GraphCache

    first = _observations({"task": "sat"}, 11, "cluttered", n=4)
    other_map = _observations({"task": "sat"}, 15, "cluttered", n=4)
    cache = GraphCache()
    decode_observation(first, cache)
    # A later step of the same episodes: same graphs, other features -> a hit that
    # must still read the new features and neighbours.
    later = {k: v.clone() for k, v in first.items()}
    later["x"][..., 1] *= 0.5
    later["neighbors"] = later["neighbors"].roll(1, dims=0)
    hit = decode_observation(later, cache)
    assert (
        cache.lookup(
            (later["node_mask"], later["edge_index"], later["edge_mask"], later["x"][..., 3])
        )
        is not None
    )
    _same_data(hit, decode_observation(later))
    # Another map (other padding) and the same padding with one edge removed: misses.
    _same_data(decode_observation(other_map, cache), decode_observation(other_map))
    cut = {k: v.clone() for k, v in other_map.items()}
    cut["edge_mask"][0, 0] = 0.0
    _same_data(decode_observation(cut, cache), decode_observation(cut))
    # The key is a copy: refilling the caller's arrays in place is seen as a change.
    cut["edge_mask"][0, 0] = 1.0
    _same_data(decode_observation(cut, cache), decode_observation(cut))


def test_acting_uses_the_cache_and_training_does_not():
    model = load_pretrained("hetero-sat")
    policy = model.policy
    obs = _observations(available_models()["hetero-sat"], 15, "cluttered", n=3)
    policy.set_training_mode(False)
    with th.no_grad():
        cached = policy.extract_features(obs, policy.pi_features_extractor)
    assert policy.features_extractor.graph_cache.key is not None
    policy.features_extractor.graph_cache = type(policy.features_extractor.graph_cache)()
    policy.set_training_mode(True)
    with th.no_grad():
        fresh = policy.extract_features(obs, policy.pi_features_extractor)
    assert policy.features_extractor.graph_cache.key is None
    th.testing.assert_close(cached, fresh, atol=0, rtol=0)
