"""Target motion other than the random walk (MODEL.md 13)."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_satgraph.envs import SATGraphEnv
from sb3_satgraph.world.config import WorldConfig
from sb3_satgraph.world.motion import TargetMotion, neighbour_bearings
from sb3_satgraph.world.world import SearchTrackWorld


def _trajectory(steps: int = 120, seed: int = 5, **options) -> tuple[np.ndarray, SearchTrackWorld]:
    """The targets' nodes after every step of a robot walking east and west."""
    config = WorldConfig(task="track", grid_size=11, num_targets=4, n_vel=1, **options)
    world = SearchTrackWorld(config)
    world.reset(seed)
    rows, robots = [], []
    for t in range(steps):
        world.step(1 if (t // 5) % 2 == 0 else 3)
        rows.append(world.targets.copy())
        robots.append(world.robot)
    world.robot_trajectory = np.array(robots)
    return np.array(rows), world


def test_bearings_are_clockwise_from_north():
    positions = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]])
    neighbors = np.array([[1, 2, 3, 4], [-1, -1, 0, -1]] + [[-1] * 4] * 3)
    bearings = neighbour_bearings(positions, neighbors)
    np.testing.assert_allclose(bearings[0], [0.0, np.pi / 2, np.pi, 3 * np.pi / 2])
    assert bearings[1, 2] == pytest.approx(np.pi) and np.isnan(bearings[1, 0])


def test_the_default_motion_is_the_random_walk_draw_for_draw():
    walk, _ = _trajectory()
    named, _ = _trajectory(target_motion="random_walk")
    assert np.array_equal(walk, named)
    # A persistent target that never keeps, and an evasive one while the robot is out of
    # its range, use the random walk's own draws: the same trajectories.
    never_keeps, _ = _trajectory(target_motion="persistent", p_keep=0.0)
    assert np.array_equal(walk, never_keeps)
    far, world = _trajectory(target_motion="evasive", evade_range=1e-6)
    # Only a target on the robot's own node is within 1e-6 m: equal up to the first one.
    shared = (far == world.robot_trajectory[:, None]).any(axis=1)
    first = int(np.argmax(shared)) if shared.any() else len(walk)
    assert first > 5
    assert np.array_equal(walk[: first + 1], far[: first + 1])


def test_persistent_targets_keep_their_heading():
    config = WorldConfig(
        task="track",
        grid_size=15,
        obstacles="empty",
        num_targets=6,
        n_vel=1,
        target_motion="persistent",
        p_keep=1.0,
    )
    world = SearchTrackWorld(config)
    world.reset(3)
    cells = world.graph.cells
    straight = turns = 0
    previous = None
    for _ in range(60):
        before = world.targets.copy()
        world.step(0)
        step = cells[world.targets] - cells[before]
        if previous is not None:
            moved = (np.abs(step).sum(1) == 1) & (np.abs(previous).sum(1) == 1)
            same = (step == previous).all(1)
            straight += int((moved & same).sum())
            turns += int((moved & ~same).sum())
        previous = step
    # Always moving, turning only at walls: far straighter than a random walk (1 in 4).
    assert straight > 5 * turns
    assert np.all(np.isfinite(world.target_headings))


def test_evasive_targets_never_let_the_robot_come_closer_on_their_tick():
    config = WorldConfig(
        task="track",
        grid_size=11,
        obstacles="empty",
        num_targets=5,
        n_vel=1,
        target_motion="evasive",
        evade_range=30.0,
    )
    world = SearchTrackWorld(config)
    world.reset(2)
    motion, positions = world._motion, world.graph.positions
    rng = np.random.default_rng(0)
    for _ in range(40):
        targets = world.targets.copy()
        moved, _ = motion.tick(rng, targets, None, world.robots)
        before = np.linalg.norm(positions[targets] - positions[world.robot], axis=1)
        after = np.linalg.norm(positions[moved] - positions[world.robot], axis=1)
        near = before <= 30.0
        assert np.all(after[near] >= before[near] - 1e-9)
        assert np.any(after[near] > before[near]) or not near.any()
        world.step(int(rng.integers(4)))


@pytest.mark.parametrize("motion", ["persistent", "evasive"])
def test_other_motions_are_reproducible_and_differ_from_the_walk(motion):
    first, _ = _trajectory(target_motion=motion)
    again, _ = _trajectory(target_motion=motion)
    walk, _ = _trajectory()
    assert np.array_equal(first, again)
    assert not np.array_equal(first, walk)


def test_the_env_takes_the_motion_and_beliefs_stay_probabilities():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=3, target_motion="evasive")
    obs, _ = env.reset(seed=1)
    for _ in range(50):
        obs, *_ = env.step(int(np.flatnonzero(obs["action_mask"])[0]))
    world = env.unwrapped.world
    np.testing.assert_allclose(world.beliefs[world.known].sum(axis=1), 1.0)


@pytest.mark.parametrize(
    "options, match",
    [
        (dict(target_motion="brownian"), "target_motion"),
        (dict(p_keep=1.5), "p_keep"),
        (dict(p_keep="high"), "p_keep"),
        (dict(evade_range=0.0), "evade_range"),
        (dict(evade_range=float("inf")), "evade_range"),
    ],
)
def test_bad_motion_options_raise(options, match):
    with pytest.raises(ValueError, match=match):
        WorldConfig(**options)


def test_a_motion_without_its_stream_is_refused():
    with pytest.raises(ValueError, match="rng"):
        TargetMotion("evasive", np.zeros((1, 4), dtype=np.int64) - 1, np.zeros((1, 2)))


def test_motion_15_points_meet_the_same_episodes_other_scenarios_do_not():
    from sb3_satgraph.evaluation.scenarios import get_scenario

    motion = get_scenario("motion-15")
    labels = {motion.seed_label(options) for _, options in motion.points()}
    assert labels == {"all"}
    sat = get_scenario("sat-15")
    points = sat.points()
    assert [sat.seed_label(options) for _, options in points] == [label for label, _ in points]
    overrides = {"obstacles": "empty"}
    assert [sat.seed_label(o, overrides) for _, o in sat.points(overrides)] == [
        label for label, _ in sat.points(overrides)
    ]


def _episodes(rows):
    import pandas as pd

    return pd.DataFrame(rows, columns=["point", "agent", "episode", "seed", "member", "jbar"])


def test_point_change_table_pairs_the_points_episode_by_episode():
    from sb3_satgraph.evaluation.report import point_change_table

    rows = []
    for episode, seed in enumerate((11, 12, 13)):
        for agent, base, loss in (("ours", 0.5, 0.01), ("greedy", 0.6, 0.05)):
            # Episodes differ a lot, the losses little: only pairing sees them.
            rows.append(("m=walk", agent, episode, seed, 0, base + episode))
            rows.append(("m=evasive", agent, episode, seed, 0, base + episode - loss))
    changes = point_change_table(_episodes(rows), "m=walk", reference="ours")
    by_agent = changes.set_index("agent")
    assert by_agent.loc["ours", "change"] == pytest.approx(-0.01)
    assert by_agent.loc["greedy", "change"] == pytest.approx(-0.05)
    assert by_agent.loc["greedy", "vs_reference"] == pytest.approx(0.04)
    assert by_agent.loc["greedy", "verdict"] == "less"
    assert list(changes["agent"]) == ["ours", "greedy"]


def test_point_change_table_refuses_points_of_other_episodes():
    from sb3_satgraph.evaluation.report import point_change_table

    rows = [("a", "x", 0, 1, 0, 0.5), ("b", "x", 0, 2, 0, 0.4)]
    with pytest.raises(ValueError, match="same episodes"):
        point_change_table(_episodes(rows), "a")
    with pytest.raises(ValueError, match="baseline_point"):
        point_change_table(_episodes(rows), "c")
