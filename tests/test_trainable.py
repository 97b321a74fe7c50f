"""Every parameter of every buildable policy trains; the shipped models act as they did.

``tests/data/shipped_outputs.npz`` holds fixed observations (a random walk of
``SATGraph-SAT-v0`` and of ``SATGraph-Team-v0``, with the three extra channels) and each
shipped model's logits and deterministic actions on them, as written by the network
before the constant abstract row's attention was narrowed to its ``is_abstract`` column
(``hetero-search``, ``hetero-sat-prm``, ``hetero-track``, ``hetero-sat-team`` and their
``-seed2``, trained after that, by the current network; the PRM models on these lattice
observations, 4 of their 12 slots; the team models on the team walk's channels as the
team env builds them by default).
"""

from __future__ import annotations

import io
import itertools
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sb3_contrib import MaskablePPO
from stable_baselines3 import PPO

from sb3_satgraph.envs.observation import EXTRA_CHANNELS, IS_ABSTRACT
from sb3_satgraph.policies import GNN_TYPES, MaskableSATGraphPolicy, SATGraphPolicy
from sb3_satgraph.policies.networks import ABSTRACT_INPUTS, GATv2Conv, SATGraphNetwork
from sb3_satgraph.pretrained import available_models, load_pretrained, model_path

FIXTURE = Path(__file__).parent / "data" / "shipped_outputs.npz"
TINY = dict(grid_size=7, num_targets=2, max_steps=40)


def _walk(env: gym.Env, steps: int, seed: int) -> dict[str, np.ndarray]:
    """``steps`` observations of a random walk, stacked (a team's robots as samples)."""
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        out.append(obs)
        mask = np.asarray(obs["action_mask"])
        if mask.ndim == 1:
            action = int(rng.choice(np.flatnonzero(mask)))
        else:
            action = np.array([rng.choice(np.flatnonzero(m)) for m in mask])
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
    if np.ndim(out[0]["x"]) == 3:
        out = [{k: v[i] for k, v in o.items()} for o in out for i in range(len(o["x"]))]
    return {key: np.stack([o[key] for o in out]) for key in out[0]}


CONFIGURATIONS = [
    dict(gnn=gnn, abstract_input=abstract, heads=heads, channels=channels, team=team)
    for gnn, abstract, heads, channels, team in itertools.product(
        GNN_TYPES, ABSTRACT_INPUTS, (1, 2), ((), EXTRA_CHANNELS), (False, True)
    )
    # Heads only exist in the attention encoders.
    if not (gnn == "gcn" and heads > 1)
]


@pytest.mark.parametrize("maskable", [False, True])
@pytest.mark.parametrize("config", CONFIGURATIONS, ids=lambda c: "-".join(map(str, c.values())))
def test_every_parameter_gets_a_gradient(config, maskable):
    channels = list(config["channels"])
    if config["team"]:
        env = gym.make("SATGraph-Team-v0", num_robots=2, observation_channels=channels, **TINY)
    else:
        env = gym.make("SATGraph-SAT-v0", observation_channels=channels, **TINY)
    observations = _walk(env, 48, seed=1)
    # The space of one robot's graph: a team env's leading robot axis is split off.
    space = env.observation_space
    if config["team"]:
        space = gym.spaces.Dict(
            {
                k: gym.spaces.Box(s.low[0], s.high[0], s.shape[1:], s.dtype)
                for k, s in space.spaces.items()
            }
        )
    policy_class = MaskableSATGraphPolicy if maskable else SATGraphPolicy
    policy = policy_class(
        space,
        gym.spaces.Discrete(4),
        lambda _: 1e-3,
        gnn=config["gnn"],
        hidden_dim=16,
        heads=config["heads"],
        abstract_input=config["abstract_input"],
        observation_channels=channels,
        team_column=config["team"],
    )
    policy.set_training_mode(True)
    obs = {k: th.as_tensor(v) for k, v in observations.items()}
    actions = th.as_tensor(np.argmax(observations["action_mask"], axis=1))
    kwargs = {"action_masks": observations["action_mask"]} if maskable else {}
    values, log_prob, entropy = policy.evaluate_actions(obs, actions, **kwargs)
    # Weights on every term of PPO's loss: the score MLP, the critic and value head.
    (values.sum() + log_prob.sum() + 0.01 * entropy.sum()).backward()
    dead = [
        name
        for name, p in policy.named_parameters()
        if p.grad is None or not bool(p.grad.abs().sum() > 0)
    ]
    assert not dead, dead
    if config["gnn"] != "gcn" and config["abstract_input"] == "constant":
        # The constant row's attention reads its is_abstract column only.
        gat = policy.features_extractor.network._query_attention()
        assert gat.lin_r.weight.shape[1] == 1 and gat.res.weight.shape[1] == 1


def test_separate_actor_and_critic_networks_are_refused():
    env = gym.make("SATGraph-SAT-v0", **TINY)
    with pytest.raises(ValueError, match="share_features_extractor"):
        PPO(SATGraphPolicy, env, policy_kwargs=dict(share_features_extractor=False))
    with pytest.raises(ValueError, match="share_features_extractor"):
        MaskablePPO(MaskableSATGraphPolicy, env, policy_kwargs=dict(share_features_extractor=False))


def test_a_saved_full_width_constant_query_loads_to_the_same_outputs():
    """A state dict with the constant row's full-width lin_r / residual (as saved before
    the narrowing) loads by keeping their is_abstract column: same outputs."""
    network = SATGraphNetwork("static_attention", hidden_dim=8, in_dim=9)
    state = network.state_dict()
    prefix = next(n for n, m in network.named_modules() if isinstance(m, GATv2Conv))
    for part in ("lin_r", "res"):
        narrow = state[f"{prefix}.{part}.weight"]
        wide = th.randn(narrow.shape[0], 9)
        wide[:, IS_ABSTRACT] = narrow[:, 0]
        state[f"{prefix}.{part}.weight"] = wide
    fresh = SATGraphNetwork("static_attention", hidden_dim=8, in_dim=9)
    fresh.load_state_dict(state)
    for name, value in network.state_dict().items():
        assert th.equal(fresh.state_dict()[name], value), name
    # The scoring MLP's output bias of older saves is dropped.
    fresh.load_state_dict({**state, "score.2.bias": th.zeros(1)})


@pytest.fixture(scope="module")
def reference():
    return dict(np.load(FIXTURE))


@pytest.mark.parametrize("name", sorted(available_models()))
def test_shipped_models_act_as_before(reference, name):
    model = load_pretrained(name)
    meta = available_models()[name]
    group = "team" if meta.get("team_column") else "single"
    obs = {
        key.split("/", 1)[1]: value
        for key, value in reference.items()
        if key.startswith(f"{group}/")
    }
    if not meta.get("observation_channels"):
        obs["x"] = obs["x"][..., :6]
    tensors = {k: th.as_tensor(v) for k, v in obs.items()}
    with th.no_grad():
        features = model.policy.extract_features(tensors, model.policy.pi_features_extractor)
    # The same action probabilities: the saved output bias of the scoring MLP (a shift of
    # every unmasked logit alike) is dropped on load.
    probabilities = th.softmax(features[:, :4], dim=1).numpy()
    before = th.softmax(th.as_tensor(reference[f"logits/{name}"]), dim=1).numpy()
    np.testing.assert_allclose(probabilities, before, atol=1e-6)
    log_probabilities = th.log_softmax(features[:, :4], dim=1).numpy()
    log_before = th.log_softmax(th.as_tensor(reference[f"logits/{name}"]), dim=1).numpy()
    allowed = obs["action_mask"] > 0.5
    np.testing.assert_allclose(log_probabilities[allowed], log_before[allowed], atol=1e-5)
    assert np.array_equal(model.policy.predict_graph(obs), reference[f"actions/{name}"])


def test_an_older_save_keeps_training():
    """static_attention-sat was saved with the scoring MLP's output bias and a full-width
    constant query: its optimizer state loads into the new layout and steps."""
    with zipfile.ZipFile(model_path("static_attention-sat")) as archive:
        saved = th.load(io.BytesIO(archive.read("policy.optimizer.pth")), weights_only=True)
    model = load_pretrained("static_attention-sat")
    params = list(model.policy.parameters())
    assert len(saved["param_groups"][0]["params"]) == len(params) + 1
    model.policy.optimizer.load_state_dict(saved)
    for p in params:
        p.grad = th.ones_like(p)
    model.policy.optimizer.step()
    for p in params:
        state = model.policy.optimizer.state[p]
        assert state["exp_avg"].shape == p.shape
