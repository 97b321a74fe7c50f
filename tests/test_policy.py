"""The graph policy: decoding, invariances, masking, training, sizes and persistence."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sb3_contrib import MaskablePPO
from stable_baselines3 import PPO
from stable_baselines3.common.utils import obs_as_tensor
from torch_geometric.nn.conv.gcn_conv import gcn_norm

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.envs import RepadObservation, repad_observation
from sb3_satgraph.envs.observation import TARGET_XI
from sb3_satgraph.policies import (
    GNN_TYPES,
    MaskableSATGraphPolicy,
    SATGraphNetwork,
    SATGraphPolicy,
    decode_observation,
)
from sb3_satgraph.policies.decode import ABSTRACT, PLACE, PLACE_TO_PLACE
from sb3_satgraph.policies.sparse import gcn_adjacency, spread_with_ones, symmetric_spmm

from .conftest import random_walk_observations as _observations


def _batch(observations):
    return {k: th.as_tensor(np.stack([o[k] for o in observations])) for k in observations[0]}


def _permuted(obs, rng):
    """The same graph with its padded slots and its edge columns shuffled."""
    m = len(obs["node_mask"])
    perm = rng.permutation(m)  # new slot of old slot i is perm[i]
    x = np.zeros_like(obs["x"])
    x[perm] = obs["x"]
    mask = np.zeros_like(obs["node_mask"])
    mask[perm] = obs["node_mask"]
    edge_index = perm[obs["edge_index"].astype(int)].astype(np.float32)
    cols = rng.permutation(edge_index.shape[1])
    neighbors = np.where(
        obs["neighbors"] >= 0, perm[np.maximum(obs["neighbors"], 0).astype(int)], -1
    )
    return dict(
        obs,
        x=x,
        node_mask=mask,
        edge_index=edge_index[:, cols],
        edge_mask=obs["edge_mask"][cols],
        robot=perm[obs["robot"].astype(int)].astype(np.float32),
        neighbors=neighbors.astype(np.float32),
    )


def test_decode_drops_padding_and_builds_abstract_edges():
    env, observations = _observations(3, num_targets=2)
    data = decode_observation(_batch(observations))
    n = env.world.graph.num_nodes  # the map is fixed within the episode
    assert data[PLACE].num_nodes == 3 * n and data[ABSTRACT].num_nodes == 3
    assert data[PLACE_TO_PLACE].edge_index.shape[1] == 3 * env.world.graph.num_edges
    assert data[PLACE_TO_PLACE].edge_index.max() < 3 * n
    assert th.equal(th.bincount(data[PLACE].batch), th.full((3,), n))


@pytest.mark.parametrize("gnn", GNN_TYPES)
def test_logits_do_not_depend_on_slot_order(gnn, rng):
    th.manual_seed(0)
    net = SATGraphNetwork(gnn, hidden_dim=16).eval()
    _, observations = _observations(6, grid_size=9, num_targets=3)
    permuted = [_permuted(o, rng) for o in observations]
    with th.no_grad():
        logits, critic = net(decode_observation(_batch(observations)))
        plogits, pcritic = net(decode_observation(_batch(permuted)))
    assert th.allclose(logits, plogits, atol=1e-5) and th.allclose(critic, pcritic, atol=1e-5)


@pytest.mark.parametrize("gnn", GNN_TYPES)
def test_batched_decode_equals_decoding_each_alone(gnn):
    th.manual_seed(0)
    net = SATGraphNetwork(gnn, hidden_dim=16).eval()
    _, observations = _observations(5, grid_size=9, num_targets=3, obstacles="cluttered")
    with th.no_grad():
        batched, batched_critic = net(decode_observation(_batch(observations)))
        for i, obs in enumerate(observations):
            alone, alone_critic = net(decode_observation(_batch([obs])))
            assert th.allclose(batched[i], alone[0], atol=1e-5)
            assert th.allclose(batched_critic[i], alone_critic[0], atol=1e-5)


def test_float_edge_indices_are_converted_exactly():
    _, observations = _observations(1, grid_size=21, num_targets=1)
    batch = _batch(observations)
    data = decode_observation({k: v.double() for k, v in batch.items()})
    expected = decode_observation(batch)[PLACE_TO_PLACE].edge_index
    assert th.equal(data[PLACE_TO_PLACE].edge_index, expected)


def test_gcn_adjacency_matches_pyg_normalisation():
    _, observations = _observations(2, grid_size=7, obstacles="cluttered", num_targets=1)
    data = decode_observation(_batch(observations))
    edge_index, n = data[PLACE_TO_PLACE].edge_index, data[PLACE].num_nodes
    index, weight = gcn_norm(edge_index, None, n, add_self_loops=True)
    dense = th.zeros(n, n)
    dense[index[1], index[0]] = weight
    assert th.allclose(gcn_adjacency(edge_index, n).to_dense(), dense, atol=1e-6)
    shuffled = edge_index[:, th.randperm(edge_index.shape[1])]
    assert th.allclose(gcn_adjacency(shuffled, n).to_dense(), dense, atol=1e-6)
    x = th.randn(n, 3, dtype=th.float32, requires_grad=True)
    symmetric_spmm(gcn_adjacency(edge_index, n), x).pow(2).sum().backward()
    reference = x.detach().clone().requires_grad_(True)
    (dense @ reference).pow(2).sum().backward()
    assert th.allclose(x.grad, reference.grad, atol=1e-5)


def test_spread_with_ones_is_the_product_and_a_ones_column():
    _, observations = _observations(2, grid_size=7, obstacles="cluttered", num_targets=1)
    data = decode_observation(_batch(observations))
    adjacency, n = data[PLACE_TO_PLACE].adjacency, data[PLACE].num_nodes
    dense = adjacency.to_dense()
    x = th.randn(n, 5)[:, ::2]  # a strided input
    got = spread_with_ones(adjacency, x)
    assert got.shape == (n, 4)
    assert th.equal(got[:, 3], th.ones(n))
    th.testing.assert_close(got[:, :3], dense @ x)
    assert th.equal(got[:, :3], symmetric_spmm(adjacency, x.contiguous()))
    # With a gradient wanted, autograd's path: the same numbers and the product's backward.
    leaf = x.clone().requires_grad_(True)
    with_grad = spread_with_ones(adjacency, leaf)
    assert th.equal(with_grad.detach(), got)
    with_grad[:, :3].sum().backward()
    th.testing.assert_close(leaf.grad, dense.t() @ th.ones(n, 3))


@pytest.mark.parametrize("with_bias", [True, False])
def test_narrow_linear_gives_linear_and_its_gradients(with_bias):
    """Layer 1's linear (``_narrow_linear``): F.linear's outputs bit for bit, and the
    weight and bias gradients of autograd's own F.linear, with the weight gradient formed
    the other way round."""
    from sb3_satgraph.policies.networks import _narrow_linear

    th.manual_seed(0)
    x = th.randn(300, 7, dtype=th.float64)
    weight = th.randn(16, 7, dtype=th.float64, requires_grad=True)
    bias = th.randn(16, dtype=th.float64, requires_grad=True) if with_bias else None
    out = _narrow_linear(x, weight, bias)
    expected = th.nn.functional.linear(x, weight, bias)
    assert th.equal(out, expected)
    assert out.grad_fn is not None and "ConstantInputLinear" in type(out.grad_fn).__name__
    inputs = (weight, bias) if with_bias else (weight,)
    grad = th.randn_like(out)
    got = th.autograd.grad(out, inputs, grad)
    want = th.autograd.grad(expected, inputs, grad)
    for a, b in zip(got, want, strict=True):
        th.testing.assert_close(a, b)
    assert th.autograd.gradcheck(lambda w: _narrow_linear(x, w, bias), (weight,))
    # An input that takes a gradient, or no gradient at all: plain F.linear.
    assert (
        "ConstantInputLinear"
        not in type(_narrow_linear(x.clone().requires_grad_(True), weight, bias).grad_fn).__name__
    )
    with th.no_grad():
        assert th.equal(_narrow_linear(x, weight, bias), expected)


def _ppo(gnn="hetero", algo=PPO, policy=SATGraphPolicy, network=None, **env_options):
    env = SATGraphEnv(grid_size=7, num_targets=2, max_steps=40, **env_options)
    return algo(
        policy,
        env,
        n_steps=64,
        batch_size=32,
        n_epochs=1,
        seed=0,
        policy_kwargs={"gnn": gnn, "hidden_dim": 16, **(network or {})},
        device="cpu",
    )


def test_masked_directions_are_never_sampled():
    grid = np.zeros((5, 5), dtype=bool)
    env = SATGraphEnv(obstacles=grid, num_targets=0, task="search")
    obs, _ = env.reset(seed=0)
    while obs["action_mask"].all():  # walk until some direction is blocked
        obs, *_ = env.step(0)
    model = _ppo()
    policy = model.policy
    # Push every direction's score far up (the output layer has no bias: scale its
    # weight); only the mask may stop it.
    with th.no_grad():
        policy.features_extractor.network.score[-1].weight.fill_(50.0)
    batch = {k: np.repeat(v[None], 4000, axis=0) for k, v in obs.items()}
    actions = policy.predict_graph(batch, deterministic=False)
    assert set(np.unique(actions)) <= set(np.flatnonzero(obs["action_mask"]))
    tensors = obs_as_tensor(batch, policy.device)
    _, log_prob, entropy = policy.evaluate_actions(
        tensors, th.as_tensor(np.flatnonzero(obs["action_mask"] == 0)[:1].repeat(4000))
    )
    assert (log_prob < -1e6).all() and th.isfinite(entropy).all()


def test_acting_in_inference_mode_leaves_gradients_possible_in_eval_mode():
    """SB3's rollout call acts in inference mode (and fills the graph cache there) with the
    same values as the plain no-grad path; a backward pass afterwards, still in eval mode,
    works and reaches every network parameter."""
    _, observations = _observations(4, grid_size=9, num_targets=3)
    model = _ppo()
    policy = model.policy
    policy.set_training_mode(False)
    tensors = obs_as_tensor(
        {k: np.stack([o[k] for o in observations]) for k in observations[0]}, "cpu"
    )
    with th.no_grad():
        actions, values, _ = policy(tensors)  # SB3's rollout call
    assert actions.is_inference() and not th.is_inference_mode_enabled()
    with th.no_grad():
        plain_values = policy.predict_values(tensors)
    th.testing.assert_close(values, plain_values, rtol=0, atol=0)
    new_values, log_prob, _ = policy.evaluate_actions(tensors, actions.clone())
    (log_prob.sum() + new_values.sum()).backward()  # would raise on cached inference tensors
    assert all(p.grad is not None for p in policy.features_extractor.parameters())


#: Other depths, widths and heads than the thesis's (a layer skipped or fed stale rows
#: would leave parameters untrained).
ARCHITECTURES = [
    ("hetero", dict(num_layers=2)),
    ("hetero", dict(num_layers=4, heads=2, hidden_dim=24)),
    ("hetero", dict(num_layers=5, hidden_dim=32)),
    ("static_attention", dict(num_layers=4, heads=3, hidden_dim=8)),
    ("gcn", dict(num_layers=4)),
]


@pytest.mark.parametrize(
    "gnn, network",
    [(gnn, {}) for gnn in GNN_TYPES] + ARCHITECTURES,
    ids=lambda v: str(v) if isinstance(v, str) else "-".join(f"{k}{x}" for k, x in v.items()),
)
def test_gradients_reach_every_parameter_in_one_ppo_update(gnn, network):
    model = _ppo(gnn, network=network)
    policy = model.policy
    assert not any(p.shape == (4, 4) for p in policy.parameters())  # SB3's action_net is gone
    optimized = {id(p) for group in policy.optimizer.param_groups for p in group["params"]}
    assert optimized == {id(p) for p in policy.parameters()}
    before = {name: p.detach().clone() for name, p in policy.named_parameters()}
    seen: dict[str, float] = {}
    step = policy.optimizer.step

    def recording_step(*args, **kwargs):
        for name, p in policy.named_parameters():
            grad = 0.0 if p.grad is None else float(p.grad.abs().sum())
            seen[name] = max(seen.get(name, 0.0), grad)
        return step(*args, **kwargs)

    policy.optimizer.step = recording_step
    model.learn(64)
    assert seen and all(np.isfinite(g) and g > 0 for g in seen.values()), seen
    changed = [n for n, p in policy.named_parameters() if not th.equal(p, before[n])]
    # The first attention's query is the abstract node's constant input row (its
    # is_abstract column), so its lin_r shifts every neighbour's score nearly alike: its
    # gradient is real but ~1e-10, below one float step of Adam's update here.
    frozen = set(before) - set(changed)
    network = policy.features_extractor.network
    if frozen:
        first = next(n for n, m in network.named_modules() if m is network._query_attention())
        assert all(f"{first}.lin_r." in n for n in frozen), frozen


@pytest.mark.parametrize("gnn", GNN_TYPES)
def test_each_gnn_trains_a_few_hundred_steps(gnn):
    model = _ppo(gnn)
    model.learn(256)
    assert model.num_timesteps >= 256


def test_maskable_ppo_trains_with_the_maskable_policy():
    model = _ppo(algo=MaskablePPO, policy=MaskableSATGraphPolicy)
    model.learn(128)
    obs, _ = model.env.envs[0].reset(seed=1)
    action, _ = model.predict(obs, action_masks=model.env.envs[0].unwrapped.action_masks())
    assert obs["action_mask"][int(action)] == 1


def test_save_load_round_trip_gives_identical_actions(tmp_path):
    for algo, policy in ((PPO, SATGraphPolicy), (MaskablePPO, MaskableSATGraphPolicy)):
        model = _ppo("hetero", algo, policy)
        model.learn(64)
        path = tmp_path / f"{algo.__name__}.zip"
        model.save(path)
        loaded = algo.load(path, device="cpu")
        assert loaded.policy.features_extractor.network.gnn == "hetero"
        _, observations = _observations(20, grid_size=7, num_targets=2, max_steps=40)
        batch = {k: np.stack([o[k] for o in observations]) for k in observations[0]}
        a, _ = model.predict(batch, deterministic=True)
        b, _ = loaded.predict(batch, deterministic=True)
        assert np.array_equal(a, b)
    model.policy.save(tmp_path / "policy.pt")
    alone = SATGraphPolicy.load(tmp_path / "policy.pt", device="cpu")
    assert alone.features_extractor.network.gnn == "hetero"


def test_a_model_trained_on_15x15_acts_on_11x11_and_21x21(rng):
    env = SATGraphEnv(grid_size=15, num_targets=2, max_steps=50)
    model = PPO(
        SATGraphPolicy,
        env,
        n_steps=64,
        batch_size=32,
        n_epochs=1,
        seed=0,
        policy_kwargs=dict(hidden_dim=16),
        device="cpu",
    )
    model.learn(64)
    # 11x11 through SB3's predict: re-pad to the model's padding.
    small = RepadObservation(SATGraphEnv(grid_size=11, num_targets=2), 226, 840)
    obs, _ = small.reset(seed=0)
    for _ in range(30):
        action, _ = model.predict(obs, deterministic=True)
        assert obs["action_mask"][int(action)] == 1
        obs, *_ = small.step(int(action))
    # 21x21 does not fit 226 nodes: predict_graph takes any padding.
    with pytest.raises(ValueError, match="max_nodes"):
        RepadObservation(SATGraphEnv(grid_size=21), 226, 840)
    big = SATGraphEnv(grid_size=21, num_targets=2)
    obs, _ = big.reset(seed=0)
    with pytest.raises(ValueError):
        model.predict(obs)  # SB3 refuses the other shape
    for _ in range(30):
        action = model.policy.predict_graph(obs)
        assert obs["action_mask"][int(action)] == 1
        obs, *_ = big.step(int(action))
    # Both routes agree on an 11x11 observation.
    raw, _ = SATGraphEnv(grid_size=11, num_targets=2).reset(seed=3)
    via_repad, _ = model.predict(repad_observation(raw, 226, 840), deterministic=True)
    assert int(via_repad) == int(model.policy.predict_graph(raw))


def test_bad_policy_options_raise():
    env = SATGraphEnv(grid_size=7)
    with pytest.raises(ValueError, match="gnn"):
        PPO(SATGraphPolicy, env, policy_kwargs=dict(gnn="transformer"))
    with pytest.raises(ValueError, match="hidden_dim"):
        PPO(SATGraphPolicy, env, policy_kwargs=dict(hidden_dim=0))
    with pytest.raises(ValueError, match="net_arch"):
        PPO(SATGraphPolicy, env, policy_kwargs=dict(net_arch=[64]))
    with pytest.raises(ValueError, match="observation_space"):
        PPO(SATGraphPolicy, gym.make("CartPole-v1"))


def test_max_target_xi_clips_what_the_network_sees(tmp_path):
    env = SATGraphEnv(grid_size=7, num_targets=3, max_steps=40)
    clipped = PPO(SATGraphPolicy, env, seed=0, device="cpu", policy_kwargs=dict(max_target_xi=2.0))
    plain = PPO(SATGraphPolicy, env, seed=0, device="cpu")
    plain.policy.load_state_dict(clipped.policy.state_dict())
    _, observations = _observations(8, seed=2, grid_size=7, num_targets=3, max_steps=40)
    batch = _batch(observations)
    batch["x"][:, :5, TARGET_XI] = th.tensor([0.5, 2.0, 7.0, 40.0, 900.0])
    original = batch["x"].clone()
    by_hand = {**batch, "x": batch["x"].clone()}
    by_hand["x"][..., TARGET_XI].clamp_(max=2.0)
    with th.no_grad():
        got = clipped.policy.features_extractor(batch)
        expected = plain.policy.features_extractor(by_hand)
        unclipped = plain.policy.features_extractor(batch)
    assert th.equal(batch["x"], original)  # the caller's observation is left alone
    assert th.allclose(got, expected, atol=1e-6)
    assert not th.allclose(got, unclipped, atol=1e-4)
    # The bound is part of the saved model.
    clipped.save(tmp_path / "m.zip")
    assert PPO.load(tmp_path / "m.zip").policy.features_extractor.max_target_xi == 2.0


@pytest.mark.parametrize("bound", [0.0, -1.0, float("inf"), float("nan"), "10", True])
def test_bad_max_target_xi_raises(bound):
    with pytest.raises(ValueError, match="max_target_xi"):
        PPO(SATGraphPolicy, SATGraphEnv(grid_size=7), policy_kwargs=dict(max_target_xi=bound))


def test_shipped_bounds_are_recorded_with_the_models():
    from sb3_satgraph.pretrained import MODELS_DIR, load_model, read_metadata

    for path in sorted(MODELS_DIR.glob("*.zip")):
        meta = read_metadata(path.with_suffix(".json"))
        bound = load_model(path, device="cpu").policy.features_extractor.max_target_xi
        recorded = meta.get("max_target_xi", {}).get("bound")
        assert bound == recorded, path.name
