"""The optional C kernels (``_kernels.c``): the observation channels' arithmetic, the
batched world's sensing update, and hop counts.

With the three channels the shipped models read, the expected entropy after one sensing
from every node (``view_gain``, and greedy's gains) and the ``reach_gain`` channel's
``(N, N)`` max-product were most of an env step: numpy makes a temporary and a call for
each operation of the closed form, and multiplies every belief by every view, most of
them zero. The batched world's belief update (:func:`miss_update`) and ``target_xi``
were then whole-array passes over every target slot of every episode. The kernels
compute the same numbers, bit for bit (same operations in the same order, numpy's
pairwise summation where numpy sums, libm's logarithm as ``scipy.special.entr`` uses, no
FMA contraction), in one pass that skips what holds no belief. :func:`hop_counts` is a
breadth-first search per node, the integers of scipy's ``shortest_path``.

:mod:`~sb3_satgraph.world.model`, :mod:`~sb3_satgraph.world.graph` and
:mod:`~sb3_satgraph.envs.observation` call them where :func:`available`, and their numpy
or scipy code otherwise; ``tests/test_kernels.py`` checks that both give equal arrays.
The library is built by ``setup.py`` where a C compiler is found (any CPU: the file
needs no instruction set beyond the baseline), and switched off by
``SATGRAPH_NATIVE=0`` (read at import; the same switch as the policy's kernels) or, for a
block, by :func:`disabled`.

The module takes numpy arrays through the buffer protocol and checks their dtypes, shapes
and indices itself (a ``TypeError`` or ``ValueError`` naming the argument); a build older
than this file (its ``VERSION``) is refused with a ``RuntimeWarning``.
"""

from __future__ import annotations

import warnings

import numpy as np

from sb3_satgraph import native_switch
from sb3_satgraph.native_switch import disabled

__all__ = [
    "available",
    "disabled",
    "entropy_terms",
    "expected_entropy",
    "hop_counts",
    "miss_update",
    "reach_max",
    "target_xi",
]

#: ``_kernels.VERSION`` of the C file this module was written for.
_VERSION = 8


def _load() -> tuple[object | None, str]:
    """The extension module and "", or None and why not."""
    try:
        from sb3_satgraph.world import _kernels
    except ImportError:  # not built: no C compiler where the package was installed
        return None, "the extension sb3_satgraph.world._kernels is not built"
    version = getattr(_kernels, "VERSION", 1)
    if version != _VERSION:
        reason = f"{_kernels.__file__} is a stale build (version {version}, expected {_VERSION})"
        warnings.warn(
            f"{reason}; the numpy path runs. Rebuild it: pip install -e . (or make install)",
            RuntimeWarning,
            stacklevel=2,
        )
        return None, reason
    return _kernels, ""


_MODULE, LOAD_PROBLEM = _load()


def available() -> bool:
    """Whether the kernels were built, load and are switched on
    (:mod:`sb3_satgraph.native_switch`; :func:`disabled` runs the numpy path for a
    block)."""
    return _MODULE is not None and native_switch.enabled()


def entropy_terms(beliefs: np.ndarray, ln2: float) -> np.ndarray:
    """``scipy.special.entr(beliefs) / ln2`` of float64 ``beliefs``, the same numbers."""
    beliefs = np.ascontiguousarray(beliefs)
    out = np.empty_like(beliefs)
    _MODULE.entropy_terms(beliefs, float(ln2), out)
    return out


def expected_entropy(
    view,
    beliefs: np.ndarray,
    terms: np.ndarray,
    entropies: np.ndarray,
    starts: np.ndarray,
    p_detect: float,
    log2_miss: float,
    ln2: float,
    gains_from: np.ndarray | None = None,
    only: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """``(V, M)`` :func:`~sb3_satgraph.world.model.expected_entropy_after_sensing` from
    its prologue: ``view`` the float64 CSR fields of view, ``beliefs`` and ``terms``
    (``-b log2 b``) ``(M, N)``, ``entropies`` ``(B, M)`` and ``starts`` ``(B,)`` int64
    (one episode: ``[0]``; several: episode b's nodes, which are also its viewpoints,
    from ``starts[b]``), ``log2_miss`` ``log2(1 - p)``. With ``gains_from`` ``(B, M)``,
    ``gains_from[episode, m]`` minus that instead
    (:func:`~sb3_satgraph.world.model.information_gains`). With ``only`` ``(B, M)`` bool,
    just those (episode, belief) columns are computed into ``out`` ``(V, M)``, the rest of
    ``out`` left as it is."""
    if out is None:
        out = np.empty((view.shape[0], beliefs.shape[0]))
    arguments = [
        view.indptr.astype(np.int64, copy=False),
        view.indices,
        view.data,
        np.ascontiguousarray(beliefs, dtype=np.float64),
        np.ascontiguousarray(terms, dtype=np.float64),
        np.ascontiguousarray(entropies, dtype=np.float64),
        starts,
        float(p_detect),
        float(log2_miss),
        float(ln2),
        out,
    ]
    arguments.append(
        None if gains_from is None else np.ascontiguousarray(gains_from, dtype=np.float64)
    )
    if only is not None:
        arguments.append(np.ascontiguousarray(only, dtype=bool))
    _MODULE.expected_entropy(*arguments)
    return out


#: ``1 / (1 + h)`` for every hop count h a uint16 holds: the ``reach_gain`` channel's
#: discount, the same float64 values as ``1.0 / (1.0 + hops)``.
HOP_DISCOUNTS = 1.0 / (1.0 + np.arange(2**16, dtype=np.float64))


def reach_max(
    levels: list[np.ndarray], orders: list[np.ndarray], gains: np.ndarray, starts: np.ndarray
) -> np.ndarray:
    """``max_g gains[g] / (1 + hops[k, g])`` (the discount looked up in
    :data:`HOP_DISCOUNTS`) for every node k of B graphs end to end.

    ``orders[b]`` is graph b's C-contiguous uint16 ``(n, n)`` nodes of each row by hop
    count, nearest first (``argsort(hops, axis=1)`` as uint16: the kernel's scan stops
    early by it, so any other order gives wrong maxima), and ``levels[b]`` their hop
    counts, ``take_along_axis(hops, order, 1)`` as uint16; its n nodes start at
    ``starts[b]`` (int64) on the node axis of ``gains``."""
    out = np.empty(len(gains))
    _MODULE.reach_max(
        levels, orders, HOP_DISCOUNTS, np.ascontiguousarray(gains, dtype=np.float64), starts, out
    )
    return out


def miss_update(
    beliefs: np.ndarray,
    known: np.ndarray,
    detected: np.ndarray,
    view_nodes: np.ndarray,
    view_counts: np.ndarray,
    segments,
    p_detect: float,
    ln2: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The misses of :func:`~sb3_satgraph.world.model.update_segmented_beliefs` on the
    C-contiguous float64 ``(M, N_total)`` ``beliefs``, in place: each known, undetected
    ``(M, B)`` pair with mass in its view is multiplied by ``1 - p_detect`` there and
    renormalised (unless nothing is left). Returns ``(M, B)`` ``missed``, the missed
    pairs' ``total`` (the mass before renormalising) and their view's entropy terms before
    and after the miss (``terms_after`` None where ``p_detect`` is 1), summed as
    ``numpy.add.reduceat`` sums them; the other pairs' entries are 0."""
    shape = known.shape
    missed = np.zeros(shape, dtype=bool)
    total, terms = np.zeros(shape), np.zeros(shape)
    with_after = p_detect < 1.0
    terms_after = np.zeros(shape)
    _MODULE.miss_update(
        beliefs,
        np.ascontiguousarray(known, dtype=bool),
        np.ascontiguousarray(detected, dtype=bool),
        np.ascontiguousarray(view_nodes, dtype=np.int64),
        np.ascontiguousarray(view_counts, dtype=np.int64),
        segments.starts,
        segments.sizes,
        1.0 - p_detect,
        float(ln2),
        with_after,
        missed,
        total,
        terms,
        terms_after,
    )
    return missed, total, terms, terms_after if with_after else None


def target_xi(beliefs: np.ndarray, entropies: np.ndarray, segments) -> np.ndarray:
    """:func:`~sb3_satgraph.world.model.target_xi` of B episodes end to end: float64
    ``(M, N_total)`` ``beliefs``, ``(M, B)`` ``entropies``, the same numbers as its
    ``einsum``."""
    out = np.empty(beliefs.shape[-1])
    _MODULE.target_xi(
        np.ascontiguousarray(beliefs, dtype=np.float64),
        np.ascontiguousarray(entropies, dtype=np.float64),
        segments.starts,
        segments.sizes,
        out,
    )
    return out


def hop_counts(neighbors: np.ndarray) -> np.ndarray:
    """``(n, n)`` int64 fewest edges from each node to each along the ``(n, k)`` int64
    neighbour table (-1 an empty slot), -1 where unreachable: a breadth-first search from
    every node, the integers of ``scipy.sparse.csgraph.shortest_path(unweighted=True)``."""
    neighbors = np.ascontiguousarray(neighbors, dtype=np.int64)
    out = np.empty((len(neighbors), len(neighbors)), dtype=np.int64)
    _MODULE.hop_counts(neighbors, out)
    return out
