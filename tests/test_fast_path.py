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
from sb3_satgraph.policies import SATGraphNetwork, decode_observation, native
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


WIDTHS = (8, 16, 24, 40, 64, 96, 128, 48)
#: Depth x heads for both attention encoders, each with another width and abstract input,
#: and every depth of the GCN ablation.
ARCHITECTURES = [
    (gnn, layers, heads, WIDTHS[(layers + 3 * heads + (gnn == "hetero")) % len(WIDTHS)])
    for gnn in ("hetero", "static_attention")
    for layers in (2, 3, 4, 5)
    for heads in (1, 2, 3, 4)
] + [("gcn", layers, 1, WIDTHS[layers]) for layers in (1, 2, 3, 4, 5)]


def _gradients_of(network, path, obs):
    network.zero_grad()
    logits, latent = path(decode_observation(obs))
    loss = th.log_softmax(logits, -1)[:, 0].sum() + latent.square().sum()
    loss.backward()
    grads = {n: p.grad.clone() for n, p in network.named_parameters() if p.grad is not None}
    return (logits.detach(), latent.detach()), grads


def _assert_same_gradients(fast, reference):
    assert fast.keys() == reference.keys()
    for name in fast:
        # float32 sums in another order: within 1e-5 of the largest entry of the gradient
        scale = max(1.0, float(reference[name].abs().max()))
        gap = float((fast[name] - reference[name]).abs().max())
        assert gap <= 1e-5 * scale, f"{name}: gradients differ by {gap:.2e} (scale {scale:.1f})"


@pytest.mark.parametrize("gnn, num_layers, heads, hidden_dim", ARCHITECTURES, ids=lambda v: str(v))
def test_gradients_match_the_reference(gnn, num_layers, heads, hidden_dim):
    th.manual_seed(num_layers + 10 * heads + hidden_dim)
    meta = {"task": "sat", "observation_channels": ["belief_mass", "view_gain"]}
    obs = _observations(meta, 11, "cluttered", n=6)
    network = SATGraphNetwork(
        gnn,
        hidden_dim=hidden_dim,
        heads=heads,
        in_dim=8,
        abstract_input=("constant", "pooled")[(num_layers + heads) % 2],
        num_layers=num_layers,
    )
    assert len(network.encoder.layers) == num_layers
    mask = obs["action_mask"] > 0.5
    outputs, fast = _gradients_of(network, network.forward, obs)
    reference_outputs, reference = _gradients_of(network, network.reference, obs)
    _compare(outputs, reference_outputs, mask)
    _assert_same_gradients(fast, reference)
    # Every parameter takes part: a layer skipped or fed stale rows would lose gradients.
    assert fast.keys() == {n for n, _ in network.named_parameters()}


@pytest.mark.skipif(not native.available(), reason="the native kernels are not built")
@pytest.mark.parametrize("num_layers", [2, 3, 4, 5])
@pytest.mark.parametrize("hidden_dim", [8, 24, 48, 128])
def test_native_and_torch_kernels_train_the_same_function(num_layers, hidden_dim):
    th.manual_seed(num_layers * hidden_dim)
    obs = _observations({"task": "sat"}, 11, "cluttered", n=6)
    network = SATGraphNetwork("hetero", hidden_dim=hidden_dim, num_layers=num_layers)
    mask = obs["action_mask"] > 0.5
    results = {}
    for kernels in ("native", "torch"):
        network.encoder.kernels = kernels
        results[kernels] = _gradients_of(network, network.forward, obs)
    _, reference = _gradients_of(network, network.reference, obs)
    _compare(results["native"][0], results["torch"][0], mask)
    _assert_same_gradients(results["native"][1], results["torch"][1])
    _assert_same_gradients(results["native"][1], reference)


def test_kernels_native_refuses_what_it_cannot_run():
    if native.available():
        SATGraphNetwork("hetero", hidden_dim=32, kernels="native")  # accepted
    with pytest.raises(ValueError, match="kernels='native'"):
        SATGraphNetwork("hetero", hidden_dim=20 if native.available() else 64, kernels="native")
    with pytest.raises(ValueError, match="kernels='native'.*heads"):
        SATGraphNetwork("hetero", hidden_dim=32, heads=2, kernels="native")
    with pytest.raises(ValueError, match="kernels must be one of"):
        SATGraphNetwork(kernels="fast")


@pytest.mark.parametrize("bad", [0, 9, 2.0, True, "3"])
def test_bad_num_layers_raises(bad):
    with pytest.raises(ValueError, match="num_layers"):
        SATGraphNetwork(num_layers=bad)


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
