"""Issue 12 items 3 and 4 and the contracts: size bounds, map files, one owner each."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.cli.evaluate import parse_overrides
from sb3_satgraph.envs.satgraph_env import ENV_OPTIONS
from sb3_satgraph.world import WORLD_OPTIONS, Action, WorldConfig
from sb3_satgraph.world.graph import DIRECTIONS, LatticeGraph
from sb3_satgraph.world.maps import empty_map
from sb3_satgraph.world.sensing import _stencil, stencil_size

# Item 3: each of these asked numpy for 10^2 GiB to PiB (or blamed position_scale).
TOO_LARGE = [
    ({"grid_size": 100_000}, "grid_size"),
    ({"grid_size": 10**9}, "grid_size"),
    ({"grid_size": 300, "sensor_range": 1e9}, "sensor_range"),
    ({"grid_size": 300, "resolution": 1e-9}, "resolution"),
    ({"num_targets": 20_000}, "num_targets"),
    ({"grid_size": 300, "num_targets": 1000}, "num_targets"),
    ({"num_targets": (1, 10**6)}, "num_targets"),
    ({"max_steps": 10**9}, "max_steps"),
    ({"n_vel": 10**9}, "n_vel"),
    ({"max_nodes": 10**9}, "max_nodes"),
    ({"max_edges": 10**9}, "max_edges"),
    ({"render_cell_pixels": 10**6}, "render_cell_pixels"),
    ({"grid_size": 150, "observation_channels": "reach_gain"}, "reach_gain"),
]


@pytest.mark.parametrize(("options", "name"), TOO_LARGE)
def test_size_options_have_upper_bounds(options, name):
    with pytest.raises(ValueError, match=name):
        SATGraphEnv(**options)


def test_a_huge_range_on_a_small_map_sees_the_whole_map():
    # The stencil is clipped to the map, so 1e9 m (or a tiny resolution) costs nothing.
    for options in ({"sensor_range": 1e9}, {"resolution": 1e-9}):
        env = SATGraphEnv(grid_size=7, obstacles="empty", max_steps=3, **options)
        env.reset(seed=0)
        assert len(env.world.fov_nodes) == 49


def test_stencil_size_counts_the_stencil():
    for sensor_range in (0.5, 5.5, 8.0, 16.5, 1e9):
        for resolution in (1.0, 5.5, 1e-9):
            for grid_size in (2, 7, 15):
                expected = len(_stencil(sensor_range, resolution, grid_size))
                assert stencil_size(sensor_range, resolution, grid_size) == expected


def test_hop_distances_refuse_huge_graphs():
    graph = LatticeGraph(empty_map(101), 1.0)  # 10201 nodes > 10^4
    with pytest.raises(ValueError, match="hop distances"):
        _ = graph.hop_distances


# Item 4: unreadable map files name `obstacles` and the path.
def test_unreadable_map_files_name_obstacles_and_the_path(tmp_path):
    garbage = tmp_path / "map.png"
    garbage.write_bytes(b"not an image at all")
    binary = tmp_path / "map.txt"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    Image.fromarray(np.zeros((6, 6), np.uint8)).save(tmp_path / "whole.png")
    truncated = tmp_path / "truncated.png"
    truncated.write_bytes((tmp_path / "whole.png").read_bytes()[:40])
    for path in (garbage, binary, truncated):
        with pytest.raises(ValueError, match="obstacles") as caught:
            SATGraphEnv(obstacles=path)
        assert str(path) in str(caught.value)


def test_transparent_pixels_are_free(tmp_path):
    # An RGBA map drawn on a transparent background (stored black, alpha 0).
    rgba = np.zeros((6, 6, 4), np.uint8)
    rgba[2:4, 2:4] = (0, 0, 0, 255)  # one opaque black 2x2 obstacle
    path = tmp_path / "map.png"
    Image.fromarray(rgba).save(path)
    config = WorldConfig(obstacles=path)
    assert config.user_map.sum() == 4 and config.max_free_nodes == 32


# Contracts.
def test_one_list_of_option_names():
    assert set(WORLD_OPTIONS) == set(WorldConfig.__dataclass_fields__) - {"user_map"}
    assert set(ENV_OPTIONS) == set(WORLD_OPTIONS) | {
        "max_nodes",
        "max_edges",
        "observation_channels",
    }
    # --set takes exactly these.
    assert parse_overrides([f"{name}=1" for name in ENV_OPTIONS]).keys() == set(ENV_OPTIONS)
    with pytest.raises(ValueError, match="unknown option"):
        parse_overrides(["render_mode=1"])


def test_action_enum_is_the_env_action():
    assert [int(a) for a in Action] == [0, 1, 2, 3]
    assert [a.name for a in Action] == ["NORTH", "EAST", "SOUTH", "WEST"]
    assert DIRECTIONS[Action.NORTH].tolist() == [1, 0]  # north is +row
    env = SATGraphEnv(grid_size=5, obstacles="empty", num_targets=1)
    assert env.action_space.n == len(Action)
    env.reset(seed=0)
    graph = env.world.graph
    for action, cell in zip(Action, ([3, 2], [2, 3], [1, 2], [2, 1]), strict=True):
        env.world.robot = int(graph.node_of_cell[2, 2])
        env.step(action)
        assert graph.cells[env.world.robot].tolist() == cell, action


def test_task_properties():
    flags = {
        task: (WorldConfig(task=task).has_search, WorldConfig(task=task).has_track)
        for task in ("search", "track", "sat")
    }
    assert flags == {"search": (True, False), "track": (False, True), "sat": (True, True)}
