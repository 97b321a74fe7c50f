"""Every invalid option fails at construction with a ValueError naming it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.world import WorldConfig, default_max_steps

BAD_OPTIONS = [
    ({"grid_size": 1}, "grid_size"),
    ({"grid_size": 0}, "grid_size"),
    ({"grid_size": 3.5}, "grid_size"),
    ({"obstacle_density": 1.0}, "obstacle_density"),
    ({"obstacle_density": -0.1}, "obstacle_density"),
    ({"sensor_range": 0.0}, "sensor_range"),
    ({"sensor_range": -3}, "sensor_range"),
    ({"n_vel": 0}, "n_vel"),
    ({"num_targets": -1}, "num_targets"),
    ({"num_targets": (4, 2)}, "num_targets"),
    ({"num_targets": (-1, 2)}, "num_targets"),
    ({"num_targets": (1, 2, 3)}, "num_targets"),
    ({"task": "explore"}, "task"),
    ({"search_init": "half"}, "search_init"),
    ({"resolution": float("nan")}, "resolution"),
    ({"sensor_range": float("inf")}, "sensor_range"),
    ({"diffusion_coef": float("nan")}, "diffusion_coef"),
    ({"diffusion_coef": 1.5}, "diffusion_coef"),
    ({"w_search": float("inf")}, "w_search"),
    ({"w_track": -1.0}, "w_track"),
    ({"p_detect": 0.0}, "p_detect"),
    ({"p_detect": 1.2}, "p_detect"),
    ({"h_term": 0.0}, "h_term"),
    ({"max_steps": 0}, "max_steps"),
    ({"reward_scale": 0.0}, "reward_scale"),
    ({"position_scale": -1.0}, "position_scale"),
    ({"line_of_sight": "yes"}, "line_of_sight"),
    ({"obstacles": "forest"}, "obstacles"),
    ({"obstacles": 3}, "obstacles"),
    ({"obstacles": np.zeros((4, 5), dtype=bool)}, "obstacles"),
    ({"obstacles": np.ones((4, 4), dtype=bool)}, "obstacles"),
    ({"obstacles": np.zeros((6, 6), dtype=bool), "grid_size": 5}, "obstacles"),
    ({"obstacles": np.full((4, 4), 2)}, "obstacles"),
    ({"max_nodes": 100}, "max_nodes"),
    ({"max_edges": 10}, "max_edges"),
    ({"render_mode": "ansi"}, "render_mode"),
    ({"frobnicate": 1}, "frobnicate"),
]


@pytest.mark.parametrize(("options", "name"), BAD_OPTIONS)
def test_bad_option_raises_value_error_naming_it(options, name):
    with pytest.raises(ValueError, match=name):
        SATGraphEnv(**options)


def test_bad_option_through_gym_make():
    with pytest.raises(ValueError, match="grid_size"):
        gym.make("SATGraph-v0", grid_size=1)


def test_bad_map_files(tmp_path):
    with pytest.raises(ValueError, match="obstacles"):
        SATGraphEnv(obstacles=tmp_path / "missing.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text("..x\n...\n...\n")
    with pytest.raises(ValueError, match="only contain"):
        SATGraphEnv(obstacles=bad)
    ragged = tmp_path / "ragged.txt"
    ragged.write_text("...\n..\n...\n")
    with pytest.raises(ValueError, match="different lengths"):
        SATGraphEnv(obstacles=ragged)
    full = tmp_path / "full.txt"
    full.write_text("##\n##\n")
    with pytest.raises(ValueError, match="no free node"):
        SATGraphEnv(obstacles=full)


def test_max_nodes_for_a_user_map_is_exact():
    grid = np.zeros((4, 4), dtype=bool)
    grid[1:3, 1:3] = True  # 12 free nodes
    env = SATGraphEnv(obstacles=grid)
    assert env.max_nodes == 13
    with pytest.raises(ValueError, match="max_nodes"):
        SATGraphEnv(obstacles=grid, max_nodes=12)


def test_default_max_steps_matches_the_thesis():
    assert [default_max_steps("sat", g) for g in (11, 15, 21)] == [200, 800, 2000]
    assert [default_max_steps("search", g) for g in (11, 15, 21)] == [200, 800, 2000]
    assert default_max_steps("track", 21) == 250
    sizes = [5, 9, 11, 13, 15, 18, 21, 30]
    steps = [default_max_steps("sat", g) for g in sizes]
    assert steps == sorted(steps) and steps[0] >= 10
    assert WorldConfig(grid_size=13).max_steps == default_max_steps("sat", 13)


def test_num_targets_accepts_int_and_range():
    assert WorldConfig(num_targets=3).num_targets == (3, 3)
    assert WorldConfig(num_targets=[1, 6]).num_targets == (1, 6)
    assert WorldConfig(num_targets=np.int64(2)).num_targets == (2, 2)
