"""ROS map_server maps as lattices (MODEL.md 12)."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from PIL import Image

from sb3_satgraph.envs import SATGraphEnv
from sb3_satgraph.world.config import WorldConfig
from sb3_satgraph.world.ros_map import load_ros_map

FREE, WALL, UNKNOWN = 254, 0, 205


def _write_map(tmp_path, pixels: np.ndarray, name: str = "map", **keys) -> str:
    """A map_server pair: ``pixels`` (row 0 the image's top) as PGM and its yaml."""
    Image.fromarray(pixels.astype(np.uint8)).save(tmp_path / f"{name}.pgm")
    description = dict(
        image=f"{name}.pgm",
        resolution=0.1,
        origin=[-1.0, 2.0, 0.0],
        negate=0,
        occupied_thresh=0.65,
        free_thresh=0.196,
    )
    description.update(keys)
    lines = [f"{key}: {value}" for key, value in description.items()]
    (tmp_path / f"{name}.yaml").write_text("\n".join(lines) + "\n")
    return str(tmp_path / f"{name}.yaml")


def _two_rooms(door: bool) -> np.ndarray:
    """4 m x 2 m (40 x 20 px): two 2 m rooms split by a one-pixel wall at x = 2 m."""
    pixels = np.full((20, 40), FREE)
    pixels[:, 20] = WALL
    if door:
        pixels[4:16, 20] = FREE  # a 1.2 m door in the middle of the wall
    return pixels


def test_a_thin_wall_cuts_the_lattice_and_a_door_joins_it(tmp_path):
    closed = load_ros_map(_write_map(tmp_path, _two_rooms(door=False), "closed"), 0.5)
    # 4 m x 2 m at 0.5 m: 8 columns, 4 rows, padded to an 8 x 8 square.
    assert closed.occupied.shape == (8, 8)
    assert closed.occupied[4:].all() and not closed.occupied[:4].any()
    # The wall is one pixel of a 5-pixel cell: the cells stay free, the edges across it
    # (between columns 3 and 4) are cut, both ways.
    assert closed.blocked[:4, 3, 1].all() and closed.blocked[:4, 4, 3].all()
    assert not closed.blocked[:4, :3, 1].any()
    config = WorldConfig(
        obstacles=_write_map(tmp_path, _two_rooms(door=False), "c"), resolution=0.5
    )
    assert config.user_lattice().num_nodes == 16  # one room of 4 x 4: the other is cut off
    opened = WorldConfig(obstacles=_write_map(tmp_path, _two_rooms(door=True), "o"), resolution=0.5)
    graph = opened.user_lattice()
    assert graph.num_nodes == 32
    crossings = {(int(graph.cells[a, 1]), int(graph.cells[b, 1])) for a, b in graph.edge_index.T}
    assert (3, 4) in crossings  # through the door
    door_rows = {
        int(graph.cells[a, 0])
        for a, b in graph.edge_index.T
        if graph.cells[a, 1] == 3 and graph.cells[b, 1] == 4
    }
    assert door_rows == {1, 2}  # the door spans y = 0.4 .. 1.6 m: rows centred at 0.75, 1.25


def test_thresholds_negate_and_unknown_pixels(tmp_path):
    pixels = np.full((20, 20), FREE)
    pixels[:, :10] = UNKNOWN
    occupied = load_ros_map(_write_map(tmp_path, pixels, "u"), 0.5).occupied
    assert occupied[:, :2].all() and not occupied[:4, 2:4].any()
    free = load_ros_map(_write_map(tmp_path, pixels, "f"), 0.5, unknown_as="free").occupied
    assert not free.any()
    # negate: dark is free.
    negated = load_ros_map(_write_map(tmp_path, 255 - _two_rooms(False), "n", negate=1), 0.5)
    plain = load_ros_map(_write_map(tmp_path, _two_rooms(False), "p"), 0.5)
    assert np.array_equal(negated.occupied, plain.occupied)
    assert np.array_equal(negated.blocked, plain.blocked)


def test_a_ros_map_env_passes_check_env(tmp_path):
    env = SATGraphEnv(
        obstacles=_write_map(tmp_path, _two_rooms(door=True)),
        resolution=0.5,
        sensor_range=1.0,
        num_targets=2,
        max_steps=30,
    )
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert int(obs["node_mask"].sum()) == 33  # 32 places and the abstract node


@pytest.mark.parametrize(
    "keys, match",
    [
        (dict(origin=[0.0, 0.0, 0.5]), "yaw"),
        (dict(occupied_thresh=1.5), "occupied_thresh"),
        (dict(free_thresh=0.9), "free_thresh"),
        (dict(negate=2), "negate"),
        (dict(mode="scale"), "mode"),
        (dict(image="missing.pgm"), "does not exist"),
        (dict(resolution=-1), "resolution"),
    ],
)
def test_bad_ros_maps_give_one_line_errors(tmp_path, keys, match):
    path = _write_map(tmp_path, _two_rooms(True), **keys)
    with pytest.raises(ValueError, match=match) as error:
        WorldConfig(obstacles=path, resolution=0.5)
    assert "\n" not in str(error.value) and "obstacles" in str(error.value)


def test_ros_map_files_that_are_not_maps(tmp_path):
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="not a YAML mapping"):
        WorldConfig(obstacles=str(tmp_path / "list.yaml"))
    (tmp_path / "partial.yaml").write_text("image: x.pgm\n")
    with pytest.raises(ValueError, match="lacks the keys"):
        WorldConfig(obstacles=str(tmp_path / "partial.yaml"))
    (tmp_path / "broken.yaml").write_text("image: [unclosed\n")
    with pytest.raises(ValueError, match="cannot read ROS map"):
        WorldConfig(obstacles=str(tmp_path / "broken.yaml"))
    path = _write_map(tmp_path, _two_rooms(True))
    with pytest.raises(ValueError, match="316x316"):
        WorldConfig(obstacles=path, resolution=0.001)
    with pytest.raises(ValueError, match="unknown_as"):
        WorldConfig(obstacles=path, unknown_as="maybe")
    with pytest.raises(ValueError, match="grid_size"):
        WorldConfig(obstacles=path, resolution=0.5, grid_size=5)


def test_the_shipped_building_map_is_one_connected_floor():
    from sb3_satgraph.evaluation.scenarios import get_scenario
    from sb3_satgraph.world.ros_map import BUILDING_MAP

    options = get_scenario("ros-building").env
    config = WorldConfig(**options)
    graph = config.user_lattice()
    # Every free cell is reachable through the doors, and thin walls cut edges.
    assert graph.num_nodes == int((~config.user_map).sum()) > 100
    assert config.user_blocked.any()
    env = SATGraphEnv(**{**options, "max_steps": 20})
    check_env(env, skip_render_check=True)
    assert BUILDING_MAP.is_file() and BUILDING_MAP.with_suffix(".pgm").is_file()


def test_thin_walls_are_drawn_on_the_cut_edges(tmp_path):
    def frame(door: bool) -> np.ndarray:
        env = SATGraphEnv(
            obstacles=_write_map(tmp_path, _two_rooms(door), f"d{door}"),
            resolution=0.5,
            sensor_range=0.4,
            num_targets=0,
            task="search",
            render_mode="rgb_array",
            render_cell_pixels=8,
        )
        env.reset(seed=0)
        return env.render()

    from sb3_satgraph.envs.rendering import _OBSTACLE

    # The wall between columns 3 and 4 is the right edge of column 3's cells (x = 30, 31),
    # rows 0-3 of the lattice at the bottom half of the frame; the door opens rows 1 and 2.
    def wall_rows(image: np.ndarray) -> set[int]:
        strip = (image[32:64, 30:32] == _OBSTACLE).all(axis=(1, 2))
        return {3 - y // 8 for y in np.flatnonzero(strip)}

    assert wall_rows(frame(False)) == {0, 1, 2, 3}
    assert wall_rows(frame(True)) == {0, 3}
