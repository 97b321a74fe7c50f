"""The robot's field of view on the lattice (MODEL.md 3)."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from sb3_satgraph.world.graph import LatticeGraph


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
    graph: LatticeGraph, sensor_range: float, line_of_sight: bool = False
) -> sp.csr_matrix:
    """Boolean ``(N, N)`` matrix whose row k marks the nodes the robot sees from node k.

    A node is seen when it is free and within ``sensor_range`` metres (Euclidean) of the
    robot's node; with ``line_of_sight`` it must also not be hidden by an occupied cell on
    the straight segment between the two lattice points.
    """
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
    fov = sp.csr_matrix((np.ones(len(r), dtype=bool), (r, c)), shape=(n, n))
    fov.sort_indices()
    return fov
