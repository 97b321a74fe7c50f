"""The baselines act sensibly, reproducibly and within the rules."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.baselines import BASELINES, Agent, GreedyAgent, LawnmowerAgent, NBVAgent


def _play(agent, env, seed, steps):
    obs, info = env.reset(seed=seed)
    agent.reset(env, seed)
    actions = []
    for _ in range(steps):
        action = agent.act(obs, info)
        assert obs["action_mask"][action] == 1, "a baseline chose a masked move"
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return actions, info


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_baselines_make_valid_reproducible_moves(name):
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=3, max_steps=60)
    first, _ = _play(BASELINES[name](), env, seed=5, steps=60)
    again, _ = _play(BASELINES[name](), env, seed=5, steps=60)
    assert first == again


def _blank_search_env(size=9):
    env = SATGraphEnv(
        task="search",
        grid_size=size,
        obstacles="empty",
        num_targets=0,
        diffusion_coef=0.0,
        max_steps=500,
    )
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("horizon", [1, 3])
def test_nbv_heads_for_the_unexplored_side(horizon):
    env = _blank_search_env()
    world = env.world
    world.robot = int(world.graph.node_of_cell[4, 4])
    world.search_entropy[:] = 0.0
    world.search_entropy[world.graph.cells[:, 1] >= 6] = 1.0  # only the east is unknown
    agent = NBVAgent(hops=3, horizon=horizon)
    agent.reset(env, seed=0)
    assert {agent.act({}, {}) for _ in range(20)} == {1}


def test_nbv_breaks_ties_with_its_own_seed():
    env = _blank_search_env()
    env.world.search_entropy[:] = 0.0  # nothing to gain anywhere: every move ties
    choices = []
    for seed in range(8):
        agent = NBVAgent(hops=3, horizon=1)
        agent.reset(env, seed=seed)
        choices.append(agent.act({}, {}))
    assert len(set(choices)) > 1


def test_nbv_prefers_a_known_target_it_can_see_again():
    env = SATGraphEnv(task="track", grid_size=9, obstacles="empty", num_targets=1, n_vel=1)
    env.reset(seed=0)
    world = env.world
    world.robot = int(world.graph.node_of_cell[4, 4])
    belief = np.zeros(world.graph.num_nodes)
    belief[world.graph.node_of_cell[4, 7]] = 0.5  # two steps west of it: nothing
    belief[world.graph.node_of_cell[4, 6]] = 0.5
    world.beliefs[0] = belief
    agent = NBVAgent(hops=3, horizon=1)
    agent.reset(env, seed=0)
    assert agent.act({}, {}) == 1  # east brings (4, 6) into view


def test_greedy_walks_towards_distant_entropy():
    env = _blank_search_env(11)
    world = env.world
    world.robot = int(world.graph.node_of_cell[0, 0])
    world.search_entropy[:] = 0.0
    goal = int(world.graph.node_of_cell[10, 10])
    world.search_entropy[goal] = 1.0
    agent = GreedyAgent()
    agent.reset(env, seed=0)
    hops = world.graph.hop_distances
    for _ in range(5):
        before = hops[world.robot, goal]
        env.step(agent.act({}, {}))
        assert hops[world.robot, goal] == before - 1


def test_greedy_weights_by_name_change_its_choice():
    from sb3_satgraph.baselines import make_baseline

    agent = make_baseline("greedy:search_weight=0.0:track_weight=2")
    assert (agent.search_weight, agent.track_weight, agent.name) == (
        0.0,
        2.0,
        "greedy:search_weight=0.0:track_weight=2",
    )
    for spec, message in [
        ("greedy:search_weight=-1", "search_weight must be a finite number >= 0"),
        ("greedy:track_weight=True", "track_weight must be a finite number >= 0"),
        ("greedy:width=2", "unknown option"),
    ]:
        with pytest.raises(ValueError, match=message):
            make_baseline(spec)
    # Without the search term, greedy heads for a discovered target's belief, not for
    # the search map's far entropy.
    env = SATGraphEnv(task="sat", grid_size=11, obstacles="empty", num_targets=1)
    env.reset(seed=0)
    world = env.world
    world.robot = int(world.graph.node_of_cell[5, 5])
    world.search_entropy[:] = 0.0
    far = int(world.graph.node_of_cell[10, 10])
    world.search_entropy[far] = 1.0
    world.known[:] = True
    world.beliefs[:] = 0.0
    world.beliefs[0, [int(world.graph.node_of_cell[5, 1]), int(world.graph.node_of_cell[4, 1])]] = (
        0.5
    )
    world._beliefs_changed()
    hops = world.graph.hop_distances
    moves = {}
    for spec in ("greedy:track_weight=0.0", "greedy:search_weight=0.0"):
        agent = make_baseline(spec)
        agent.reset(env, seed=0)
        moves[spec] = world.graph.neighbors[world.robot, agent.act({}, {})]
    assert hops[moves["greedy:track_weight=0.0"], far] < hops[world.robot, far]
    assert hops[moves["greedy:search_weight=0.0"], far] > hops[world.robot, far]


def test_lawnmower_clears_an_empty_map():
    env = _blank_search_env(10)
    actions, info = _play(LawnmowerAgent(), env, seed=1, steps=400)
    assert info["search_entropy"] == 0.0 and len(actions) < 400


def test_bad_nbv_options_raise():
    with pytest.raises(ValueError, match="hops"):
        NBVAgent(hops=0)
    with pytest.raises(ValueError, match="horizon"):
        NBVAgent(hops=2, horizon=3)
    with pytest.raises(ValueError, match="search_weight"):
        NBVAgent(search_weight=-1.0)


def _episodes(task: str) -> list:
    """Every baseline's episodes on a small map: what the view must not change."""
    from sb3_satgraph.evaluation import run_episode

    out = []
    for name, make in sorted(BASELINES.items()):
        env = SATGraphEnv(task=task, grid_size=7, num_targets=3, max_steps=25)
        for seed in (0, 1, 2):
            out.append((name, seed, run_episode(env, make(), seed)))
    return out


@pytest.mark.parametrize("task", ["sat", "search", "track"])
def test_planners_see_a_read_only_view_and_play_the_same_episodes(task, monkeypatch):
    from sb3_satgraph.world.knowledge import RobotKnowledge

    for name, make in BASELINES.items():
        env = SATGraphEnv(task=task, grid_size=7, num_targets=3, max_steps=10)
        obs, info = env.reset(seed=0)
        agent = make()
        agent.reset(env, 0)
        for _ in range(3):
            obs, *_, info = env.step(agent.act(obs, info))
        view = agent.world
        assert isinstance(view, RobotKnowledge), name
        with pytest.raises(AttributeError):
            view.targets  # noqa: B018  (the true positions are not part of it)
        with pytest.raises(ValueError):
            view.search_entropy[0] = 1.0
        with pytest.raises(ValueError):
            view.beliefs[:] = 0.0
        with pytest.raises(AttributeError):
            view.robot = 0
        assert view.robot == env.world.robot and view.t == env.world.t == 3

    with_view = _episodes(task)
    # The reference: the same planners reading the world itself, as before the view.
    monkeypatch.setattr(Agent, "world", property(lambda self: self.env.world))
    plain = _episodes(task)
    for (name, seed, a), (_, _, b) in zip(with_view, plain, strict=True):
        for key in ("search_entropy", "track_entropy", "target_entropy", "reward", "candidates"):
            assert np.array_equal(getattr(a, key), getattr(b, key)), (name, seed, key)
