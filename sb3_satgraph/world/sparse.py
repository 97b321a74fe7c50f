"""CSR matrices from index pairs: the arrays scipy builds, without its COO round trip.

A world reset builds a handful of ``(N, N)`` CSR matrices (the adjacency and its mean,
the target transition and its transpose, the field of view). ``scipy.sparse.csr_matrix((
values, (rows, cols)))`` goes through a COO matrix, its checks, a conversion and a sort
of every row, which made these constructions close to half of a reset; a batched world
resets one slot per finished episode, so that cost is part of its steps. Each row's entry
order fixes the summation order of every product with the matrix, so the arrays here are
exactly scipy's: rows in order, each row's columns ascending, int32 indices where they
fit (``tests/test_maps_graph.py`` compares them).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

_INT32_MAX = np.iinfo(np.int32).max


def csr_from_pairs(
    rows: np.ndarray, cols: np.ndarray, values: np.ndarray, size: int
) -> sp.csr_matrix:
    """The ``(size, size)`` CSR matrix with ``values[i]`` at ``(rows[i], cols[i])``.

    The same ``indptr``, ``indices`` and ``data`` (values and dtypes) as
    ``scipy.sparse.csr_matrix((values, (rows, cols)), shape=(size, size))`` followed by
    ``sort_indices()``. Pairs that occur more than once (scipy sums their values) are left
    to scipy.
    """
    values = np.asarray(values)
    keys = np.asarray(rows, dtype=np.int64) * size + np.asarray(cols, dtype=np.int64)
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    if len(keys) > 1 and not (keys[1:] != keys[:-1]).all():
        matrix = sp.csr_matrix((values, (rows, cols)), shape=(size, size))
        matrix.sort_indices()
        return matrix
    index = np.int32 if max(len(keys), size) <= _INT32_MAX else np.int64
    indptr = np.searchsorted(keys, np.arange(size + 1, dtype=np.int64) * size).astype(index)
    indices = (keys % size).astype(index) if size else keys.astype(index)
    return sp.csr_matrix((values[order], indices, indptr), shape=(size, size))


def csr_with_values(matrix: sp.csr_matrix, values: np.ndarray) -> sp.csr_matrix:
    """A CSR matrix of ``matrix``'s entries, in its order, holding ``values`` instead (its
    index arrays copied)."""
    return sp.csr_matrix(
        (np.asarray(values), matrix.indices.copy(), matrix.indptr.copy()), shape=matrix.shape
    )
