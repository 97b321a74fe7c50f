"""Many episodes' graphs as one: the segmented node axis of the batched world.

The batched world (:mod:`sb3_satgraph.world.batch`) lays the nodes of its B episodes end
to end on one axis, episode b's N_b nodes at ``starts[b] .. starts[b] + N_b - 1``, and
stacks its per-episode operators block-diagonally. A map, a belief row or a gain vector is
then one array over all episodes, and every sparse product of MODEL.md runs once for the
whole batch with, node by node, the sums of the single episode's (the blocks keep their
rows' order). Only sums *over* nodes need to know where an episode ends: the maths in
:mod:`sb3_satgraph.world.model` takes an optional :class:`Segments` for them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp


class Segments:
    """Where each episode's nodes lie on the concatenated node axis.

    Parameters
    ----------
    sizes : sequence of int
        N_b, the number of nodes of each episode (each at least 1).

    Attributes
    ----------
    sizes : numpy.ndarray
        ``(B,)`` int64 node counts.
    starts : numpy.ndarray
        ``(B,)`` int64 first node of each episode.
    owner : numpy.ndarray
        ``(N_total,)`` int64 episode of each node.
    total : int
        N_total, the length of the node axis.
    """

    def __init__(self, sizes: Sequence[int]) -> None:
        self.sizes = np.asarray(sizes, dtype=np.int64)
        if self.sizes.ndim != 1 or len(self.sizes) == 0 or (self.sizes < 1).any():
            raise ValueError(f"sizes must be one or more node counts >= 1, got {sizes!r}")
        self.starts = np.concatenate([[0], np.cumsum(self.sizes)[:-1]]).astype(np.int64)
        self.total = int(self.sizes.sum())
        self.owner = np.repeat(np.arange(len(self.sizes)), self.sizes)

    def __len__(self) -> int:
        return len(self.sizes)

    def sums(self, values: np.ndarray) -> np.ndarray:
        """``(..., B)`` sums of ``(..., N_total)`` values over each episode's nodes."""
        return np.add.reduceat(values, self.starts, axis=-1)

    def maxima(self, values: np.ndarray) -> np.ndarray:
        """``(..., B)`` maxima of ``(..., N_total)`` values over each episode's nodes."""
        return np.maximum.reduceat(values, self.starts, axis=-1)

    def spread(self, per_episode: np.ndarray) -> np.ndarray:
        """``(..., N_total)``: each node takes its episode's entry of ``(..., B)``."""
        return np.repeat(per_episode, self.sizes, axis=-1)

    def gather(
        self, values: np.ndarray, rows: np.ndarray, episodes: np.ndarray
    ) -> tuple[np.ndarray, Segments]:
        """Row ``rows[i]``'s nodes of episode ``episodes[i]`` of ``(M, N_total)`` values,
        end to end, and where each pair lies in the result."""
        sizes = self.sizes[episodes]
        ends = np.cumsum(sizes)
        first = np.asarray(rows) * self.total + self.starts[episodes]
        index = np.arange(ends[-1]) + np.repeat(first - (ends - sizes), sizes)
        return values.ravel()[index], Segments(sizes)

    def split(self, values: np.ndarray) -> list[np.ndarray]:
        """The episodes' views of ``(..., N_total)`` values along the last axis."""
        ends = self.starts + self.sizes
        return [values[..., a:b] for a, b in zip(self.starts, ends, strict=True)]


def block_diagonal(matrices: Sequence[sp.csr_matrix]) -> sp.csr_matrix:
    """The CSR block diagonal of square CSR matrices, each row's entries in their order.

    ``scipy.sparse.block_diag`` goes through COO and may reorder a row's entries; here
    every row keeps the order of its block, so that a product sums in the same order as
    the block's own (the batched world's episodes match single episodes bit for bit).
    """
    indptr, indices, data = [np.zeros(1, dtype=np.int64)], [], []
    nodes = entries = 0
    for matrix in matrices:
        indptr.append(matrix.indptr[1:].astype(np.int64) + entries)
        indices.append(matrix.indices.astype(np.int64) + nodes)
        data.append(matrix.data)
        nodes += matrix.shape[0]
        entries += matrix.nnz
    return sp.csr_matrix(
        (np.concatenate(data), np.concatenate(indices), np.concatenate(indptr)),
        shape=(nodes, nodes),
    )
