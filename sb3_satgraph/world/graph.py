"""World graphs and their fixed operators (MODEL.md 1, 3, 4 and 12).

A :class:`WorldGraph` is N nodes with metric positions, undirected edges and K move slots
per node: the one structure the world, sensing, beliefs, observation and planners read.
The square lattice (:class:`LatticeGraph`, four direction slots) is one world graph among
others; user graphs and PRMs (:mod:`sb3_satgraph.world.sources`) are built with
:meth:`WorldGraph.from_edges`, whose slots are the neighbours in order of bearing.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from sb3_satgraph.world import kernels
from sb3_satgraph.world.sparse import csr_from_pairs, csr_with_values


class Action(IntEnum):
    """The robot's moves, the env's ``Discrete(4)`` actions. North is +row."""

    NORTH = 0
    EAST = 1
    SOUTH = 2
    WEST = 3


#: Row / column step of each action, indexed by :class:`Action`: north (+row), east
#: (+col), south (-row), west (-col).
DIRECTIONS = np.array([(1, 0), (0, 1), (-1, 0), (0, -1)], dtype=np.int64)
DIRECTION_NAMES = tuple(action.name.lower() for action in Action)
#: The all-pairs hop distances are a dense (N, N) array (8 bytes an entry, twice while
#: they are computed): planners that need them refuse larger maps.
MAX_HOP_NODES = 10_000
#: The most move slots K a world graph may have (``max_degree``, MODEL.md 12).
MAX_DEGREE = 16


@dataclass(frozen=True)
class OccupancyGrid:
    """An occupancy map in the world's metric frame, for line of sight and PRMs.

    Attributes
    ----------
    occupied : numpy.ndarray
        ``(rows, cols)`` bool ``[row, col]``, true = occupied, row 0 the southernmost.
    cell : float
        Side of one cell in metres.
    origin : tuple of float
        ``(x, y)`` in metres of the south-west corner of cell ``(0, 0)``. Everything
        outside the grid counts as occupied.
    """

    occupied: np.ndarray
    cell: float
    origin: tuple[float, float]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the grid in metres."""
        rows, cols = self.occupied.shape
        x0, y0 = self.origin
        return x0, y0, x0 + cols * self.cell, y0 + rows * self.cell

    def is_occupied(self, points: np.ndarray) -> np.ndarray:
        """``(...)`` bool: each ``(..., 2)`` point ``(x, y)`` lies in an occupied cell (or
        off the grid)."""
        col = np.floor((points[..., 0] - self.origin[0]) / self.cell).astype(np.int64)
        row = np.floor((points[..., 1] - self.origin[1]) / self.cell).astype(np.int64)
        rows, cols = self.occupied.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        out = np.ones(row.shape, dtype=bool)
        out[inside] = self.occupied[row[inside], col[inside]]
        return out

    def segments_free(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """``(P,)`` bool: the straight segment between each pair of ``(P, 2)`` points
        crosses no occupied cell (sampled four times per cell length, both ends
        included)."""
        starts = np.asarray(starts, dtype=np.float64)
        ends = np.asarray(ends, dtype=np.float64)
        free = np.ones(len(starts), dtype=bool)
        if not len(starts):
            return free
        length = np.hypot(*(ends - starts).T)
        samples = max(2, int(np.ceil(4.0 * length.max() / self.cell)) + 1)
        fraction = np.linspace(0.0, 1.0, samples)
        # Chunks of segments keep the sample array at about 2e6 points.
        chunk = max(1, 2_000_000 // samples)
        for first in range(0, len(starts), chunk):
            a, b = starts[first : first + chunk], ends[first : first + chunk]
            points = a[:, None, :] + fraction[None, :, None] * (b - a)[:, None, :]
            free[first : first + chunk] = ~self.is_occupied(points).any(axis=1)
        return free

    def sample_free(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """``(count, 2)`` points drawn uniformly in the free space (a free cell uniformly,
        then a uniform point in it; every cell has the same area)."""
        cells = np.flatnonzero(~self.occupied.ravel())
        if not len(cells):
            raise ValueError("obstacles: the map has no free space to draw PRM nodes in")
        pick = cells[rng.integers(len(cells), size=count)]
        row, col = np.divmod(pick, self.occupied.shape[1])
        offset = rng.random((count, 2))
        x = self.origin[0] + (col + offset[:, 0]) * self.cell
        y = self.origin[1] + (row + offset[:, 1]) * self.cell
        return np.stack([x, y], axis=1)


def bearings(positions: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Bearing in radians, clockwise from north (+y), in ``[0, 2 pi)``, of each edge."""
    offset = positions[dst] - positions[src]
    return np.mod(np.arctan2(offset[:, 0], offset[:, 1]), 2 * np.pi)


class WorldGraph:
    """A world graph (MODEL.md 12): N nodes with metric positions, undirected edges
    (stored in both directions) and K move slots per node.

    Build one with :meth:`from_edges` (slots by bearing) or through :class:`LatticeGraph`
    (slots = directions). Every operator of the model is derived here from ``neighbors``.

    Parameters
    ----------
    positions : numpy.ndarray
        ``(N, 2)`` node positions ``(x, y)`` in metres.
    neighbors : numpy.ndarray
        ``(N, K)`` node reached through each move slot, -1 where the slot is empty. Every
        edge must appear from both of its ends.
    walk_degree : int, optional
        d of the targets' random walk, ``T[k, b] = 1 / (d + 1)``; default the largest
        degree (the lattice passes 4).
    occupancy : OccupancyGrid, optional
        The map the graph was built on (line of sight), None for a user graph without one.
    labels : list, optional
        The user's node labels, in node order (user graphs).
    spacing : float, optional
        Metres of one "cell" when drawn (default the median edge length).

    Attributes
    ----------
    num_nodes, num_edges, num_slots : int
        N, directed edges E, move slots K.
    positions, neighbors : numpy.ndarray
        As given (float64, int64).
    degree : numpy.ndarray
        ``(N,)`` neighbours of each node.
    edge_index : numpy.ndarray
        ``(2, E)`` directed edges, sorted by source (then by slot).
    adjacency : scipy.sparse.csr_matrix
        ``A``, one per directed edge.
    mean_adjacency : scipy.sparse.csr_matrix
        ``D^-1 A``: ``mean_adjacency @ h`` is the mean of ``h`` over each node's neighbours.
    transition : scipy.sparse.csr_matrix
        The targets' random walk: ``T[k, b] = 1/(d+1)`` per neighbour b,
        ``T[k, k] = 1 - deg(k)/(d+1)``.
    transition_t : scipy.sparse.csr_matrix
        ``T^T`` in CSR (``B T`` is computed as ``T^T B^T``).
    walk_degree : int
        d.
    """

    #: Whether the graph is a square lattice (slots = the four directions of :class:`Action`).
    is_lattice = False

    def __init__(
        self,
        positions: np.ndarray,
        neighbors: np.ndarray,
        walk_degree: int | None = None,
        occupancy: OccupancyGrid | None = None,
        labels: list | None = None,
        spacing: float | None = None,
    ) -> None:
        self.positions = np.asarray(positions, dtype=np.float64)
        self.neighbors = np.asarray(neighbors, dtype=np.int64)
        self.num_nodes = n = len(self.neighbors)
        self.num_slots = int(self.neighbors.shape[1])
        self.occupancy = occupancy
        self.labels = labels
        self.degree = (self.neighbors >= 0).sum(axis=1)
        d = int(self.degree.max()) if walk_degree is None and n else int(walk_degree or 0)
        self.walk_degree = d

        src, slot = np.nonzero(self.neighbors >= 0)
        dst = self.neighbors[src, slot]
        self.edge_index = np.stack([src, dst]).astype(np.int64)
        self.num_edges = self.edge_index.shape[1]

        self.adjacency = csr_from_pairs(src, dst, np.ones(self.num_edges), n)
        inv_degree = np.divide(1.0, self.degree, out=np.zeros(n), where=self.degree > 0)
        # Row by row the same entries: the adjacency's order, each entry its row's 1 / d.
        self.mean_adjacency = csr_with_values(
            self.adjacency, np.repeat(inv_degree, np.diff(self.adjacency.indptr))
        )
        stay = 1.0 - self.degree / (d + 1.0)
        rows = np.concatenate([src, np.arange(n)])
        cols = np.concatenate([dst, np.arange(n)])
        vals = np.concatenate([np.full(self.num_edges, 1.0 / (d + 1.0)), stay])
        self.transition = csr_from_pairs(rows, cols, vals, n)
        # B @ T for a stack of row beliefs is computed as T^T @ B^T; keep T^T in CSR.
        self.transition_t = csr_from_pairs(cols, rows, vals, n)
        if spacing is None:
            lengths = np.hypot(*(self.positions[dst] - self.positions[src]).T)
            spacing = float(np.median(lengths)) if len(lengths) else 1.0
        self.spacing = float(spacing) if spacing and spacing > 0 else 1.0
        self._hops: np.ndarray | None = None

    @classmethod
    def from_edges(
        cls,
        positions: np.ndarray,
        edges: np.ndarray,
        max_degree: int | None = None,
        occupancy: OccupancyGrid | None = None,
        labels: list | None = None,
        spacing: float | None = None,
    ) -> WorldGraph:
        """The graph of undirected ``edges`` ``(E, 2)`` (each listed once, no self-loops),
        with slots by bearing (MODEL.md 12).

        Slots ``0 .. deg-1`` of a node are its neighbours in order of bearing, clockwise
        from north (+y), ties by node index; slots up to ``max_degree`` (default the
        largest degree) are empty.

        Raises
        ------
        ValueError
            If a node has more neighbours than ``max_degree``.
        """
        positions = np.asarray(positions, dtype=np.float64)
        n = len(positions)
        edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        src = np.concatenate([edges[:, 0], edges[:, 1]])
        dst = np.concatenate([edges[:, 1], edges[:, 0]])
        degree = np.bincount(src, minlength=n)
        largest = int(degree.max()) if n else 0
        k = largest if max_degree is None else int(max_degree)
        if largest > k:
            raise ValueError(
                f"max_degree={k}: the graph has a node with {largest} neighbours; "
                f"pass max_degree >= {largest} (at most {MAX_DEGREE})"
            )
        order = np.lexsort((dst, bearings(positions, src, dst), src))
        src, dst = src[order], dst[order]
        start = np.concatenate([[0], np.cumsum(degree)[:-1]])
        slot = np.arange(len(src)) - start[src]
        neighbors = np.full((n, max(k, 1)), -1, dtype=np.int64)
        neighbors[src, slot] = dst
        return cls(positions, neighbors, occupancy=occupancy, labels=labels, spacing=spacing)

    @property
    def hop_distances(self) -> np.ndarray:
        """``(N, N)`` shortest-path lengths in edges (computed once, on first use).

        Raises
        ------
        ValueError
            If the graph has more than :data:`MAX_HOP_NODES` nodes (the array alone would
            take ``8 N^2`` bytes).
        """
        if self._hops is None:
            if self.num_nodes > MAX_HOP_NODES:
                raise ValueError(
                    f"grid_size: all-pairs hop distances of {self.num_nodes} nodes would need "
                    f"{16 * self.num_nodes**2 / 2**30:.1f} GiB; planners and the reach_gain "
                    f"channel take maps of at most {MAX_HOP_NODES} free nodes"
                )
            if kernels.available() and self.num_nodes:
                self._hops = kernels.hop_counts(self.neighbors)
            else:
                from scipy.sparse.csgraph import shortest_path

                hops = shortest_path(self.adjacency, method="D", unweighted=True)
                self._hops = np.where(np.isfinite(hops), hops, -1).astype(np.int64)
        return self._hops

    def move(self, nodes: np.ndarray | int, slots: np.ndarray | int) -> np.ndarray:
        """Nodes reached by moving each node through its slot, staying where none exists."""
        nxt = self.neighbors[nodes, slots]
        return np.where(nxt >= 0, nxt, nodes)


class LatticeGraph(WorldGraph):
    """The square lattice of an occupancy grid (MODEL.md 1): free cells joined to their
    free 4-neighbours, slots = the four directions of :class:`Action`.

    Parameters
    ----------
    occupied : numpy.ndarray
        Square boolean grid ``[row, col]``, true = occupied, already reduced to one free
        component (see :func:`sb3_satgraph.world.maps.largest_free_component`).
    resolution : float
        Lattice spacing in metres.
    blocked : numpy.ndarray, optional
        ``(grid_size, grid_size, 4)`` bool: edges cut although both cells are free (a ROS
        map's thin walls, :mod:`~sb3_satgraph.world.ros_map`), set on both ends.
    max_degree : int, optional
        K >= 4: slots 4 .. K-1 are always empty (a lattice in the action space of a
        graph with more slots); default 4.
    occupancy : OccupancyGrid, optional
        The map for other uses (PRMs); default the grid itself, one cell per lattice point.

    Attributes
    ----------
    num_nodes : int
        Number of free nodes N; nodes are numbered in row-major order of their cells.
    cells : numpy.ndarray
        ``(N, 2)`` integer ``(row, col)`` of each node.
    positions : numpy.ndarray
        ``(N, 2)`` metric ``(x, y) = (col, row) * resolution``.
    node_of_cell : numpy.ndarray
        ``(grid_size, grid_size)`` node index of each cell, -1 where occupied.
    neighbors : numpy.ndarray
        ``(N, K)`` node index of the neighbour in each direction (column = :class:`Action`),
        -1 if none.
    transition : scipy.sparse.csr_matrix
        The targets' random-walk matrix: ``T[k, b] = 1/5`` per neighbour b,
        ``T[k, k] = 1 - deg(k)/5`` (d = 4 whatever the map).

    Every other attribute is :class:`WorldGraph`'s.
    """

    is_lattice = True

    def __init__(
        self,
        occupied: np.ndarray,
        resolution: float,
        blocked: np.ndarray | None = None,
        max_degree: int | None = None,
    ) -> None:
        self.occupied = np.asarray(occupied, dtype=bool)
        self.grid_size = int(self.occupied.shape[0])
        self.resolution = float(resolution)
        free = ~self.occupied
        self.cells = np.argwhere(free).astype(np.int64)
        n = len(self.cells)
        self.node_of_cell = np.full(self.occupied.shape, -1, dtype=np.int64)
        self.node_of_cell[free] = np.arange(n)
        positions = self.cells[:, ::-1].astype(np.float64) * self.resolution

        g = self.grid_size
        targets = self.cells[:, None, :] + DIRECTIONS[None, :, :]
        inside = ((targets >= 0) & (targets < g)).all(axis=2)
        clipped = np.clip(targets, 0, g - 1)
        #: ``(grid_size, grid_size, 4)`` edges cut between free cells (a ROS map's thin
        #: walls), or None.
        self.blocked = blocked
        if blocked is not None:
            inside &= ~blocked[self.cells[:, 0], self.cells[:, 1]]
        neighbors = np.where(inside, self.node_of_cell[clipped[..., 0], clipped[..., 1]], -1)
        k = len(Action) if max_degree is None else int(max_degree)
        if k > len(Action):
            neighbors = np.concatenate([neighbors, np.full((n, k - len(Action)), -1)], axis=1)
        half = -0.5 * self.resolution
        occupancy = OccupancyGrid(self.occupied, self.resolution, (half, half))
        super().__init__(
            positions,
            neighbors,
            walk_degree=len(Action),
            occupancy=occupancy,
            spacing=self.resolution,
        )
