"""The Gymnasium environment: API, observation, determinism, rewards and termination."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_satgraph import ENV_IDS, SATGraphEnv
from sb3_satgraph.envs.observation import DX, DY, IS_ABSTRACT, IS_ROBOT, SEARCH_ENTROPY, TARGET_XI
from sb3_satgraph.world import model

from .conftest import random_valid_action


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_registered_envs_pass_gymnasium_check_env(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)
    env.close()


def test_sb3_check_env_warns_only_about_the_specified_2d_shapes():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(SATGraphEnv(task="sat", num_targets=3))
    messages = [str(w.message) for w in caught]
    # MODEL.md 7 fixes x as (max_nodes, 6) and edge_index as (2, max_edges); SB3 warns
    # about any 2-D Box. Nothing else may warn.
    assert all("unconventional shape" in m for m in messages), messages
    assert {m.split()[2] for m in messages} <= {"x", "edge_index"}


def test_observation_content(rng):
    env = SATGraphEnv(task="sat", num_targets=5, grid_size=11)
    obs, info = env.reset(seed=5)
    for _ in range(120):
        obs, _, _, _, info = env.step(random_valid_action(obs["action_mask"], rng))
        assert env.observation_space.contains(obs)
    world = env.world
    n = world.graph.num_nodes
    x = obs["x"]
    assert obs["node_mask"][: n + 1].all() and not obs["node_mask"][n + 1 :].any()
    assert x[n].tolist() == [0, 0, 0, 1, 0, 0] and not x[n + 1 :].any()
    assert x[:, IS_ROBOT].sum() == 1 and x[int(obs["robot"][0]), IS_ROBOT] == 1
    assert x[:, IS_ABSTRACT].sum() == 1
    assert np.allclose(x[:n, SEARCH_ENTROPY], world.search_entropy)
    xi = sum(
        model.belief_entropy(world.beliefs[j]) * (world.beliefs[j] > 0)
        for j in np.flatnonzero(world.known)
    )
    assert np.allclose(x[:n, TARGET_XI], xi, atol=1e-5)
    offsets = (world.graph.positions - world.graph.positions[world.robot]) / 77.0
    assert np.allclose(x[:n, DX], offsets[:, 0], atol=1e-6)
    assert np.allclose(x[:n, DY], offsets[:, 1], atol=1e-6)
    e = world.graph.num_edges
    assert np.array_equal(obs["edge_index"][:, :e], world.graph.edge_index)
    assert obs["edge_mask"][:e].all() and not obs["edge_mask"][e:].any()
    robot = int(obs["robot"][0])
    assert np.array_equal(obs["neighbors"], world.graph.neighbors[robot])
    assert np.array_equal(obs["action_mask"], (world.graph.neighbors[robot] >= 0))
    assert np.array_equal(env.action_masks(), obs["action_mask"] > 0)
    assert info["robot"].tolist() == world.graph.cells[robot].tolist()
    # Padded to the config's largest count (a fixed shape for vector envs), -1 rows after.
    assert info["targets"].shape == (env.config.max_targets, 2)
    m = world.num_targets
    assert np.array_equal(info["targets"][:m], world.graph.cells[world.targets])
    assert (info["targets"][m:] == -1).all()


def test_fresh_arrays_every_step():
    env = SATGraphEnv(num_targets=2)
    first, _ = env.reset(seed=0)
    snapshot = {k: v.copy() for k, v in first.items()}
    second, *_ = env.step(int(np.flatnonzero(first["action_mask"])[0]))
    for key in first:
        assert not np.shares_memory(first[key], second[key]), key
        assert np.array_equal(first[key], snapshot[key]), key
    second["x"][:] = 7.0
    assert not np.any(env.world.search_entropy == 7.0)


def _rollout(env_id, seed, policy_seed, steps, **options):
    env = gym.make(env_id, **options)
    rng = np.random.default_rng(policy_seed)
    obs, info = env.reset(seed=seed)
    observations, targets, rewards = [obs], [info["targets"]], []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(
            random_valid_action(obs["action_mask"], rng)
        )
        observations.append(obs)
        targets.append(info["targets"])
        rewards.append(reward)
        if terminated or truncated:
            break
    return observations, np.array(targets), np.array(rewards)


def test_same_seed_same_episode():
    a = _rollout("SATGraph-SAT-v0", seed=42, policy_seed=1, steps=200)
    b = _rollout("SATGraph-SAT-v0", seed=42, policy_seed=1, steps=200)
    for oa, ob in zip(a[0], b[0], strict=False):
        for key in oa:
            assert np.array_equal(oa[key], ob[key])
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    c = _rollout("SATGraph-SAT-v0", seed=43, policy_seed=1, steps=200)
    assert not np.array_equal(a[0][0]["x"], c[0][0]["x"])


@pytest.mark.parametrize("p_detect", [1.0, 0.5])
def test_different_actions_same_seed_same_target_trajectories(p_detect):
    a = _rollout("SATGraph-v0", 7, 1, 300, num_targets=6, p_detect=p_detect)
    b = _rollout("SATGraph-v0", 7, 2, 300, num_targets=6, p_detect=p_detect)
    assert not np.array_equal(a[0][-1]["robot"], b[0][-1]["robot"]) or not np.array_equal(
        a[2], b[2]
    )
    assert np.array_equal(a[1], b[1])
    assert np.array_equal(a[0][0]["x"], b[0][0]["x"])  # same map and start


def test_reset_without_seed_continues_the_seeded_sequence():
    env_a, env_b = SATGraphEnv(), SATGraphEnv()
    env_a.reset(seed=3)
    env_b.reset(seed=3)
    oa, _ = env_a.reset()
    ob, _ = env_b.reset()
    assert np.array_equal(oa["x"], ob["x"])


def test_reward_is_entropy_removed(rng):
    env = SATGraphEnv(task="sat", num_targets=4, w_search=1.0, w_track=1.0)
    obs, info = env.reset(seed=9)
    for _ in range(200):
        before = info["search_entropy"] + info["track_entropy"]
        obs, reward, _, _, info = env.step(random_valid_action(obs["action_mask"], rng))
        after = info["search_entropy"] + info["track_entropy"]
        assert np.isclose(reward, before - after)
    weighted = SATGraphEnv(task="sat", num_targets=4, w_search=0.5, w_track=2.0, reward_scale=0.1)
    obs, info = weighted.reset(seed=9)
    for _ in range(50):
        prev = info
        obs, reward, _, _, info = weighted.step(random_valid_action(obs["action_mask"], rng))
        expected = 0.5 * (prev["search_entropy"] - info["search_entropy"]) + 2.0 * (
            prev["track_entropy"] - info["track_entropy"]
        )
        assert np.isclose(reward, 0.1 * expected)


def test_task_specific_terms(rng):
    search = SATGraphEnv(task="search", num_targets=3)
    obs, info = search.reset(seed=0)
    track = SATGraphEnv(task="track", num_targets=3)
    tobs, tinfo = track.reset(seed=0)
    assert tinfo["n_discovered"] == 3 and tinfo["search_entropy"] == 0.0
    assert not tobs["x"][:, SEARCH_ENTROPY].any()
    for _ in range(100):
        prev = info
        obs, reward, *_, info = search.step(random_valid_action(obs["action_mask"], rng))
        assert np.isclose(reward, prev["search_entropy"] - info["search_entropy"])
        tprev = tinfo
        tobs, treward, *_, tinfo = track.step(random_valid_action(tobs["action_mask"], rng))
        assert np.isclose(treward, tprev["track_entropy"] - tinfo["track_entropy"])
        assert tinfo["search_entropy"] == 0.0


def test_search_terminates_exactly_below_h_term():
    env = SATGraphEnv(
        task="search",
        grid_size=5,
        obstacles="empty",
        num_targets=0,
        diffusion_coef=0.0,
        max_steps=100,
    )
    obs, _ = env.reset(seed=0)
    # Boustrophedon over the 5x5 map: with C = 0 every visited 3x3 block stays at 0.
    plan = [2] * 4 + [3] * 4 + [0] * 4 + [1] * 2 + [2] * 4 + [1] * 2 + [0] * 4
    taken = 0
    for action in plan * 2:
        obs, _, terminated, truncated, _ = env.step(action)
        taken += 1
        assert terminated == (env.world.search_entropy.max() < 0.1)
        assert not truncated
        if terminated:
            break
    assert terminated and taken <= len(plan)


def test_truncation_at_max_steps():
    env = SATGraphEnv(task="sat", num_targets=1, max_steps=25)
    obs, _ = env.reset(seed=1)
    for t in range(25):
        obs, _, terminated, truncated, info = env.step(int(np.flatnonzero(obs["action_mask"])[0]))
        assert not terminated and truncated == (t == 24)
    assert info["step"] == 25


def test_invalid_action_stays_and_is_flagged():
    grid = np.zeros((4, 4), dtype=bool)
    env = SATGraphEnv(obstacles=grid, num_targets=0, task="search")
    obs, _ = env.reset(seed=0)
    masked = np.flatnonzero(obs["action_mask"] == 0)
    while not len(masked):  # walk to an edge of the map
        obs, *_ = env.step(0)
        masked = np.flatnonzero(obs["action_mask"] == 0)
    before = int(obs["robot"][0])
    obs, _, _, _, info = env.step(int(masked[0]))
    assert info["invalid_action"] and int(obs["robot"][0]) == before
    obs, _, _, _, info = env.step(int(np.flatnonzero(obs["action_mask"])[0]))
    assert not info["invalid_action"]
    for bad in (4, -1, 1.5, "north"):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)


def test_one_padding_serves_several_map_sizes():
    spaces = [
        SATGraphEnv(grid_size=g, max_nodes=442, max_edges=1680).observation_space
        for g in (11, 15, 21)
    ]
    assert spaces[0] == spaces[1] == spaces[2]
    env = SATGraphEnv(grid_size=11, max_nodes=442, max_edges=1680)
    obs, _ = env.reset(seed=0)
    assert obs["x"].shape == (442, 6) and env.observation_space.contains(obs)


def test_render_rgb_array_shape_and_content():
    env = SATGraphEnv(
        task="sat", num_targets=2, grid_size=9, render_mode="rgb_array", render_cell_pixels=10
    )
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (90, 90, 3) and frame.dtype == np.uint8
    r, c = env.world.graph.cells[env.world.robot]
    centre = frame[(8 - r) * 10 + 5, c * 10 + 5]
    assert centre.tolist() == [255, 255, 255]  # the robot's disc


def test_user_map_from_text_file(tmp_path):
    path = tmp_path / "room.txt"
    path.write_text("......\n.####.\n......\n......\n.#..#.\n......\n")
    env = SATGraphEnv(obstacles=str(path), num_targets=2)
    obs, _ = env.reset(seed=0)
    assert env.config.grid_size == 6 and env.world.graph.num_nodes == 30
    assert env.max_nodes == 31 and obs["node_mask"].sum() == 31


def test_observation_module_owns_padding_and_bounds():
    from sb3_satgraph.envs.observation import (
        check_observation_bounds,
        required_padding,
        resolve_padding,
    )
    from sb3_satgraph.world.config import WorldConfig

    config = WorldConfig(grid_size=7)
    assert required_padding(config) == (50, 168)
    assert resolve_padding(config, None, None) == (50, 168, 50)
    env = SATGraphEnv(grid_size=7)
    assert (env.max_nodes, env.max_edges) == (50, 168)
    with pytest.raises(ValueError, match=r"^max_nodes=10 is smaller than this map needs: >= 50"):
        resolve_padding(config, 10, None)
    assert check_observation_bounds(config, 50, "view_gain") == ("view_gain",)
    far = WorldConfig(grid_size=100, position_scale=0.001)
    message = "position_scale=0.001 is too small for this map: offsets would reach 5.44e+05 > 10000"
    for make in (
        lambda: check_observation_bounds(far, 10001, ()),
        lambda: SATGraphEnv(grid_size=100, position_scale=0.001),
    ):
        with pytest.raises(ValueError) as error:
            make()
        assert str(error.value) == message
