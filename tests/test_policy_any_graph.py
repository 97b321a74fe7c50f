"""The policy on graphs beyond the lattice (MODEL.md 12): K move slots, any neighbours."""

from __future__ import annotations

import gymnasium as gym
import networkx as nx
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from sb3_satgraph.envs import SATGraphEnv
from sb3_satgraph.policies import SATGraphNetwork, SATGraphPolicy, decode_observation
from sb3_satgraph.pretrained import load_pretrained
from sb3_satgraph.pretrained_env import make_pretrained_env
from sb3_satgraph.training.buffers import GraphRolloutBuffer


def _prm_env(**options):
    return SATGraphEnv(graph="prm", grid_size=9, num_targets=2, max_steps=40, **options)


def _walk(env, steps: int, seed: int = 0) -> dict[str, th.Tensor]:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(steps):
        rows.append(obs)
        obs, *_ = env.step(int(rng.choice(np.flatnonzero(obs["action_mask"]))))
    return {k: th.as_tensor(np.stack([r[k] for r in rows])) for k in rows[0]}


def test_the_fast_path_equals_the_reference_with_k_slots():
    env = _prm_env()
    obs = _walk(env, 8)
    slots = env.action_space.n
    assert obs["neighbors"].shape[1] == slots > 4
    network = SATGraphNetwork("hetero", hidden_dim=16, num_layers=4)
    logits, latent = network(decode_observation(obs))
    reference_logits, reference_latent = network.reference(decode_observation(obs))
    assert logits.shape == (8, slots)
    mask = obs["action_mask"] > 0.5
    th.testing.assert_close(logits[mask], reference_logits[mask], atol=1e-5, rtol=1e-5)
    th.testing.assert_close(latent, reference_latent, atol=1e-5, rtol=1e-5)


def test_ppo_trains_on_prm_graphs_and_acts_on_valid_slots():
    env = _prm_env()
    model = PPO(
        SATGraphPolicy,
        env,
        n_steps=64,
        batch_size=32,
        n_epochs=1,
        seed=0,
        policy_kwargs=dict(hidden_dim=16),
        rollout_buffer_class=GraphRolloutBuffer,
        device="cpu",
    )
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(128)
    changed = [not th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True)]
    assert sum(changed) >= len(changed) - 1  # all but possibly the constant query's lin_r
    obs, _ = env.reset(seed=3)
    for _ in range(20):
        action, _ = model.predict(obs, deterministic=False)
        assert obs["action_mask"][int(action)] == 1
        obs, *_ = env.step(int(action))


def test_a_lattice_model_acts_zero_shot_on_other_graphs():
    model = load_pretrained("hetero-sat")
    lattice_env = make_pretrained_env("hetero-sat")
    for options in (
        dict(graph="prm", grid_size=11),
        dict(graph=_waypoint_graph()),
    ):
        env = make_pretrained_env("hetero-sat", **options, max_steps=30)
        assert env.action_space.n != lattice_env.action_space.n
        obs, _ = env.reset(seed=1)
        for _ in range(30):
            action = model.policy.predict_graph(obs)
            assert obs["action_mask"][int(action)] == 1
            obs, _, terminated, truncated, _ = env.step(int(action))
            if terminated or truncated:
                break


def _waypoint_graph() -> nx.Graph:
    graph = nx.random_geometric_graph(60, 0.22, seed=4)
    for _, data in graph.nodes(data=True):
        data["pos"] = tuple(40.0 * np.asarray(data["pos"]))
    return graph


def test_the_policy_refuses_an_action_space_that_is_not_its_slots():
    env = _prm_env()
    with pytest.raises(ValueError, match="Discrete"):
        SATGraphPolicy(env.observation_space, gym.spaces.Discrete(4), lambda _: 1e-3)


def test_a_prm_model_loads_safely_to_the_same_actions(tmp_path):
    from sb3_satgraph.safe_load import safe_load

    env = _prm_env()
    model = PPO(
        SATGraphPolicy,
        env,
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        seed=0,
        policy_kwargs=dict(hidden_dim=16),
        device="cpu",
    )
    model.save(tmp_path / "prm.zip")
    loaded = safe_load(tmp_path / "prm.zip")
    assert loaded.action_space == env.action_space
    obs, _ = env.reset(seed=2)
    assert model.policy.predict_graph(obs) == loaded.policy.predict_graph(obs)


def test_satgraph_eval_sets_a_graph_file_and_a_ros_map(tmp_path, capsys):
    from sb3_satgraph.cli.evaluate import main as eval_main
    from sb3_satgraph.world.ros_map import BUILDING_MAP

    graph_file = tmp_path / "waypoints.graphml"
    waypoints = _waypoint_graph()
    for _, data in waypoints.nodes(data=True):  # GraphML stores scalars: x and y
        data["x"], data["y"] = (float(v) for v in data.pop("pos"))
    nx.write_graphml(waypoints, graph_file)
    for option in (f"graph={graph_file}", "graph=prm", f"obstacles={BUILDING_MAP}"):
        out = tmp_path / option.split("=")[0] / str(len(option))
        argv = ["--scenario", "demo", "--agents", "greedy,hetero:sat", "--episodes", "1"]
        argv += ["--workers", "1", "--set", option, "--set", "max_steps=8", "--out", str(out)]
        if option.startswith("obstacles"):
            argv += ["--set", "resolution=1.5", "--set", "sensor_range=2.2"]
        assert eval_main(argv) == 0, capsys.readouterr().err
        assert (out / "episodes.csv").is_file()
