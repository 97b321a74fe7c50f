"""Training one policy shared by a team (MODEL.md 11): the joint env, TeamVecEnv, rl-zoo."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.envs import TEAM_ENV_IDS, SATGraphTeamEnv, TeamJointEnv, is_team_env_id
from sb3_satgraph.envs.vec_env import TeamVecEnv

BIN = Path(sys.executable).parent
TINY = dict(grid_size=7, num_targets=2, max_steps=5)


def _team_vec_env(n_envs: int, num_robots: int, seed: int = 3, **options) -> TeamVecEnv:
    return make_vec_env(
        "SATGraph-Team-v0",
        n_envs=n_envs,
        seed=seed,
        vec_env_cls=TeamVecEnv,
        env_kwargs={**TINY, "num_robots": num_robots, **options},
    )


def test_the_team_id_builds_the_joint_env():
    assert is_team_env_id("SATGraph-Team-v0") and not is_team_env_id("SATGraph-SAT-v0")
    assert TEAM_ENV_IDS["SATGraph-Team-v0"]["num_robots"] == 2
    env = gym.make("SATGraph-Team-v0", **TINY)
    joint = env.unwrapped
    assert isinstance(joint, TeamJointEnv) and joint.num_robots == 2
    assert joint.observation_space["x"].shape == (2, 50, 7)
    assert joint.action_space == gym.spaces.MultiDiscrete([4, 4])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(joint)
    obs, info = env.reset(seed=0)
    assert info["invalid_actions"].shape == (2,) and joint.action_masks().shape == (2, 4)
    with pytest.raises(ValueError, match="one direction per robot"):
        env.step(np.array([0, 0, 0]))


def test_team_vec_env_has_a_slot_per_robot_and_resets_each_team_as_one():
    k, r = 2, 3
    venv = _team_vec_env(k, r)
    assert venv.num_envs == k * r
    assert venv.observation_space["x"].shape == (50, 7)
    assert venv.action_space == gym.spaces.Discrete(4)
    assert venv.env_is_wrapped(Monitor) == [True] * (k * r)
    # Team env k is seeded with seed + k, as DummyVecEnv seeds env k; slot k * R + i
    # is robot i of it.
    refs = [SATGraphTeamEnv(num_robots=r, **TINY) for _ in range(k)]
    expected = [ref.reset(seed=3 + j)[0] for j, ref in enumerate(refs)]
    obs = venv.reset()
    for slot in range(k * r):
        team, robot = divmod(slot, r)
        for key in obs:
            assert np.array_equal(obs[key][slot], expected[team][f"robot_{robot}"][key])
    masks = venv.env_method("action_masks")
    assert [m.tolist() for m in masks] == [list(row > 0) for row in obs["action_mask"]]
    assert venv.get_attr("num_robots") == [r] * (k * r)

    rng = np.random.default_rng(0)
    for t in range(1, 2 * TINY["max_steps"] + 1):
        actions = np.array([rng.choice(np.flatnonzero(m)) for m in obs["action_mask"]])
        obs, rewards, dones, infos = venv.step(actions)
        ref_steps = [
            ref.step({f"robot_{i}": int(actions[j * r + i]) for i in range(r)})
            for j, ref in enumerate(refs)
        ]
        for slot in range(k * r):
            team, robot = divmod(slot, r)
            ref_obs, ref_rewards, _, _, ref_infos = ref_steps[team]
            agent = f"robot_{robot}"
            assert rewards[slot] == np.float32(ref_rewards[agent])  # the team's reward
            assert np.array_equal(infos[slot]["robot"], ref_infos[agent]["robot"])
            assert infos[slot]["invalid_action"] == ref_infos[agent]["invalid_action"]
            assert infos[slot]["TimeLimit.truncated"] == dones[slot]
            if dones[slot]:
                terminal = infos[slot]["terminal_observation"]
                assert np.array_equal(terminal["x"], ref_obs[agent]["x"])
                assert infos[slot]["episode"]["l"] == TINY["max_steps"]
        assert dones.tolist() == [t % TINY["max_steps"] == 0] * (k * r)
        if dones.all():
            # Every team starts its next episode at once, from its own generator.
            after = [ref.reset()[0] for ref in refs]
            for slot in range(k * r):
                team, robot = divmod(slot, r)
                assert np.array_equal(obs["x"][slot], after[team][f"robot_{robot}"]["x"])


def test_team_vec_env_refuses_other_envs():
    with pytest.raises(ValueError, match="TeamJointEnv"):
        TeamVecEnv([lambda: SATGraphEnv(**TINY)])
    with pytest.raises(ValueError, match="same num_robots"):
        TeamVecEnv([lambda r=r: TeamJointEnv(num_robots=r, **TINY) for r in (2, 3)])


def test_the_policy_refuses_the_joint_observation():
    from sb3_satgraph.policies import SATGraphPolicy

    joint = TeamJointEnv(num_robots=2, **TINY)
    with pytest.raises(ValueError, match="TeamVecEnv"):
        SATGraphPolicy(
            joint.observation_space, gym.spaces.Discrete(4), lambda _: 1e-3, team_column=True
        )


def test_maskable_ppo_trains_on_the_team_slots():
    from sb3_contrib import MaskablePPO

    from sb3_satgraph.policies import MaskableSATGraphPolicy

    venv = _team_vec_env(1, 2, max_steps=20)
    model = MaskablePPO(
        MaskableSATGraphPolicy,
        venv,
        n_steps=16,
        batch_size=16,
        n_epochs=1,
        policy_kwargs=dict(hidden_dim=8, team_column=True),
        seed=0,
        device="cpu",
    )
    model.learn(32)
    assert model.num_timesteps == 32  # 16 steps of 2 robots


def _satgraph_train(tmp_path, *extra: str) -> subprocess.CompletedProcess:
    command = [
        str(BIN / "satgraph-train"),
        "--algo",
        "ppo",
        "--env",
        "SATGraph-Team-v0",
        "--seed",
        "1",
        "-f",
        str(tmp_path / "logs"),
        "--env-kwargs",
        "grid_size:7",
        "max_steps:40",
        "num_targets:2",
        "num_robots:2",
        "reward_scale:0.1",
        "-params",
        "n_envs:1",
        "n_steps:64",
        "batch_size:32",
        "n_epochs:1",
        "policy_kwargs:dict(hidden_dim=16, team_column=True)",
        *extra,
    ]
    return subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600)


def test_satgraph_train_trains_a_shared_team_policy(tmp_path):
    done = _satgraph_train(tmp_path, "-n", "256", "--eval-freq", "128", "--eval-episodes", "2")
    assert done.returncode == 0, done.stderr[-3000:]
    run = tmp_path / "logs" / "ppo" / "SATGraph-Team-v0_1"
    model_file = run / "SATGraph-Team-v0.zip"
    assert model_file.is_file() and (run / "evaluations.npz").is_file()
    # 256 robot steps of 2 robots: 128 team steps, 3 whole 40-step team episodes.
    monitor = (run / "0.monitor.csv").read_text().splitlines()
    assert monitor[1] == "r,l,t,search_entropy,track_entropy,n_discovered,num_targets"
    assert len(monitor) == 2 + 3
    assert "num_robots: 2" in (run / "SATGraph-Team-v0" / "config.yml").read_text()

    # The saved model says team: its policy reads the team column.
    with zipfile.ZipFile(model_file) as archive:
        data = json.loads(archive.read("data"))
    assert data["policy_kwargs"]["team_column"] is True
    from sb3_satgraph.pretrained import load_model

    model = load_model(model_file)
    assert model.policy.features_extractor.team_column is True
    assert model.num_timesteps == 256

    # It moves every robot of a team within the masks (sampled moves too).
    env = SATGraphTeamEnv(grid_size=7, max_steps=30, num_targets=2, num_robots=2)
    observations, _ = env.reset(seed=5)
    while env.agents:
        moves = {}
        for agent, obs in observations.items():
            move = int(model.policy.predict_graph(obs, deterministic=False))
            assert obs["action_mask"][move] == 1, agent
            moves[agent] = move
        observations, *_ = env.step(moves)

    # ... and the harness plays it for any team size (a zero team column at R = 1).
    from sb3_satgraph.evaluation import evaluate

    result = evaluate(
        "team-21",
        agents=[str(model_file), "greedy"],
        episodes=1,
        workers=1,
        out=tmp_path / "eval",
        overrides={"grid_size": 7, "max_steps": 10, "num_targets": 2, "obstacles": "empty"},
        progress=False,
        make_plots=False,
    )
    team = result.episodes[result.episodes["agent"] == str(model_file)]
    assert sorted(team["num_robots"]) == [1, 2, 4]


def test_satgraph_train_refuses_subprocesses_for_a_team(tmp_path):
    done = _satgraph_train(tmp_path, "-n", "64", "--vec-env", "subproc")
    assert done.returncode == 2
    assert "satgraph-train: error: --vec-env subproc" in done.stderr


def test_satgraph_enjoy_points_a_team_to_satgraph_eval(tmp_path):
    done = subprocess.run(
        [str(BIN / "satgraph-enjoy"), "--algo", "ppo", "--env", "SATGraph-Team-v0"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "satgraph-eval" in done.stderr


def test_rl_zoo_builds_team_vec_envs_and_team_trials_only_for_team_ids(tmp_path):
    import argparse

    import optuna
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.exp_manager import ExperimentManager
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_satgraph.training import register_with_zoo
    from sb3_satgraph.training.experiment import SATGraphExperimentManager
    from sb3_satgraph.training.zoo import TEAM_COLUMN_ATTR

    register_with_zoo()
    trial = dict(
        batch_size_pow=5,
        n_steps_pow=6,
        one_minus_gamma=0.01,
        one_minus_gae_lambda=0.05,
        learning_rate=1e-4,
        ent_coef=0.0,
        clip_range=0.2,
        n_epochs=1,
        max_grad_norm=0.5,
        gnn="hetero",
        hidden_dim=32,
    )

    def manager(env_id: str, vec_env: str = "dummy") -> SATGraphExperimentManager:
        return SATGraphExperimentManager(
            argparse.Namespace(), "ppo", env_id, str(tmp_path), vec_env_type=vec_env
        )

    assert manager("SATGraph-SAT-v0").vec_env_class is DummyVecEnv  # not a team
    assert manager("SATGraph-Team-v0").vec_env_class is TeamVecEnv
    # rl-zoo's own class and tables are left as they are.
    assert ExperimentManager.default_vec_env_cls is None
    converted = hyperparams_opt.HYPERPARAMS_CONVERTER["ppo"](dict(trial))
    assert "team_column" not in converted["policy_kwargs"]
    # A team trial (the manager's objective sets the attribute) samples team_column.
    sampler = hyperparams_opt.HYPERPARAMS_SAMPLER["ppo"]
    study = optuna.create_study()
    for team in (False, True):
        ask = study.ask()
        if team:
            ask.set_user_attr(TEAM_COLUMN_ATTR, True)
        sampled = sampler(ask, 1, 1, {})
        assert sampled["policy_kwargs"].get("team_column", False) is team
    with pytest.raises(ValueError, match="--vec-env subproc"):
        manager("SATGraph-Team-v0", "subproc")
