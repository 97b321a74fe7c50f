"""A team of robots (MODEL.md 11): world dynamics, observation, ParallelEnv and policy."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.baselines import BASELINES, GreedyAgent, LawnmowerAgent, NBVAgent
from sb3_satgraph.envs import SATGraphTeamEnv
from sb3_satgraph.envs.observation import (
    DX,
    DY,
    IS_ABSTRACT,
    IS_ROBOT,
    NUM_NODE_FEATURES,
    OTHER_ROBOTS,
    TEAM_FEATURE,
    ObservationBuilder,
    feature_columns,
    observation_space,
)
from sb3_satgraph.envs.rendering import ROBOT_COLORS
from sb3_satgraph.world import Action, SearchTrackWorld, WorldConfig

from .conftest import make_world, random_valid_action

#: Options that exercise every random stream: mixed search maps, missed detections, a
#: target range, channels (the second config) and target ticks every other step.
REPLAY_CONFIGS = [
    dict(task="sat", num_targets=(1, 5), grid_size=11, p_detect=0.7, search_init="mixed"),
    dict(
        task="track",
        num_targets=3,
        grid_size=9,
        n_vel=2,
        p_detect=0.8,
        observation_channels=("belief_mass", "view_gain", "reach_gain"),
    ),
    dict(task="search", num_targets=0, grid_size=9, search_init="sparse", max_steps=60),
]

#: The baselines that plan a team (the rollout planner plans one robot and refuses a team).
TEAM_PLANNERS = sorted(name for name in BASELINES if BASELINES[name]().plans_teams)


def _action(mask: np.ndarray, rng: np.random.Generator, t: int) -> int:
    # Now and then any direction, so that masked moves (invalid_action) are replayed too.
    return int(rng.integers(4)) if t % 9 == 0 else random_valid_action(mask, rng)


def _cell_node(world: SearchTrackWorld, row: int, col: int) -> int:
    node = int(world.graph.node_of_cell[row, col])
    assert node >= 0
    return node


def _streams(seed: int) -> dict[str, np.random.Generator]:
    """The world's random streams for ``world.reset(seed)``, spawned as it spawns them."""
    names = ("map", "scenario", "targets", "detection")
    children = np.random.SeedSequence(seed).spawn(4)
    return {name: np.random.default_rng(child) for name, child in zip(names, children, strict=True)}


# ----------------------------------------------------------------------- (a) R = 1
def _world_state(world: SearchTrackWorld) -> list[np.ndarray]:
    return [
        world.robots,
        world.targets,
        world.known,
        world.search_entropy,
        world.beliefs,
        world.fov_nodes,
        world.detected_at,
    ]


@pytest.mark.parametrize("options", REPLAY_CONFIGS[:1] + REPLAY_CONFIGS[2:])
def test_world_with_one_robot_explicit_equals_the_default(options):
    options = {k: v for k, v in options.items() if k != "observation_channels"}
    default = SearchTrackWorld(WorldConfig(**options))
    explicit = SearchTrackWorld(WorldConfig(num_robots=1, **options))
    for seed in range(3):
        default.reset(seed)
        explicit.reset(seed)
        rng = np.random.default_rng(seed)
        for t in range(100):
            for a, b in zip(_world_state(default), _world_state(explicit), strict=True):
                assert a.dtype == b.dtype and np.array_equal(a, b)
            action = _action(default.action_mask(), rng, t)
            assert default.step(action) == explicit.step([action])  # int or sequence
        assert default.robot == explicit.robot == explicit.robots[0]


def test_one_robot_draws_its_start_and_detections_as_the_single_robot_world():
    """R = 1: the start is the scenario stream's draw after the target count, and each
    sensing takes exactly one detection uniform per target (MODEL.md 3, 11)."""
    seed, m = 7, 4
    world = make_world(seed, num_targets=m, grid_size=9, p_detect=0.6)
    streams = _streams(seed)
    streams["scenario"].integers(m, m + 1)
    assert world.robot == int(streams["scenario"].integers(world.graph.num_nodes))
    for step in range(5):
        world.step(random_valid_action(world.action_mask(), np.random.default_rng(step)))
    streams["detection"].random(m * 6)  # reset's sensing and five steps
    assert world._detection_rng.random() == streams["detection"].random()


def test_team_starts_are_distinct_and_keep_the_single_robot_episode():
    """Robots 1.. are drawn after everything else: the first start, targets and search
    map do not depend on R."""
    options = dict(num_targets=(1, 6), grid_size=11, search_init="mixed", sparse_density=0.3)
    for seed in range(10):
        alone = make_world(seed, **options)
        team = make_world(seed, num_robots=5, **options)
        assert team.robots.shape == (5,) and team.robots.dtype == np.int64
        assert len(set(team.robots.tolist())) == 5
        assert team.robot == alone.robot
        assert np.array_equal(team.targets, alone.targets)
        assert team.search_init == alone.search_init
        assert team.initial_search_entropy == alone.initial_search_entropy
    # Every node can start every robot (no bias from the rejection).
    counts = np.zeros((2, 4), dtype=int)
    for seed in range(400):
        world = make_world(seed, grid_size=2, obstacles="empty", num_targets=0, num_robots=2)
        counts[0, world.robots[0]] += 1
        counts[1, world.robots[1]] += 1
        assert world.robots[0] != world.robots[1]
    assert (counts > 60).all()


def test_team_env_with_one_robot_equals_the_single_robot_env():
    for options in REPLAY_CONFIGS:
        single = SATGraphEnv(**options)
        team = SATGraphTeamEnv(num_robots=1, **options)
        assert team.possible_agents == ["robot_0"]
        assert team.observation_space("robot_0") == single.observation_space
        for seed in range(3):
            obs, info = single.reset(seed=seed)
            team_obs, team_infos = team.reset(seed=seed)
            rng = np.random.default_rng(seed)
            for t in range(100):
                _assert_same_step(obs, info, team_obs["robot_0"], team_infos["robot_0"])
                action = _action(obs["action_mask"], rng, t)
                obs, reward, term, trunc, info = single.step(action)
                team_obs, rewards, terms, truncs, team_infos = team.step({"robot_0": action})
                assert (rewards, terms, truncs) == (
                    {"robot_0": reward},
                    {"robot_0": term},
                    {"robot_0": trunc},
                )
                if term or trunc:
                    assert team.agents == []
                    _assert_same_step(obs, info, team_obs["robot_0"], team_infos["robot_0"])
                    obs, info = single.reset()
                    team_obs, team_infos = team.reset()


def _assert_same_step(obs, info, team_obs, team_info):
    assert obs.keys() == team_obs.keys()
    for key in obs:
        assert obs[key].dtype == team_obs[key].dtype
        assert np.array_equal(obs[key], team_obs[key]), key
    assert set(team_info) == set(info) | {"robots"}
    for key in info:
        assert type(info[key]) is type(team_info[key])
        assert np.array_equal(info[key], team_info[key]), key
    assert np.array_equal(team_info["robots"], info["robot"][None])


# ------------------------------------------------------------- (b) ParallelEnv API
@pytest.mark.parametrize("num_robots", [2, 3])
def test_parallel_api(num_robots):
    env = SATGraphTeamEnv(
        num_robots=num_robots, grid_size=7, num_targets=(1, 3), max_steps=25, p_detect=0.8
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test warns about what it does not assert
        parallel_api_test(env, num_cycles=60)


def test_team_env_is_reproducible_and_every_robot_gets_the_team_reward():
    env = SATGraphTeamEnv(num_robots=3, grid_size=9, num_targets=3, p_detect=0.7, max_steps=100)
    runs = []
    for _ in range(2):
        obs, infos = env.reset(seed=11)
        rng = np.random.default_rng(0)
        trace = [obs, infos]
        for _ in range(40):
            actions = {a: random_valid_action(obs[a]["action_mask"], rng) for a in env.agents}
            obs, rewards, terms, truncs, infos = env.step(actions)
            assert len(set(rewards.values())) == 1
            assert list(rewards) == env.possible_agents
            trace += [obs, rewards, terms, truncs, infos]
        runs.append(trace)
    for a, b in zip(*runs, strict=True):
        for agent in a:
            left, right = a[agent], b[agent]
            if isinstance(left, dict):
                assert all(np.array_equal(left[k], right[k]) for k in left)
            else:
                assert left == right
    world = env.world
    for i, agent in enumerate(env.possible_agents):
        assert np.array_equal(infos[agent]["robots"], world.graph.cells[world.robots])
        assert np.array_equal(infos[agent]["robot"], world.graph.cells[world.robots[i]])
        assert env.observation_space(agent).contains(obs[agent])
        assert env.action_space(agent) is env.action_space(agent)
    assert env.metadata["name"] == "satgraph_team_v0"


def test_team_actions_are_checked():
    env = SATGraphTeamEnv(num_robots=2, grid_size=5, num_targets=1)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"robot_0": 0, "robot_1": 0})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing \\['robot_1'\\]"):
        env.step({"robot_0": 0})
    with pytest.raises(ValueError, match="unknown \\['robot_7'\\]"):
        env.step({"robot_0": 0, "robot_1": 0, "robot_7": 0})
    with pytest.raises(ValueError, match="0..3"):
        env.step({"robot_0": 0, "robot_1": 4})


def test_render_draws_every_robot_and_the_team_view():
    env = SATGraphTeamEnv(
        num_robots=3,
        grid_size=9,
        obstacles="empty",
        num_targets=0,
        task="search",
        render_mode="rgb_array",
        render_cell_pixels=10,
    )
    env.reset(seed=0)
    world = env.world
    world.robots[:] = [_cell_node(world, r, c) for r, c in ((1, 1), (1, 7), (7, 4))]
    env.step(dict.fromkeys(env.agents, 0))  # all north: rows 2, 2, 8
    frame = env.render()
    assert frame.shape == (90, 90, 3) and frame.dtype == np.uint8
    for i, (row, col) in enumerate(world.graph.cells[world.robots]):
        centre = frame[(8 - row) * 10 + 5, col * 10 + 5]
        assert centre.tolist() == ROBOT_COLORS[i].tolist()
    # Every node of the team view is outlined (black border pixels), nothing else is.
    outlined = [
        (frame[(8 - r) * 10 + 2 : (8 - r) * 10 + 8, c * 10] == 0).all()
        for r, c in world.graph.cells
    ]
    assert np.flatnonzero(outlined).tolist() == world.fov_nodes.tolist()


# ------------------------------------------------------------- (c) the union view
@pytest.mark.parametrize("grid_size", [9, 65])  # dense and sparse (> 4096 nodes) look-ups
def test_disjoint_views_update_both_blocks_and_discover_in_either(grid_size):
    world = make_world(
        0,
        task="sat",
        grid_size=grid_size,
        obstacles="empty",
        num_targets=3,
        num_robots=2,
        n_vel=1000,  # no target tick: targets stay, the map does not diffuse
    )
    graph = world.graph
    # The default view is the 3x3 block around the robot.
    world.search_entropy[:] = 1.0
    world.robots[:] = [_cell_node(world, 2, 2), _cell_node(world, 6, 6)]
    block_a = [_cell_node(world, r, c) for r in (2, 3, 4) for c in (1, 2, 3)]
    block_b = [_cell_node(world, r, c) for r in (4, 5, 6) for c in (5, 6, 7)]
    far = _cell_node(world, 8, 0)
    world.targets[:] = [block_a[0], block_b[-1], far]
    world.known[:] = [False, False, True]
    world.beliefs[:] = 0.0
    world.beliefs[2] = 1.0 / graph.num_nodes  # a known target believed anywhere
    world._beliefs_changed()

    world.step([0, 2])  # robot A north to (3, 2), robot B south to (5, 6)

    both = sorted(block_a + block_b)
    assert world.fov_nodes.tolist() == both
    assert not world.search_entropy[both].any()
    rest = np.setdiff1d(np.arange(graph.num_nodes), both)
    assert (world.search_entropy[rest] == 1.0).all()
    assert world.known.all()
    assert world.detected_at[:2].tolist() == [block_a[0], block_b[-1]]
    assert world.beliefs[0, block_a[0]] == 1.0 and world.beliefs[1, block_b[-1]] == 1.0
    # The undetected target: no mass left on either block, uniform on the rest.
    assert not world.beliefs[2, both].any()
    assert np.allclose(world.beliefs[2, rest], 1.0 / len(rest))


def test_a_target_is_detected_when_one_covering_robot_detects_it():
    """p_detect < 1: robot i's uniform for target j is entry (i, j) of each sensing's
    (R, M) draws from the detection stream; detected iff a covering robot's is < p."""
    seed, p = 3, 0.5
    world = make_world(
        seed,
        task="sat",
        grid_size=9,
        obstacles="empty",
        num_targets=3,
        num_robots=3,
        n_vel=1000,
        p_detect=p,
    )
    detection = _streams(seed)["detection"]
    detection.random((3, 3))  # the reset's sensing
    # Robots 0 and 1 sense from one node covering targets 0 and 1; robot 2 covers target 2.
    shared, alone = _cell_node(world, 2, 2), _cell_node(world, 6, 6)
    covers = np.array([[1, 1, 0], [1, 1, 0], [0, 0, 1]], dtype=bool)
    only_robot_1 = only_uncovering = 0
    for _ in range(40):
        # Start one cell south of the sensing nodes; move north (no target tick).
        world.robots[:] = [
            _cell_node(world, 1, 2),
            _cell_node(world, 1, 2),
            _cell_node(world, 5, 6),
        ]
        world.targets[:] = [shared, _cell_node(world, 2, 3), alone]
        draws = detection.random((3, 3))
        world.step([0, 0, 0])
        assert world.robots.tolist() == [shared, shared, alone]
        expected = ((draws < p) & covers).any(axis=0)
        assert np.array_equal(world.detected_at >= 0, expected)
        only_robot_1 += int(((draws[0, :2] >= p) & (draws[1, :2] < p)).any())
        only_uncovering += int(draws[0, 2] < p <= draws[2, 2])
    # The draws met the cases that tell "any covering robot" from robot 0 alone.
    assert only_robot_1 > 0 and only_uncovering > 0


# ------------------------------------------------------------- (d) the team column
def test_team_column_counts_the_other_robots_on_each_node():
    world = make_world(2, grid_size=7, obstacles="empty", num_targets=2, num_robots=3)
    a, b = _cell_node(world, 1, 1), _cell_node(world, 5, 4)
    world.robots[:] = [a, a, b]
    channels = ("belief_mass",)
    builder = ObservationBuilder(50, 168, 77.0, channels, team_column=True)
    builder.attach(world)
    observations = builder.build_all(world)
    space = observation_space(50, 168, channels, team_column=True)
    n = world.graph.num_nodes
    expected = {0: {a: 1, b: 1}, 1: {a: 1, b: 1}, 2: {a: 2}}
    for i, obs in enumerate(observations):
        assert space.contains(obs)
        x = obs["x"]
        assert x.shape == (50, NUM_NODE_FEATURES + 2)
        count = np.zeros(50, dtype=np.float32)
        for node, k in expected[i].items():
            count[node] = k
        assert np.array_equal(x[:, OTHER_ROBOTS], count)
        own = world.robots[i]
        assert np.flatnonzero(x[:, IS_ROBOT]).tolist() == [own]
        assert obs["robot"][0] == own
        assert np.array_equal(obs["neighbors"], world.graph.neighbors[own])
        assert np.array_equal(obs["action_mask"] > 0, world.action_mask(i))
        offsets = (world.graph.positions - world.graph.positions[own]) / 77.0
        assert np.allclose(x[:n, DX : DY + 1], offsets, atol=1e-6)
        # The channels come after the team column; the abstract row has no robots.
        assert np.allclose(x[:n, OTHER_ROBOTS + 1], world.beliefs.sum(axis=0))
        assert x[n, IS_ABSTRACT] == 1 and x[n, OTHER_ROBOTS] == 0
        assert np.array_equal(builder.build(world, i)["x"], x)
    assert feature_columns(channels, True)[OTHER_ROBOTS] == TEAM_FEATURE


def test_team_env_has_the_team_column_only_with_more_than_one_robot():
    for r, width in ((1, NUM_NODE_FEATURES), (2, NUM_NODE_FEATURES + 1)):
        env = SATGraphTeamEnv(num_robots=r, grid_size=5, num_targets=1)
        obs, _ = env.reset(seed=0)
        assert env.observation_space("robot_0")["x"].shape == (26, width)
        assert all(o["x"].shape == (26, width) for o in obs.values())


# ------------------------------------------------------------- (e) bad num_robots
@pytest.mark.parametrize("value", [0, -1, 65, 1.5, True, "2", None])
def test_bad_num_robots_raise(value):
    with pytest.raises(ValueError, match="num_robots"):
        WorldConfig(num_robots=value)
    with pytest.raises(ValueError, match="num_robots"):
        SATGraphTeamEnv(num_robots=value)


def test_too_few_free_nodes_and_the_single_env_refuse_a_team():
    world = SearchTrackWorld(WorldConfig(grid_size=2, obstacles="empty", num_robots=5))
    with pytest.raises(ValueError, match="num_robots=5.*4 free nodes"):
        world.reset(0)
    env = SATGraphTeamEnv(grid_size=2, obstacles="empty", num_robots=5)
    with pytest.raises(ValueError, match="num_robots"):
        env.reset(seed=0)
    with pytest.raises(ValueError, match="num_robots=2.*SATGraphTeamEnv"):
        SATGraphEnv(num_robots=2)
    SATGraphEnv(num_robots=1)  # the single robot, said explicitly


def test_world_step_takes_one_action_per_robot():
    world = make_world(0, grid_size=5, num_targets=1, num_robots=2)
    with pytest.raises(ValueError, match="num_robots=2"):
        world.step(0)
    with pytest.raises(ValueError, match="num_robots=2"):
        world.step([0, 1, 2])
    single = make_world(0, grid_size=5, num_targets=1)
    with pytest.raises(ValueError, match="num_robots=1"):
        single.step([0, 1])


# -------------------------------------------------- (f) entropy of the union view
def test_first_sensing_of_two_robots_removes_the_entropy_of_the_union():
    seed = 5
    world = make_world(seed, task="search", grid_size=11, num_targets=0, num_robots=2)
    fov = world.fov_matrix
    views = [set(fov.indices[fov.indptr[k] : fov.indptr[k + 1]].tolist()) for k in world.robots]
    union = views[0] | views[1]
    # Dense start map: one bit per node of the union, overlaps counted once.
    assert world.initial_search_entropy - world.search_entropy_total == len(union)
    assert sorted(union) == world.fov_nodes.tolist()

    # A step with overlapping views on a graded map: the reward is exactly the
    # entropy on the union before the step (n_vel keeps the map from diffusing).
    world = make_world(
        seed,
        task="search",
        grid_size=11,
        obstacles="empty",
        num_targets=0,
        num_robots=2,
        n_vel=10**6,
    )
    fov = world.fov_matrix
    world.search_entropy[:] = np.random.default_rng(0).random(world.graph.num_nodes)
    world.search_entropy_total = float(world.search_entropy.sum())
    world.robots[:] = [_cell_node(world, 4, 4), _cell_node(world, 4, 7)]
    before = world.search_entropy.copy()
    result = world.step([1, 3])  # east to (4, 5), west to (4, 6): overlapping views
    union = np.unique(
        np.concatenate([fov.indices[fov.indptr[k] : fov.indptr[k + 1]] for k in world.robots])
    )
    assert len(union) == 12  # two 3x3 blocks sharing 6 nodes
    assert result.reward == pytest.approx(before[union].sum(), abs=1e-12)
    assert not result.invalid_action and result.invalid_actions == (False, False)


# ------------------------------------------------------------------ the policy
def test_policy_takes_the_team_column_when_told():
    from sb3_satgraph.policies import SATGraphPolicy

    env = SATGraphTeamEnv(num_robots=2, grid_size=5, num_targets=1)
    space = env.observation_space("robot_0")
    with pytest.raises(ValueError, match="team_column=True"):
        SATGraphPolicy(space, env.action_space("robot_0"), lambda _: 1e-3, hidden_dim=8)
    policy = SATGraphPolicy(
        space, env.action_space("robot_0"), lambda _: 1e-3, hidden_dim=8, team_column=True
    )
    assert policy.features_extractor.team_column is True
    saved = policy._get_constructor_parameters()["features_extractor_kwargs"]
    assert saved["team_column"] is True
    obs, _ = env.reset(seed=0)
    for agent, o in obs.items():
        action = int(policy.predict_graph(o))
        assert o["action_mask"][action] == 1, agent


# ------------------------------------------------------ team baselines (MODEL.md 11)
def _team_play(agent, env, seed: int, steps: int) -> tuple[list[list[int]], list]:
    """Play ``env`` (a team env) with ``agent.act_team``; every move must be valid."""
    observations, infos = env.reset(seed=seed)
    agent.reset(env, seed)
    actions, rewards = [], []
    for _ in range(steps):
        obs = [observations[a] for a in env.possible_agents]
        moves = agent.act_team(obs, [infos[a] for a in env.possible_agents])
        for o, move in zip(obs, moves, strict=True):
            assert o["action_mask"][move] == 1, "a team baseline chose a masked move"
        actions.append(moves.tolist())
        observations, reward, terms, truncs, infos = env.step(
            dict(zip(env.possible_agents, moves.tolist(), strict=True))
        )
        rewards.append(reward["robot_0"])
        if not env.agents:
            break
    return actions, rewards


@pytest.mark.parametrize("name", TEAM_PLANNERS)
@pytest.mark.parametrize("options", REPLAY_CONFIGS[:1] + REPLAY_CONFIGS[2:])
def test_team_baselines_with_one_robot_choose_what_the_single_robot_planners_choose(name, options):
    options = {**options, "grid_size": 9, "max_steps": 40}
    single, team = SATGraphEnv(**options), SATGraphTeamEnv(num_robots=1, **options)
    for seed in (0, 1, 2):
        obs, info = single.reset(seed=seed)
        alone = BASELINES[name]()
        alone.reset(single, seed)
        expected, rewards = [], []
        for _ in range(40):
            action = alone.act(obs, info)
            expected.append([action])
            obs, reward, terminated, truncated, info = single.step(action)
            rewards.append(reward)
            if terminated or truncated:
                break
        assert _team_play(BASELINES[name](), team, seed, 40) == (expected, rewards), (name, seed)


@pytest.mark.parametrize("name", TEAM_PLANNERS)
def test_team_baselines_make_valid_reproducible_moves(name):
    env = SATGraphTeamEnv(task="sat", grid_size=9, num_targets=3, max_steps=30, num_robots=3)
    first = _team_play(BASELINES[name](), env, seed=4, steps=30)
    assert first == _team_play(BASELINES[name](), env, seed=4, steps=30)
    assert len(first[0]) == 30 and all(len(moves) == 3 for moves in first[0])


def test_robot_knowledge_is_each_robots_own():
    from sb3_satgraph.world.knowledge import RobotKnowledge

    world = make_world(3, grid_size=9, num_targets=2, num_robots=3)
    for i in range(3):
        view = RobotKnowledge(world, i)
        assert view.index == i and view.robot == world.robots[i]
        assert np.array_equal(view.action_mask(), world.action_mask(i))
        assert np.array_equal(view.search_entropy, world.search_entropy)  # the team's map
    for bad in (-1, 3):
        with pytest.raises(ValueError, match="index"):
            RobotKnowledge(world, bad)


def test_act_team_takes_one_observation_per_robot():
    env = SATGraphTeamEnv(grid_size=7, num_targets=1, num_robots=2)
    observations, infos = env.reset(seed=0)
    agent = BASELINES["random"]()
    agent.reset(env, 0)
    with pytest.raises(ValueError, match="one entry per robot"):
        agent.act_team([observations["robot_0"]], [infos["robot_0"]])


def _blank_search(num_robots: int, size: int = 9):
    """A search env whose maps the test sets by hand (no diffusion, no targets)."""
    options = dict(
        task="search", grid_size=size, obstacles="empty", num_targets=0, diffusion_coef=0.0
    )
    if num_robots == 1:
        env = SATGraphEnv(**options)
    else:
        env = SATGraphTeamEnv(num_robots=num_robots, **options)
    env.reset(seed=0)
    return env


def test_team_greedy_never_sends_two_robots_to_the_same_of_two_equal_goals():
    # Unknown: one node west and one east of (4, 4). From (4, 4) the nearest views of
    # either are 2 hops away, from (0, 4) 5 hops: for each robot alone the two goals tie.
    west, east = (4, 1), (4, 7)

    def place(env, robots):
        world = env.world
        world.robots[:] = [_cell_node(world, *cell) for cell in robots]
        world.search_entropy[:] = 0.0
        world.search_entropy[[_cell_node(world, *west), _cell_node(world, *east)]] = 1.0
        return world

    def side(world, goal):
        return "west" if world.graph.cells[goal, 1] < 4 else "east"

    for start in ((4, 4), (0, 4)):  # each robot alone picks either side, by its coin
        env = _blank_search(1)
        world = place(env, [start])
        sides = set()
        for seed in range(16):
            agent = GreedyAgent()
            agent.reset(env, seed)
            agent.act({}, {})
            sides.add(side(world, agent.plans[0]))
        assert sides == {"west", "east"}, start

    env = _blank_search(2)
    world = place(env, [(4, 4), (0, 4)])
    firsts = set()
    for seed in range(16):
        agent = GreedyAgent()
        agent.reset(env, seed)
        agent.act_team([{}, {}], [{}, {}])
        goals = agent.plans
        assert goals[0] != goals[1]
        assert side(world, goals[0]) != side(world, goals[1]), seed
        firsts.add(side(world, goals[0]))
    assert firsts == {"west", "east"}  # robot 0 still breaks its own tie


def test_team_nbv_scores_a_robot_with_the_earlier_robots_sequence_applied():
    # Both robots on (4, 4); unknown: three nodes at column 6 (seen by moving east) and two
    # at column 2 (seen by moving west). Alone, east is best for either; in a team, robot 0
    # takes east and robot 1, with robot 0's view applied, west.
    def place(env):
        world = env.world
        world.robots[:] = _cell_node(world, 4, 4)
        world.search_entropy[:] = 0.0
        for cell in ((3, 6), (4, 6), (5, 6), (3, 2), (4, 2)):
            world.search_entropy[_cell_node(world, *cell)] = 1.0

    alone = _blank_search(1)
    place(alone)
    team = _blank_search(2)
    place(team)
    for seed in range(6):
        agent = NBVAgent(hops=3, horizon=1)
        agent.reset(alone, seed)
        assert agent.act({}, {}) == Action.EAST
        agent = NBVAgent(hops=3, horizon=1)
        agent.reset(team, seed)
        assert agent.act_team([{}, {}], [{}, {}]).tolist() == [Action.EAST, Action.WEST]
        assert [path.tolist() for path in agent.plans] == [
            [_cell_node(team.world, 4, 5)],
            [_cell_node(team.world, 4, 3)],
        ]


def test_lawnmower_splits_the_lanes_among_the_robots():
    from sb3_satgraph.baselines.lawnmower import split_lanes, sweep_lanes

    lanes = sweep_lanes(9, 1)
    assert lanes == [1, 4, 7]
    assert split_lanes(lanes, 1) == [[1, 4, 7]]
    assert split_lanes(lanes, 2) == [[1, 4], [7]]
    assert split_lanes(lanes, 3) == [[1], [4], [7]]
    assert split_lanes(lanes, 4) == [[1], [4], [7], [1]]  # more robots than lanes: shared
    assert split_lanes(sweep_lanes(21, 1), 4) == [[1, 4], [7, 10], [13, 16], [19]]

    # sat: no early end once the map is cleared.
    env = SATGraphTeamEnv(
        task="sat", grid_size=9, obstacles="empty", num_targets=1, num_robots=3, max_steps=400
    )
    observations, infos = env.reset(seed=1)
    agent = LawnmowerAgent()
    agent.reset(env, 1)
    assert agent.lanes == [[1], [4], [7]]
    # Each robot ends up sweeping its own lane: after reaching it, it never leaves it.
    rows = [set() for _ in range(3)]
    for t in range(60):
        moves = agent.act_team([observations[a] for a in env.possible_agents], [{}] * 3)
        observations, *_ = env.step(dict(zip(env.possible_agents, moves.tolist(), strict=True)))
        if t >= 20:
            for i, cell in enumerate(env.world.graph.cells[env.world.robots]):
                rows[i].add(int(cell[0]))
    assert rows == [{1}, {4}, {7}]


def test_a_team_of_lawnmowers_clears_an_empty_map_sooner():
    def steps_to_clear(num_robots: int) -> int:
        env = _blank_search(num_robots, size=11)
        env.reset(seed=2)
        agent = LawnmowerAgent()
        agent.reset(env, 2)
        for t in range(1, 400):
            moves = agent.act_team([{}] * num_robots, [{}] * num_robots)
            if num_robots == 1:
                env.step(int(moves[0]))
            else:
                env.step(dict(zip(env.possible_agents, moves.tolist(), strict=True)))
            if env.world.search_entropy.max() == 0.0:
                return t
        raise AssertionError("the map was never cleared")

    one, two, four = steps_to_clear(1), steps_to_clear(2), steps_to_clear(4)
    assert four < two < one


# ------------------------------------------------------------- the harness
def test_all_discovered_step():
    from sb3_satgraph.evaluation.metrics import all_discovered_step

    assert all_discovered_step(np.array([0, 1, 1, 3, 3]), 3) == 3.0
    assert all_discovered_step(np.array([2, 2]), 2) == 0.0  # all known at reset (track)
    assert np.isnan(all_discovered_step(np.array([0, 1, 2]), 3))  # one never found
    assert np.isnan(all_discovered_step(np.array([0, 0]), 0))  # no targets


def test_episodes_record_each_robots_distance_and_the_team_size():
    from sb3_satgraph.evaluation import run_episode
    from sb3_satgraph.evaluation.recorder import make_env

    options = dict(task="sat", grid_size=7, num_targets=2, max_steps=15)
    env = make_env({**options, "num_robots": 3})
    assert isinstance(env, SATGraphTeamEnv)
    assert isinstance(make_env(options), SATGraphEnv)
    # Random moves are always valid, so every robot moves every step.
    result = run_episode(env, BASELINES["random"](), seed=1)
    assert result.num_robots == 3 and result.robot_distance == (15, 15, 15)
    # Lawnmower robots that have reached their lane walk it; the count is of node changes.
    result = run_episode(env, LawnmowerAgent(), seed=1)
    assert len(result.robot_distance) == 3 and all(0 < d <= 15 for d in result.robot_distance)


def test_independent_play_runs_the_single_robot_model_on_every_robots_own_view():
    from sb3_satgraph.evaluation import run_episode
    from sb3_satgraph.evaluation.agents import check_agent, is_learned, make_agent

    spec = "independent:hetero:sat"
    assert is_learned(spec) and check_agent(spec) == check_agent("hetero:sat")
    plain, independent = make_agent("hetero:sat"), make_agent(spec)
    options = dict(task="sat", grid_size=7, num_targets=2, max_steps=12, **plain.env_options)
    # One robot: exactly the single-robot model's episode.
    env = SATGraphEnv(**options)
    a, b = run_episode(env, plain, 3), run_episode(env, independent, 3)
    assert np.array_equal(a.target_entropy, b.target_entropy) and a.robot_distance == (
        b.robot_distance
    )
    # A team: each robot's move is the model's on its view without the team column.
    team = SATGraphTeamEnv(num_robots=2, **options)
    observations, _ = team.reset(seed=3)
    obs = [observations[agent] for agent in team.possible_agents]
    independent.reset(team, 3)
    moves = independent.act_team(obs, [{}, {}])
    for o, move in zip(obs, moves, strict=True):
        view = {**o, "x": np.delete(o["x"], OTHER_ROBOTS, axis=-1)}
        assert move == plain.model.policy.predict_graph(view)
    plain.reset(team, 3)
    with pytest.raises(ValueError, match="independent:hetero:sat"):
        plain.act_team(obs, [{}, {}])


def test_team_21_runs_on_a_tiny_override_and_reports_the_team(tmp_path, capsys):
    import pandas as pd

    from sb3_satgraph.cli.evaluate import main as eval_main
    from sb3_satgraph.evaluation import SCENARIOS

    scenario = SCENARIOS["team-21"]
    assert scenario.sweep["num_robots"] == (1, 2, 4)
    assert "independent:hetero:sat" in scenario.agents and "robots" in scenario.plots
    out = tmp_path / "team"
    argv = ["--scenario", "team-21", "--episodes", "1", "--workers", "1", "--out", str(out)]
    argv += ["--agents", "random,greedy,nbv1,lawnmower,independent:hetero:sat"]
    for item in ("grid_size=7", "max_steps=12", "num_targets=3"):
        argv += ["--set", item]
    assert eval_main(argv) == 0
    episodes = pd.read_csv(out / "episodes.csv")
    points = {f"obstacles={o},num_robots={r}" for o in ("empty", "cluttered") for r in (1, 2, 4)}
    assert set(episodes["point"]) == points
    assert sorted(episodes["num_robots"].unique()) == [1, 2, 4]
    four = episodes[episodes["num_robots"] == 4]
    assert four[[f"distance_robot_{i}" for i in range(4)]].notna().all().all()
    one = episodes[episodes["num_robots"] == 1]
    assert one["distance_robot_1"].isna().all() and (one["distance_robot_0"] > 0).all()
    found = episodes.dropna(subset=["all_discovered_step"])
    assert (found["all_discovered"] == 1).all() and (found["all_discovered_step"] <= 12).all()
    summary = pd.read_csv(out / "summary.csv")
    for column in ("all_discovered_mean", "all_discovered_step_mean", "distance_mean_mean"):
        assert column in summary
    assert "distance per robot" in (out / "summary.md").read_text()
    plots = {path.name for path in (out / "plots").iterdir()}
    for name in ("jbar_vs_robots", "entropy_decrease_vs_robots", "all_discovered_vs_robots"):
        assert {f"{name}_obstacles-{o}.png" for o in ("empty", "cluttered")} <= plots


def test_positions_greedy_plans_each_robot_as_if_the_others_views_were_seen():
    # Robot 1 stands on the east goal: its view there is what robot 0 counts as seen, so
    # robot 0 always heads west, whatever its coin; goal claims (robot 1 plans after it)
    # let robot 0 pick either side.
    west, east = (4, 1), (4, 7)
    env = _blank_search(2)
    world = env.world
    world.robots[:] = [_cell_node(world, 4, 4), _cell_node(world, *east)]
    world.search_entropy[:] = 0.0
    world.search_entropy[[_cell_node(world, *west), _cell_node(world, *east)]] = 1.0
    chosen = {"positions": set(), "goals": set()}
    for claims in chosen:
        for seed in range(16):
            agent = GreedyAgent(claims=claims)
            agent.reset(env, seed)
            agent.act_team([{}, {}], [{}, {}])
            chosen[claims].add("west" if world.graph.cells[agent.plans[0], 1] < 4 else "east")
    assert chosen["positions"] == {"west"}
    assert chosen["goals"] == {"west", "east"}
    with pytest.raises(ValueError, match="claims"):
        GreedyAgent(claims="plans")


def test_team_aware_channels_count_the_other_robots_views_as_seen():
    from sb3_satgraph.envs.observation import reach_gains

    channels = ["belief_mass", "view_gain", "reach_gain"]
    options = dict(num_robots=3, task="sat", grid_size=9, num_targets=6, max_steps=40)
    aware = SATGraphTeamEnv(observation_channels=channels, team_aware_channels=True, **options)
    plain = SATGraphTeamEnv(observation_channels=channels, **options)
    seen, _ = aware.reset(seed=4)
    shared, _ = plain.reset(seed=4)
    differed = False
    for _ in range(40):
        world = aware.world
        n = world.graph.num_nodes
        layout = aware._builder._reach_discount
        for i, agent in enumerate(aware.possible_agents):
            others = [int(node) for node in np.delete(world.robots, i)]
            gains = np.maximum(world.viewpoint_gains_after(others), 0.0)
            x, y = seen[agent]["x"], shared[agent]["x"]
            np.testing.assert_allclose(x[:n, 8], gains, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(x[:n, 9], reach_gains(layout, gains), rtol=1e-6, atol=1e-6)
            np.testing.assert_array_equal(x[:, :8], y[:, :8])  # every other column as before
            differed |= not np.allclose(x[:, 8:], y[:, 8:])
        moves = {a: int(np.flatnonzero(shared[a]["action_mask"])[-1]) for a in plain.agents}
        seen, *_ = aware.step(moves)
        shared, *_ = plain.step(moves)
        if not plain.agents:
            break
    assert differed  # a target some robot watched was left out of another's gains


def test_gains_after_views_zero_the_search_there_and_leave_the_world_alone():
    env = _blank_search(1)
    world = env.world
    world.search_entropy[:] = 1.0
    before = world.search_entropy.copy()
    node = _cell_node(world, 4, 4)
    np.testing.assert_array_equal(world.viewpoint_gains_after([]), world.viewpoint_gains())
    gains = world.viewpoint_gains_after([node])
    assert gains[node] == 0.0  # its whole view counts as seen
    assert gains.max() > 0.0
    np.testing.assert_array_equal(world.search_entropy, before)
    with pytest.raises(ValueError, match="team_aware_channels"):
        SATGraphTeamEnv(num_robots=2, team_aware_channels="yes")
