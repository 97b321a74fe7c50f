"""The lattice graph of a map and its fixed operators (MODEL.md 1, 3 and 4)."""

from __future__ import annotations

from enum import IntEnum

import numpy as np
import scipy.sparse as sp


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


class LatticeGraph:
    """Free nodes of an occupancy grid, joined to their free 4-neighbours.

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
        ``(N, 4)`` node index of the neighbour in each direction (column = :class:`Action`),
        -1 if none.
    edge_index : numpy.ndarray
        ``(2, E)`` directed edges (both directions of every lattice edge), sorted by source.
    mean_adjacency : scipy.sparse.csr_matrix
        ``D^-1 A``: ``mean_adjacency @ h`` is the mean of ``h`` over each node's neighbours.
    transition : scipy.sparse.csr_matrix
        The targets' random-walk matrix: ``T[k, b] = 1/5`` per neighbour b,
        ``T[k, k] = 1 - deg(k)/5``.
    """

    def __init__(
        self, occupied: np.ndarray, resolution: float, blocked: np.ndarray | None = None
    ) -> None:
        self.occupied = np.asarray(occupied, dtype=bool)
        self.grid_size = int(self.occupied.shape[0])
        self.resolution = float(resolution)
        free = ~self.occupied
        self.cells = np.argwhere(free).astype(np.int64)
        self.num_nodes = len(self.cells)
        self.node_of_cell = np.full(self.occupied.shape, -1, dtype=np.int64)
        self.node_of_cell[free] = np.arange(self.num_nodes)
        self.positions = self.cells[:, ::-1].astype(np.float64) * self.resolution

        g = self.grid_size
        targets = self.cells[:, None, :] + DIRECTIONS[None, :, :]
        inside = ((targets >= 0) & (targets < g)).all(axis=2)
        clipped = np.clip(targets, 0, g - 1)
        if blocked is not None:
            inside &= ~blocked[self.cells[:, 0], self.cells[:, 1]]
        self.neighbors = np.where(
            inside, self.node_of_cell[clipped[..., 0], clipped[..., 1]], -1
        ).astype(np.int64)
        self.degree = (self.neighbors >= 0).sum(axis=1)

        src, direction = np.nonzero(self.neighbors >= 0)
        dst = self.neighbors[src, direction]
        self.edge_index = np.stack([src, dst]).astype(np.int64)
        self.num_edges = self.edge_index.shape[1]

        n = self.num_nodes
        ones = np.ones(self.num_edges)
        self.adjacency = sp.csr_matrix((ones, (src, dst)), shape=(n, n))
        inv_degree = np.divide(1.0, self.degree, out=np.zeros(n), where=self.degree > 0)
        self.mean_adjacency = sp.csr_matrix((inv_degree[src], (src, dst)), shape=(n, n))
        stay = 1.0 - self.degree / 5.0
        rows = np.concatenate([src, np.arange(n)])
        cols = np.concatenate([dst, np.arange(n)])
        vals = np.concatenate([np.full(self.num_edges, 0.2), stay])
        self.transition = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
        # B @ T for a stack of row beliefs is computed as T^T @ B^T; keep T^T in CSR.
        self.transition_t = self.transition.T.tocsr()
        self._hops: np.ndarray | None = None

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
            from scipy.sparse.csgraph import shortest_path

            hops = shortest_path(self.adjacency, method="D", unweighted=True)
            self._hops = np.where(np.isfinite(hops), hops, -1).astype(np.int64)
        return self._hops

    def move(self, nodes: np.ndarray | int, directions: np.ndarray | int) -> np.ndarray:
        """Nodes reached by moving each node in its direction, staying where none exists."""
        nxt = self.neighbors[nodes, directions]
        return np.where(nxt >= 0, nxt, nodes)
