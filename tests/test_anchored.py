"""AnchoredPPO: the KL penalty towards the starting policy and the critic warm-up."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.policies import SATGraphPolicy
from sb3_satgraph.training.anchored import AnchoredPPO, categorical_kl
from sb3_satgraph.training.buffers import GraphRolloutBuffer

ENV_KWARGS = dict(grid_size=5, max_steps=30, num_targets=1)
TINY = dict(
    n_steps=64,
    batch_size=32,
    n_epochs=2,
    policy_kwargs=dict(hidden_dim=16),
    rollout_buffer_class=GraphRolloutBuffer,
    device="cpu",
    seed=3,
)


def _env(seed: int = 0):
    return make_vec_env(SATGraphEnv, n_envs=2, seed=seed, env_kwargs=ENV_KWARGS)


def _model(**options) -> AnchoredPPO:
    return AnchoredPPO(SATGraphPolicy, _env(), **{**TINY, **options})


def _observations(n: int = 64) -> dict[str, th.Tensor]:
    env = SATGraphEnv(**ENV_KWARGS)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=11)
    out = []
    for _ in range(n):
        out.append(obs)
        valid = np.flatnonzero(obs["action_mask"])
        obs, _, terminated, truncated, _ = env.step(int(rng.choice(valid)))
        if terminated or truncated:
            obs, _ = env.reset()
    return {key: th.as_tensor(np.stack([o[key] for o in out])).float() for key in out[0]}


def _logits(policy, obs) -> th.Tensor:
    with th.no_grad():
        return AnchoredPPO._actor_logits(policy, obs)


def test_categorical_kl_is_zero_for_equal_logits_and_ignores_masked_directions():
    logits = th.tensor([[0.3, -1e8, 1.0, -0.5], [2.0, 0.0, -1e8, -1e8]])
    assert th.allclose(categorical_kl(logits, logits), th.zeros(2), atol=1e-6)
    moved = logits.clone()
    moved[0, 0] += 1.0
    kl = categorical_kl(logits, moved)
    assert kl[0] > 0 and kl[1].abs() < 1e-6
    assert th.isfinite(kl).all()


def test_anchor_kl_is_zero_at_the_start_and_positive_once_the_policy_moves():
    model = _model(kl_anchor_coef=0.1, learning_rate=1e-2, n_epochs=4)
    obs = _observations()
    model.anchor_policy = model.build_anchor()
    assert float(model.anchor_kl(obs)) == pytest.approx(0.0, abs=1e-7)
    model.learn(128)
    assert float(model.anchor_kl(obs)) > 1e-5
    assert "train/anchor_kl" in model.logger.name_to_value
    # The anchor stays frozen: it is still the policy training started from.
    assert all(not p.requires_grad for p in model.anchor_policy.parameters())


def _drift(coef: float) -> float:
    model = _model(kl_anchor_coef=coef, learning_rate=1e-2, n_epochs=4)
    obs = _observations()
    start = _logits(model.policy, obs)
    model.learn(256)
    return float(categorical_kl(start, _logits(model.policy, obs)).mean())


def test_a_huge_anchor_coefficient_keeps_the_policy_closer_to_its_start():
    free, held = _drift(0.0), _drift(1000.0)
    assert free > 0
    assert held < 0.2 * free


def test_critic_warmup_leaves_the_policy_unchanged_and_trains_the_critic():
    model = _model(critic_warmup_updates=2, learning_rate=3e-3)
    obs = _observations()
    before = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
    logits = _logits(model.policy, obs)
    model.learn(2 * 128)  # two rollouts of 2 envs x 64 steps: both warm-up
    assert model.warmup_done == 2
    assert th.equal(_logits(model.policy, obs), logits)
    changed = {name for name, p in model.policy.named_parameters() if not th.equal(p, before[name])}
    critic = {id(p) for p in model._critic_only_parameters(obs)}
    named = dict(model.policy.named_parameters())
    assert changed and all(id(named[name]) in critic for name in changed)
    assert "value_net.weight" in changed  # SB3's value head is among the critic's
    model.learn(128, reset_num_timesteps=False)  # the third rollout moves the policy
    moved = _logits(model.policy, obs)
    assert not th.equal(moved, logits) and model.warmup_done == 2
    model.learn(128)  # a fresh run warms its critic up again
    assert model.warmup_done == 1 and th.equal(_logits(model.policy, obs), moved)


def test_with_no_anchor_and_no_warmup_the_updates_are_ppos():
    obs = _observations()
    out = []
    for algo in (PPO, AnchoredPPO):
        model = algo(SATGraphPolicy, _env(), **TINY)
        model.learn(128)
        out.append(_logits(model.policy, obs))
    assert th.allclose(out[0], out[1], atol=1e-6)


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("kl_anchor_coef", -0.1),
        ("kl_anchor_coef", float("nan")),
        ("kl_anchor_coef", "1"),
        ("critic_warmup_updates", -1),
        ("critic_warmup_updates", 1.5),
        ("anchor_path", 3),
    ],
)
def test_bad_options_are_refused_naming_the_option(option, value):
    with pytest.raises(ValueError, match=option):
        _model(**{option: value})


def test_a_saved_model_keeps_its_options_and_anchors_to_a_file(tmp_path):
    start = _model()
    start.save(tmp_path / "start.zip")
    model = _model(kl_anchor_coef=0.5, anchor_path=str(tmp_path / "start.zip"))
    model.learn(128)
    obs = _observations()
    # The anchor is the file's policy: the start, which the model has moved away from.
    assert th.allclose(_logits(model.anchor_policy, obs), _logits(start.policy, obs))
    model.save(tmp_path / "trained.zip")
    from sb3_satgraph.safe_load import load_for_training

    loaded = load_for_training(AnchoredPPO, tmp_path / "trained.zip", env=_env(), device="cpu")
    assert loaded.kl_anchor_coef == 0.5 and loaded.anchor_path == str(tmp_path / "start.zip")
    assert loaded.anchor_policy is None  # rebuilt from the file when training resumes
    with pytest.raises(ValueError, match="kl_anchor_coef"):
        load_for_training(AnchoredPPO, tmp_path / "trained.zip", kl_anchor_coef=-1.0)


def test_the_zoo_knows_ppo_anchor_and_its_options():
    from rl_zoo3.utils import ALGOS

    from sb3_satgraph.training import register_with_zoo

    register_with_zoo()
    assert ALGOS["ppo_anchor"] is AnchoredPPO
    parameters = inspect.signature(AnchoredPPO.__init__).parameters
    for name in ("kl_anchor_coef", "critic_warmup_updates", "anchor_path", "n_steps", "clip_range"):
        assert name in parameters


def test_satgraph_train_ppo_anchor_anchors_to_the_i_file(tmp_path):
    import json
    import subprocess
    import sys
    import zipfile
    from pathlib import Path

    import gymnasium as gym

    env_kwargs = dict(grid_size=5, max_steps=30, num_targets=1)
    env = make_vec_env(lambda: gym.make("SATGraph-Track-v0", **env_kwargs), n_envs=2)
    start = tmp_path / "start.zip"
    PPO(SATGraphPolicy, env, **{**TINY, "policy_kwargs": dict(hidden_dim=16)}).save(start)
    command = [
        str(Path(sys.executable).parent / "satgraph-train"),
        *("--algo", "ppo_anchor", "--env", "SATGraph-Track-v0", "--conf-file", "ppo_anchor"),
        *("-i", str(start), "-n", "96", "--seed", "1", "-f", str(tmp_path / "logs")),
        *("--eval-freq", "-1", "--env-kwargs", "grid_size:5", "max_steps:30", "num_targets:1"),
        *("-params", "n_envs:2", "n_steps:16", "batch_size:32", "n_epochs:1"),
        "critic_warmup_updates:1",
    ]
    done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    # Three rollouts: the first trains the critic only, the next ones log the anchor term.
    assert "anchor_kl" in done.stdout and "critic_warmup" in done.stdout
    run = tmp_path / "logs" / "ppo_anchor" / "SATGraph-Track-v0_1"
    with zipfile.ZipFile(run / "SATGraph-Track-v0.zip") as archive:
        data = json.loads(archive.read("data"))
    assert data["anchor_path"] == str(start) and data["kl_anchor_coef"] == 0.2
    assert data["warmup_done"] == 1 and "anchor_policy" not in data
