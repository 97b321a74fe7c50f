"""Maps, orientation, the lattice graph and the field of view."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp
from PIL import Image

import sb3_satgraph  # noqa: F401  (registers the envs)
from sb3_satgraph.world.graph import DIRECTIONS, LatticeGraph
from sb3_satgraph.world.maps import cluttered_map, largest_free_component, load_user_map
from sb3_satgraph.world.sensing import field_of_view


def test_text_and_image_maps_are_north_up(tmp_path):
    text = tmp_path / "map.txt"
    text.write_text("#...\n....\n....\n...#\n")
    grid = load_user_map(text)
    # The first text line is the highest row: its '#' is at row 3, col 0.
    assert grid[3, 0] and grid[0, 3] and grid.sum() == 2
    image = np.full((4, 4), 255, dtype=np.uint8)
    image[0, 0] = 0
    image[3, 3] = 0
    Image.fromarray(image).save(tmp_path / "map.png")
    assert np.array_equal(load_user_map(tmp_path / "map.png"), grid)


def test_array_map_rows_are_lattice_rows():
    grid = np.zeros((3, 3), dtype=bool)
    grid[2, 1] = True
    graph = LatticeGraph(grid, 1.0)
    node = graph.node_of_cell[1, 1]
    # North is +row: the centre's north neighbour (row 2, col 1) is occupied.
    assert graph.neighbors[node, 0] == -1
    assert graph.cells[graph.neighbors[node, 1]].tolist() == [1, 2]
    assert graph.cells[graph.neighbors[node, 2]].tolist() == [0, 1]
    assert graph.cells[graph.neighbors[node, 3]].tolist() == [1, 0]


def test_largest_component_is_kept():
    grid = np.zeros((5, 5), dtype=bool)
    grid[:, 2] = True  # a wall splits the map into 10 and 10 free cells ...
    grid[0, 3] = True  # ... and now 10 and 9
    kept = largest_free_component(grid)
    assert (~kept).sum() == 10 and not kept[:, :2].any() and kept[:, 3:].all()


def test_cluttered_map_density_and_connectivity(rng):
    for _ in range(20):
        grid = cluttered_map(15, 0.15, rng)
        assert 0.15 <= grid.mean() < 0.5
        assert np.array_equal(largest_free_component(grid), grid)
    assert not cluttered_map(15, 0.0, rng).any()


def test_edges_directions_and_positions(rng):
    grid = cluttered_map(9, 0.2, rng)
    graph = LatticeGraph(grid, 5.5)
    src, dst = graph.edge_index
    pairs = set(zip(src.tolist(), dst.tolist(), strict=False))
    assert all((b, a) in pairs for a, b in pairs)
    steps = graph.cells[dst] - graph.cells[src]
    assert (np.abs(steps).sum(axis=1) == 1).all()
    for k in range(graph.num_nodes):
        for d, (dr, dc) in enumerate(DIRECTIONS):
            r, c = graph.cells[k] + (dr, dc)
            inside = 0 <= r < 9 and 0 <= c < 9
            expect = graph.node_of_cell[r, c] if inside else -1
            assert graph.neighbors[k, d] == expect
    assert np.allclose(graph.positions, graph.cells[:, ::-1] * 5.5)


def test_transition_matrix_is_row_stochastic_random_walk(rng):
    graph = LatticeGraph(cluttered_map(10, 0.2, rng), 1.0)
    T = graph.transition.toarray()
    assert np.allclose(T.sum(axis=1), 1.0) and (T >= 0).all()
    for k in range(graph.num_nodes):
        nbrs = graph.neighbors[k][graph.neighbors[k] >= 0]
        assert np.allclose(T[k, nbrs], 0.2)
        assert np.isclose(T[k, k], 1 - len(nbrs) / 5)
    Abar = graph.mean_adjacency.toarray()
    assert np.allclose(Abar.sum(axis=1), 1.0)


def test_default_field_of_view_is_the_3x3_block():
    graph = LatticeGraph(np.zeros((7, 7), dtype=bool), 5.5)
    fov = field_of_view(graph, 8.0)
    centre = graph.node_of_cell[3, 3]
    seen = graph.cells[fov[centre].indices]
    assert sorted(map(tuple, seen.tolist())) == [(r, c) for r in (2, 3, 4) for c in (2, 3, 4)]
    corner = graph.node_of_cell[0, 0]
    assert fov[corner].nnz == 4


@pytest.mark.parametrize("line_of_sight", [False, True])
def test_line_of_sight_hides_nodes_behind_a_wall(line_of_sight):
    grid = np.zeros((7, 7), dtype=bool)
    grid[1:6, 3] = True  # a wall in column 3
    graph = LatticeGraph(grid, 1.0)
    fov = field_of_view(graph, 3.0, line_of_sight)
    robot = graph.node_of_cell[3, 1]
    seen = {tuple(c) for c in graph.cells[fov[robot].indices].tolist()}
    behind = {(3, 4)}
    assert behind <= seen if not line_of_sight else not behind & seen
    assert (3, 2) in seen and (3, 0) in seen


def _scipy_csr(rows, cols, values, size):
    matrix = sp.csr_matrix((values, (rows, cols)), shape=(size, size))
    matrix.sort_indices()
    return matrix


def _same_arrays(a, b) -> bool:
    return a.shape == b.shape and all(
        np.array_equal(getattr(a, k), getattr(b, k)) and getattr(a, k).dtype == getattr(b, k).dtype
        for k in ("indptr", "indices", "data")
    )


@pytest.mark.parametrize("dtype", [bool, np.float64])
def test_csr_from_pairs_builds_scipys_arrays(dtype):
    from sb3_satgraph.world.sparse import csr_from_pairs

    rng = np.random.default_rng(7)
    size = 50
    pairs = rng.permutation(np.stack(np.nonzero(rng.random((size, size)) < 0.1), axis=1))
    values = (rng.random(len(pairs)) + 0.5).astype(dtype)
    built = csr_from_pairs(pairs[:, 0], pairs[:, 1], values, size)
    assert _same_arrays(built, _scipy_csr(pairs[:, 0], pairs[:, 1], values, size))
    # A repeated pair is summed, as scipy sums it; no pairs at all is an empty matrix.
    twice, again = np.concatenate([pairs, pairs[:3]]), np.concatenate([values, values[:3]])
    summed = csr_from_pairs(twice[:, 0], twice[:, 1], again, size)
    assert _same_arrays(summed, _scipy_csr(twice[:, 0], twice[:, 1], again, size))
    empty = csr_from_pairs(np.zeros(0, int), np.zeros(0, int), np.zeros(0, dtype), size)
    assert _same_arrays(empty, _scipy_csr([], [], np.zeros(0, dtype), size))


@pytest.mark.parametrize("source", ["lattice", "prm"])
def test_a_worlds_operators_are_scipys_arrays(source):
    options = (
        dict(grid_size=13, obstacles="cluttered")
        if source == "lattice"
        else dict(graph="prm", obstacles="cluttered", prm_nodes=90)
    )
    env = gym.make("SATGraph-v0", num_targets=2, line_of_sight=True, **options)
    env.reset(seed=4)
    world = env.unwrapped.world
    graph, n = world.graph, world.graph.num_nodes
    src, slot = np.nonzero(graph.neighbors >= 0)
    dst = graph.neighbors[src, slot]
    assert _same_arrays(graph.adjacency, _scipy_csr(src, dst, np.ones(len(src)), n))
    mean = np.divide(1.0, graph.degree, out=np.zeros(n), where=graph.degree > 0)[src]
    assert _same_arrays(graph.mean_adjacency, _scipy_csr(src, dst, mean, n))
    stay = 1.0 - graph.degree / (graph.walk_degree + 1.0)
    rows, cols = np.concatenate([src, np.arange(n)]), np.concatenate([dst, np.arange(n)])
    moves = np.concatenate([np.full(len(src), 1.0 / (graph.walk_degree + 1.0)), stay])
    assert _same_arrays(graph.transition, _scipy_csr(rows, cols, moves, n))
    assert _same_arrays(graph.transition_t, graph.transition.T.tocsr())
    view = world.fov_matrix
    view_rows, view_cols = view.nonzero()
    assert _same_arrays(view, _scipy_csr(view_rows, view_cols, np.ones(len(view_rows), bool), n))
    assert _same_arrays(world._fov_float, view.astype(np.float64))
