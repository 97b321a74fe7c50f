"""World graphs beyond the lattice (MODEL.md 12): user graphs, PRMs, one code path."""

from __future__ import annotations

import json
import math
import warnings

import gymnasium as gym
import networkx as nx
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sb3_satgraph.baselines import GreedyAgent, LawnmowerAgent, NBVAgent
from sb3_satgraph.envs import SATGraphEnv, SATGraphTeamEnv
from sb3_satgraph.world import (
    LatticeGraph,
    SearchTrackWorld,
    WorldConfig,
    WorldGraph,
    load_user_graph,
)
from sb3_satgraph.world.graph import bearings
from sb3_satgraph.world.maps import empty_map

from .conftest import random_valid_action


def site_graph(n: int = 150, seed: int = 3) -> nx.Graph:
    """A random geometric waypoint graph of ``n`` nodes on an 80 m square (positions in
    ``pos``), largest degree well below 16."""
    graph = nx.random_geometric_graph(n, 0.12, seed=seed)
    for node in graph.nodes:
        graph.nodes[node]["pos"] = tuple(80.0 * np.asarray(graph.nodes[node]["pos"]))
    return graph


def labelled_graph() -> nx.Graph:
    """A small graph with string labels, x / y positions and a detached node."""
    graph = nx.Graph()
    coords = {"c": (0, 0), "n": (0, 5), "e": (5, 0), "s": (0, -5), "w": (-5, 0), "ne": (4, 4)}
    for label, (x, y) in coords.items():
        graph.add_node(label, x=float(x), y=float(y))
    graph.add_edges_from([("c", k) for k in ("n", "e", "s", "w", "ne")] + [("n", "ne")])
    graph.add_node("far", x=100.0, y=100.0)  # its own component: dropped
    return graph


PRM = dict(graph="prm", obstacles="cluttered", prm_nodes=120)


# ------------------------------------------------------------------ Gymnasium and PettingZoo
def test_check_env_on_a_networkx_graph_of_150_nodes():
    env = gym.make("SATGraph-v0", graph=site_graph(), render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    assert env.world.graph.num_nodes == 150 and not env.world.graph.is_lattice
    assert env.action_space.n == env.world.graph.num_slots == env.config.num_slots
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)


def test_check_env_on_a_prm_of_a_cluttered_map():
    env = gym.make("SATGraph-v0", render_mode="rgb_array", **PRM).unwrapped
    assert env.action_space.n == 12  # min(2 prm_k, 16)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
    obs, info = env.reset(seed=0)
    assert obs["neighbors"].shape == obs["action_mask"].shape == (12,)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_parallel_api_test_for_a_team_on_a_prm():
    from pettingzoo.test import parallel_api_test

    env = SATGraphTeamEnv(num_robots=2, **PRM)
    parallel_api_test(env, num_cycles=30)
    _, infos = env.reset(seed=1)
    assert infos["robot_0"]["robots"].shape == (2, 2)
    assert env.action_space("robot_0").n == 12


# ---------------------------------------------------------------------------- planners
@pytest.mark.parametrize("source", ["site", "prm"])
@pytest.mark.parametrize("agent", [GreedyAgent, lambda: NBVAgent(hops=3, horizon=3)])
def test_greedy_and_nbv_play_valid_moves_on_any_graph(source, agent):
    options = dict(graph=site_graph()) if source == "site" else PRM
    env = SATGraphEnv(max_steps=40, **options)
    planner = agent()
    obs, info = env.reset(seed=4)
    planner.reset(env, seed=4)
    done = False
    steps = 0
    while not done:
        action = planner.act(obs, info)
        assert obs["action_mask"][action] == 1.0
        obs, _, terminated, truncated, info = env.step(action)
        assert not info["invalid_action"]
        done = terminated or truncated
        steps += 1
    assert steps == 40


def test_lawnmower_is_refused_off_the_lattice():
    env = SATGraphEnv(**PRM)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="lawnmower.*lattice"):
        LawnmowerAgent().reset(env, seed=0)


# ---------------------------------------------------------------- slots and operators
def test_slots_are_neighbours_by_bearing_clockwise_from_north():
    graph = load_user_graph(labelled_graph())
    assert graph.labels == ["c", "e", "n", "ne", "s", "w"]  # sorted, "far" dropped
    c = graph.labels.index("c")
    order = [graph.labels[k] for k in graph.neighbors[c] if k >= 0]
    assert order == ["n", "ne", "e", "s", "w"]
    assert graph.num_slots == 5  # the largest degree
    n = graph.labels.index("n")
    assert [graph.labels[k] for k in graph.neighbors[n] if k >= 0] == ["ne", "c"]
    assert (graph.neighbors[n][2:] == -1).all()
    # Every node's slots, everywhere: bearings non-decreasing, ties by index.
    big = load_user_graph(site_graph())
    for k in range(big.num_nodes):
        slots = big.neighbors[k][big.neighbors[k] >= 0]
        angles = bearings(big.positions, np.full(len(slots), k), slots)
        assert (np.diff(angles) >= 0).all()


def test_bearing_ties_go_to_the_lower_node_index():
    graph = nx.Graph()
    graph.add_node(0, pos=(0.0, 0.0))
    graph.add_node(1, pos=(0.0, 10.0))  # due north, farther
    graph.add_node(2, pos=(0.0, 5.0))  # due north, nearer
    graph.add_edges_from([(0, 1), (0, 2), (1, 2)])
    world_graph = load_user_graph(graph)
    assert list(world_graph.neighbors[0]) == [1, 2]


def test_transition_rows_sum_to_one_and_follow_model_12():
    graph = load_user_graph(site_graph())
    t = graph.transition.toarray()
    np.testing.assert_allclose(t.sum(axis=1), 1.0)
    d = graph.walk_degree
    assert d == graph.degree.max()
    for k in (0, 17, 99):
        for b in graph.neighbors[k][graph.neighbors[k] >= 0]:
            assert t[k, b] == pytest.approx(1.0 / (d + 1))
        assert t[k, k] == pytest.approx(1.0 - graph.degree[k] / (d + 1))
        assert np.count_nonzero(t[k]) == graph.degree[k] + 1
    np.testing.assert_array_equal(graph.transition_t.toarray(), t.T)
    # The lattice is a world graph with d = 4 whatever the map.
    lattice = LatticeGraph(empty_map(3), 5.5)
    assert isinstance(lattice, WorldGraph) and lattice.is_lattice and lattice.walk_degree == 4
    assert lattice.transition[4, 4] == pytest.approx(1 - 4 / 5)
    assert lattice.transition[0, 0] == pytest.approx(1 - 2 / 5)


def test_targets_walk_with_the_graph_degree():
    # The empirical one-tick distribution of a target matches T's row (d + 1 draws).
    world = SearchTrackWorld(WorldConfig(graph=site_graph(), n_vel=1, num_targets=1))
    world.reset(0)
    graph = world.graph
    start = int(np.argmax(graph.degree))
    counts = np.zeros(graph.num_nodes)
    rng = np.random.default_rng(0)
    for _ in range(4000):
        nxt, _ = world._motion.tick(rng, np.array([start]), None, world.robots)
        counts[nxt[0]] += 1
    expected = graph.transition.toarray()[start] * 4000
    support = expected > 0
    assert (counts[~support] == 0).all()
    np.testing.assert_allclose(counts[support], expected[support], rtol=0.3)


def test_field_of_view_is_the_nodes_within_sensor_range():
    graph = site_graph()
    world = SearchTrackWorld(WorldConfig(graph=graph, sensor_range=12.0))
    world.reset(0)
    positions = world.graph.positions
    dist = np.hypot(*(positions[:, None, :] - positions[None, :, :]).transpose(2, 0, 1))
    np.testing.assert_array_equal(world.fov_dense, dist <= 12.0)


def test_line_of_sight_on_a_prm_is_blocked_by_the_map():
    wall = np.zeros((9, 9), dtype=bool)
    wall[:, 4] = True
    wall[:3, 4] = False  # a wide gap in the south, so the PRM is connected
    options = dict(graph="prm", obstacles=wall, prm_nodes=150, sensor_range=30.0)
    open_view = SearchTrackWorld(WorldConfig(**options))
    closed = SearchTrackWorld(WorldConfig(line_of_sight=True, **options))
    open_view.reset(5)
    closed.reset(5)
    np.testing.assert_array_equal(open_view.graph.positions, closed.graph.positions)
    x = closed.graph.positions[:, 0]
    west, east = x < 4 * 5.5 - 2.75, x > 4 * 5.5 + 2.75
    high = closed.graph.positions[:, 1] > 5 * 5.5  # away from the gap
    assert (west & high).any() and (east & high).any()
    fov = closed.fov_dense
    assert not fov[np.ix_(west & high, east & high)].any()
    assert open_view.fov_dense[np.ix_(west & high, east & high)].any()


# ------------------------------------------------------------------ PRM and determinism
@pytest.mark.parametrize("max_degree", [None, 3])
def test_prm_edges_are_collision_free_and_within_radius(max_degree):
    config = WorldConfig(**PRM, prm_radius=15.0, max_degree=max_degree)
    assert config.num_slots == (12 if max_degree is None else 3)
    world = SearchTrackWorld(config)
    world.reset(7)
    graph = world.graph
    src, dst = graph.edge_index
    length = np.hypot(*(graph.positions[dst] - graph.positions[src]).T)
    assert (length <= 15.0 + 1e-9).all()
    assert graph.occupancy.segments_free(graph.positions[src], graph.positions[dst]).all()
    assert not graph.occupancy.is_occupied(graph.positions).any()
    assert graph.degree.max() <= config.num_slots
    # One component.
    from scipy.sparse.csgraph import connected_components

    assert connected_components(graph.adjacency, directed=False)[0] == 1


def _episode(seed: int, **options):
    env = SATGraphEnv(**options)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    trace = [env.world.graph.positions.copy(), info["targets"].copy()]
    for _ in range(60):
        obs, reward, _, _, info = env.step(random_valid_action(obs["action_mask"], rng))
        trace += [obs["x"].copy(), reward, info["target_nodes"].copy()]
    return trace


def test_same_seed_same_episode_on_a_prm():
    first, again, other = _episode(3, **PRM), _episode(3, **PRM), _episode(4, **PRM)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert first[0].shape != other[0].shape or not np.array_equal(first[0], other[0])


def test_info_off_the_lattice_holds_positions_and_nodes():
    env = SATGraphEnv(graph=site_graph(), num_targets=(1, 4))
    _, info = env.reset(seed=2)
    graph = env.world.graph
    assert info["robot_node"] == env.world.robot
    np.testing.assert_array_equal(info["robot"], graph.positions[env.world.robot])
    m = env.world.num_targets
    assert info["target_nodes"].shape == (4,) and (info["target_nodes"][m:] == -1).all()
    np.testing.assert_array_equal(info["targets"][:m], graph.positions[env.world.targets])
    assert (info["targets"][m:] == 0.0).all()


# ----------------------------------------------------------------------- files
def _same_graph(a: WorldGraph, b: WorldGraph) -> None:
    assert a.labels == b.labels
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.neighbors, b.neighbors)
    np.testing.assert_array_equal(a.edge_index, b.edge_index)


def test_graphml_and_node_link_json_load_to_the_same_graph(tmp_path):
    source = nx.convert_node_labels_to_integers(site_graph(60, seed=1))
    flat = nx.Graph()
    for node, data in source.nodes(data=True):
        flat.add_node(f"w{node:03d}", x=data["pos"][0], y=data["pos"][1])
    flat.add_edges_from((f"w{a:03d}", f"w{b:03d}") for a, b in source.edges())
    direct = load_user_graph(flat)
    nx.write_graphml(flat, tmp_path / "site.graphml")
    (tmp_path / "site.json").write_text(json.dumps(nx.node_link_data(flat, edges="links")))
    _same_graph(direct, load_user_graph(tmp_path / "site.graphml"))
    _same_graph(direct, load_user_graph(str(tmp_path / "site.json")))
    env = SATGraphEnv(graph=str(tmp_path / "site.graphml"))
    env.reset(seed=0)
    assert env.world.graph.num_nodes == direct.num_nodes


def test_self_loops_parallel_edges_and_small_components_are_dropped():
    multi = nx.MultiGraph(labelled_graph())
    multi.add_edge("c", "n")  # a parallel edge
    multi.add_edge("e", "e")  # a self-loop
    graph = load_user_graph(multi)
    plain = load_user_graph(labelled_graph())
    _same_graph(graph, plain)
    assert graph.num_edges == 2 * 6


# ------------------------------------------------------------------------ bad input
def _one_line(error: pytest.ExceptionInfo) -> str:
    text = str(error.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize(
    ("options", "match"),
    [
        (dict(graph=nx.path_graph(3)), "graph: node 0 has no position"),
        (dict(graph="prm", prm_nodes=1), "prm_nodes must be in"),
        (dict(graph="prm", prm_k=0), "prm_k must be in"),
        (dict(graph="prm", prm_radius=-1.0), "prm_radius must be > 0"),
        (dict(graph="prm", prm_radius="far"), "prm_radius must be a real number"),
        (dict(prm_nodes=50), "prm_nodes is an option of graph='prm'"),
        (dict(graph="prm", max_degree=17), "max_degree must be in"),
        (dict(max_degree=3), "max_degree must be in \\[4, 16\\]"),
        (dict(graph="lattice.txt"), "graph must be None"),
        (dict(graph=42), "graph must be None"),
        (dict(graph=site_graph(), line_of_sight=True), "line_of_sight: a user graph"),
        (dict(graph=site_graph(), grid_size=15), "grid_size: a user graph"),
    ],
)
def test_bad_graph_options_give_one_line_value_errors(options, match):
    with pytest.raises(ValueError, match=match) as error:
        WorldConfig(**options)
    _one_line(error)


def test_one_node_and_isolated_nodes_are_refused():
    single = nx.Graph()
    single.add_node("a", x=0.0, y=0.0)
    single.add_node("b", x=1.0, y=0.0)  # not connected: components of one node
    with pytest.raises(ValueError, match="graph: the largest connected component") as error:
        WorldConfig(graph=single)
    _one_line(error)


def test_degree_above_the_limit_is_refused():
    star = nx.star_graph(17)  # node 0 has 17 neighbours
    for node in star.nodes:
        angle = 2 * math.pi * node / 18
        star.nodes[node]["pos"] = (math.cos(angle) * node, math.sin(angle) * node)
    with pytest.raises(ValueError, match="max_degree.*17 neighbours") as error:
        WorldConfig(graph=star)
    _one_line(error)
    small = site_graph()
    largest = max(d for _, d in small.degree())
    with pytest.raises(ValueError, match=f"max_degree={largest - 1}") as error:
        WorldConfig(graph=small, max_degree=largest - 1)
    _one_line(error)
    assert WorldConfig(graph=small, max_degree=16).num_slots == 16


def test_a_file_that_is_not_a_graph_is_refused(tmp_path):
    text = tmp_path / "notes.json"
    text.write_text("this is not json")
    wrong = tmp_path / "list.json"
    wrong.write_text("[1, 2, 3]")
    broken = tmp_path / "broken.graphml"
    broken.write_text("<graphml><graph><node")
    for path in (text, wrong, broken):
        with pytest.raises(ValueError, match=f"graph: cannot read {path}") as error:
            WorldConfig(graph=path)
        _one_line(error)
    with pytest.raises(ValueError, match="not an existing") as error:
        WorldConfig(graph=tmp_path / "missing.graphml")
    _one_line(error)


def test_line_of_sight_on_a_user_graph_with_a_map_is_allowed():
    grid = np.zeros((15, 15), dtype=bool)
    grid[5:8, 5:8] = True
    graph = site_graph()
    config = WorldConfig(graph=graph, obstacles=grid, line_of_sight=True)
    world = SearchTrackWorld(config)
    world.reset(0)
    assert world.graph.occupancy is not None
    plain = SearchTrackWorld(WorldConfig(graph=graph, obstacles=grid))
    plain.reset(0)
    assert world.fov_matrix.nnz < plain.fov_matrix.nnz


# ------------------------------------------------------------------------- lattice
def test_the_lattice_keeps_four_direction_slots_and_may_pad_them():
    env = SATGraphEnv(grid_size=7)
    assert env.action_space.n == 4 and env.config.max_degree == 4
    padded = SATGraphEnv(grid_size=7, max_degree=6)
    assert padded.action_space.n == 6
    obs, _ = env.reset(seed=1)
    obs6, _ = padded.reset(seed=1)
    np.testing.assert_array_equal(obs6["neighbors"][:4], obs["neighbors"])
    assert (obs6["action_mask"][4:] == 0).all()
    np.testing.assert_array_equal(obs6["x"], obs["x"])
    rng = np.random.default_rng(0)
    for _ in range(30):
        action = random_valid_action(obs["action_mask"], rng)
        obs, r, *_ = env.step(action)
        obs6, r6, *_ = padded.step(action)
        assert r == r6
        np.testing.assert_array_equal(obs6["x"], obs["x"])


# ------------------------------------------------------------------ more of one code path
def test_rollout_plays_valid_moves_on_a_prm():
    from sb3_satgraph.baselines import RolloutAgent

    env = SATGraphEnv(max_steps=12, **PRM)
    agent = RolloutAgent(samples=2, horizon=5)
    obs, info = env.reset(seed=1)
    agent.reset(env, seed=1)
    for _ in range(12):
        action = agent.act(obs, info)
        assert obs["action_mask"][action] == 1.0
        obs, _, _, _, info = env.step(action)
        assert not info["invalid_action"]


def test_prm_on_the_shipped_ros_map_with_line_of_sight():
    from sb3_satgraph.world.ros_map import BUILDING_MAP

    options = dict(graph="prm", obstacles=str(BUILDING_MAP), resolution=1.5, sensor_range=4.0)
    seen = SearchTrackWorld(WorldConfig(line_of_sight=True, **options))
    blind = SearchTrackWorld(WorldConfig(**options))
    seen.reset(2)
    blind.reset(2)
    # The PRM lies on the map's own pixels, and walls hide some of what is in range.
    assert seen.graph.occupancy.cell < 1.5
    assert not seen.graph.occupancy.is_occupied(seen.graph.positions).any()
    assert seen.fov_matrix.nnz < blind.fov_matrix.nnz
    env = SATGraphEnv(render_mode="rgb_array", line_of_sight=True, max_steps=20, **options)
    agent = GreedyAgent()
    obs, info = env.reset(seed=0)
    agent.reset(env, seed=0)
    for _ in range(20):
        obs, _, _, _, info = env.step(agent.act(obs, info))
        assert not info["invalid_action"]
    assert env.render().shape[2] == 3


def test_team_envs_on_a_prm_render_and_act_jointly():
    env = gym.make("SATGraph-Team-v0", render_mode="rgb_array", **PRM).unwrapped
    assert env.action_space.nvec.tolist() == [12, 12]
    obs, info = env.reset(seed=0)
    assert obs["neighbors"].shape == (2, 12) and env.action_masks().shape == (2, 12)
    rng = np.random.default_rng(0)
    for _ in range(10):
        moves = [random_valid_action(mask, rng) for mask in env.action_masks()]
        obs, _, _, _, info = env.step(moves)
        assert not info["invalid_actions"].any()
    assert info["robots"].dtype == np.float64 and env.render().ndim == 3


def test_a_wide_graph_renders_within_the_frame_bound():
    graph = nx.Graph()
    graph.add_node("a", x=0.0, y=0.0)
    graph.add_node("b", x=1.0, y=0.0)
    graph.add_node("c", x=2000.0, y=0.0)
    graph.add_edges_from([("a", "b"), ("b", "c")])
    env = SATGraphEnv(graph=graph, render_mode="rgb_array", render_cell_pixels=24)
    env.reset(seed=0)
    frame = env.render()
    assert max(frame.shape[:2]) <= 8192


def test_episodes_report_the_distance_travelled_in_metres():
    from sb3_satgraph.baselines import make_baseline
    from sb3_satgraph.evaluation import run_episode

    lattice = SATGraphEnv(grid_size=9, num_targets=2, max_steps=30, resolution=2.5)
    result = run_episode(lattice, make_baseline("greedy"), seed=3)
    assert result.robot_metres[0] == pytest.approx(2.5 * result.robot_distance[0])
    prm = SATGraphEnv(graph="prm", grid_size=9, num_targets=2, max_steps=30)
    result = run_episode(prm, make_baseline("greedy"), seed=3)
    # PRM edges have other lengths than the spacing: metres are not moves x resolution.
    assert result.robot_distance[0] > 0 and result.robot_metres[0] > 0
    assert result.robot_metres[0] != pytest.approx(5.5 * result.robot_distance[0])
