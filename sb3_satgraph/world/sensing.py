"""The robot's field of view on a world graph (MODEL.md 3 and 12).

On the lattice it is built from a stencil of cell offsets (line of sight through the cells
the segment crosses); on any other graph from a k-d tree of the node positions (line of
sight: the segment sampled against the graph's occupancy map).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from sb3_satgraph.world.graph import LatticeGraph, WorldGraph
from sb3_satgraph.world.limits import MAX_FOV_ENTRIES
from sb3_satgraph.world.sparse import csr_from_pairs


def _reach(sensor_range: float, resolution: float, grid_size: int) -> int:
    """Lattice steps of the field of view's radius, clipped to ``grid_size - 1``.

    No offset longer than ``grid_size - 1`` lands inside the map, so the clip changes no
    field of view; it keeps a huge range (or a tiny resolution) from sizing the stencil.
    """
    ratio = sensor_range / resolution  # may be inf for extreme but finite inputs
    return grid_size - 1 if ratio >= grid_size - 1 else int(math.floor(ratio))


def _stencil(sensor_range: float, resolution: float, grid_size: int) -> np.ndarray:
    """Cell offsets ``(dr, dc)`` within ``sensor_range`` metres, the centre included,
    that can land inside a ``grid_size`` map."""
    reach = _reach(sensor_range, resolution, grid_size)
    d = np.arange(-reach, reach + 1)
    dr, dc = np.meshgrid(d, d, indexing="ij")
    dist = np.hypot(dr, dc) * resolution
    keep = dist <= sensor_range + 1e-9
    return np.stack([dr[keep], dc[keep]], axis=1)


def stencil_size(sensor_range: float, resolution: float, grid_size: int) -> int:
    """Nodes of the largest field of view on a ``grid_size`` map (no obstacles).

    Counted row by row, without building the stencil, so that
    :class:`~sb3_satgraph.world.WorldConfig` can bound it before anything is allocated.
    """
    reach = _reach(sensor_range, resolution, grid_size)
    dr = np.arange(-reach, reach + 1, dtype=np.float64)
    # Per row offset dr: the columns dc with hypot(dr, dc) * resolution <= range, as in
    # _stencil (same tolerance); checked exactly at the boundary column.
    total = 0
    limit = sensor_range + 1e-9
    radius = min(limit / resolution, reach + 1.0)  # no overflow when squared
    for row in dr:
        width = int(math.floor(math.sqrt(max(radius * radius - row * row, 0.0))))
        width = min(width, reach)
        while width >= 0 and math.hypot(row, width) * resolution > limit:
            width -= 1
        while width < reach and math.hypot(row, width + 1) * resolution <= limit:
            width += 1
        total += 2 * width + 1 if width >= 0 else 0
    return total


def _cells_crossed(offset: np.ndarray) -> list[list[tuple[int, int]]]:
    """For the segment from (0, 0) to ``offset``: the cells each sample point may lie in.

    The segment is sampled four times per cell length; a sample exactly on a boundary
    between cells lists both (the line slips through unless all of them are occupied).
    """
    length = float(np.hypot(*offset))
    samples = max(1, int(math.ceil(4 * length)))
    out = []
    for i in range(1, samples):
        p = offset * (i / samples)
        options = []
        for coordinate in p:
            if abs(coordinate - math.floor(coordinate) - 0.5) < 1e-9:
                options.append((int(math.floor(coordinate)), int(math.ceil(coordinate))))
            else:
                options.append((int(math.floor(coordinate + 0.5)),))
        out.append([(r, c) for r in options[0] for c in options[1]])
    return out


def field_of_view(
    graph: WorldGraph, sensor_range: float, line_of_sight: bool = False
) -> sp.csr_matrix:
    """Boolean ``(N, N)`` matrix whose row k marks the nodes the robot sees from node k.

    A node is seen when it is within ``sensor_range`` metres (Euclidean) of the robot's
    node; with ``line_of_sight`` it must also not be hidden by an occupied cell on the
    straight segment between the two nodes (the lattice's cells, or the graph's
    :class:`~sb3_satgraph.world.graph.OccupancyGrid`).

    Raises
    ------
    ValueError
        Naming ``sensor_range`` if a graph's field of view would hold more than
        :data:`~sb3_satgraph.world.limits.MAX_FOV_ENTRIES` entries; naming
        ``line_of_sight`` if the graph has no map.
    """
    if not isinstance(graph, LatticeGraph):
        return _graph_field_of_view(graph, sensor_range, line_of_sight)
    g = graph.grid_size
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    for offset in _stencil(sensor_range, graph.resolution, g):
        cells = graph.cells + offset
        inside = ((cells >= 0) & (cells < g)).all(axis=1)
        src = np.flatnonzero(inside)
        dst = graph.node_of_cell[cells[inside, 0], cells[inside, 1]]
        visible = dst >= 0
        if line_of_sight and visible.any():
            for options in _cells_crossed(offset.astype(np.float64)):
                blocked = np.ones(len(src), dtype=bool)
                for dr, dc in options:
                    blocked &= graph.occupied[graph.cells[src, 0] + dr, graph.cells[src, 1] + dc]
                visible &= ~blocked
        rows.append(src[visible])
        cols.append(dst[visible])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    n = graph.num_nodes
    return csr_from_pairs(r, c, np.ones(len(r), dtype=bool), n)


def _graph_field_of_view(
    graph: WorldGraph, sensor_range: float, line_of_sight: bool
) -> sp.csr_matrix:
    from scipy.spatial import cKDTree

    n = graph.num_nodes
    tree = cKDTree(graph.positions)
    radius = sensor_range + 1e-9  # the lattice stencil's tolerance
    entries = int(tree.count_neighbors(tree, radius))  # ordered pairs, each node with itself
    if entries > MAX_FOV_ENTRIES:
        raise ValueError(
            f"sensor_range={sensor_range:g} m gives {entries:.3g} field-of-view entries on "
            f"this graph of {n} nodes; at most {MAX_FOV_ENTRIES:.3g}: use a smaller sensor_range"
        )
    pairs = tree.query_pairs(radius, output_type="ndarray")
    if line_of_sight and len(pairs):
        if graph.occupancy is None:
            raise ValueError("line_of_sight: this graph has no map to block the view")
        points = graph.positions
        pairs = pairs[graph.occupancy.segments_free(points[pairs[:, 0]], points[pairs[:, 1]])]
    own = np.arange(n)
    r = np.concatenate([pairs[:, 0], pairs[:, 1], own])
    c = np.concatenate([pairs[:, 1], pairs[:, 0], own])
    return csr_from_pairs(r, c, np.ones(len(r), dtype=bool), n)
