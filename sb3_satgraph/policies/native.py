"""The optional native kernels (``_native.c``), through ctypes.

Training: :class:`NativeGCNTail` computes layer 2's GCN and layer 3's readouts (what
:class:`~sb3_satgraph.policies.pooling.PlaceReadouts` computes of layer 2's output) from
layer 1's pre-activation. In PyTorch that is ~35 operators, most of them passes over
place-sized tensors that no longer sit in cache. The kernels make one pass per sample for
the readouts' forward and two for their backward, while a sample's places are in cache; they
apply the ReLU masks and sum layer 2's bias gradient inside passes they make anyway; and
they run the tall, narrow matrix products (``(N, 64) @ (64, 64)``) with a register-blocked
kernel. Only the weight gradients stay in PyTorch's BLAS. Acting uses the readouts' forward
(:func:`readouts_forward`), and PPO's minibatches are assembled from the decoded rollout in
one call (:func:`assemble`). What this gained, and what was tried: ``docs/design.md``,
"Native kernels", and ``docs/benchmarks.md``.

The kernels are used when all of these hold, and the PyTorch path runs otherwise:

* the extension was built (``setup.py``: x86-64 with a C compiler and OpenMP) and the CPU
  has AVX2 and FMA;
* ``SATGRAPH_NATIVE`` is not ``0`` (read at import; :func:`disabled` switches it off for a
  block, e.g. to compare the two paths);
* the tensors are float32 on the CPU and the widths are multiples of 16 (hidden_dim 64
  qualifies), the adjacency's indices int64, and the attention has one head.

The kernels' results do not depend on the thread count (each sum runs in a fixed order).
They differ from the PyTorch path by float32 rounding only: ``tests/test_native.py``
compares both, forward and backward.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import warnings
from collections.abc import Iterator

import torch as th

__all__ = ["NativeGCNTail", "assemble", "available", "disabled", "readouts_forward", "usable"]

_POINTER, _INT64, _FLOAT, _INT = ctypes.c_void_p, ctypes.c_int64, ctypes.c_float, ctypes.c_int
#: ``satgraph_native_version()`` of the C file these bindings were written for.
_VERSION = 4


def _load() -> ctypes.CDLL | None:
    try:
        from sb3_satgraph.policies import _native
    except ImportError:  # not built: no compiler, another CPU architecture, ...
        return None
    # torch is imported (above), so the library's libgomp.so.1 resolves to torch's own.
    return _checked(ctypes.CDLL(_native.__file__), _native.__file__)


def _checked(library, path: str):
    """``library`` with its functions' argument types set, or None (with a warning) for a
    stale build, or None for a CPU without AVX2 and FMA."""
    version = getattr(library, "satgraph_native_version", lambda: 1)()
    if version != _VERSION:
        warnings.warn(
            f"{path} is a stale build of _native.c (version {version}, expected "
            f"{_VERSION}); the PyTorch path runs. Rebuild it: pip install -e . (or make "
            "install)",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    if not library.satgraph_native_cpu_ok():
        return None
    scalars = [_INT64, _INT64, _INT64, _FLOAT, _INT]  # B, D, C, the slope, threads
    library.satgraph_readouts_forward.argtypes = (
        [_POINTER] * 9 + [_INT64] + [_POINTER] * 5 + scalars
    )
    library.satgraph_readouts_backward_scores.argtypes = [_POINTER] * 10 + scalars
    library.satgraph_readouts_backward_places.argtypes = (
        [_POINTER] * 9 + [_INT64] + [_POINTER] * 5 + [_INT64, _INT64, _INT]
    )
    library.satgraph_spread.argtypes = [_POINTER] * 6 + [_INT64, _INT64, _INT, _INT]
    library.satgraph_matmul.argtypes = [_POINTER] * 4 + [_INT64, _INT64, _INT64, _INT, _INT]
    library.satgraph_assemble.argtypes = (
        [_POINTER, _INT64] + [_POINTER] * 10 + [_INT64] + [_POINTER] * 7 + [_INT]
    )
    return library


_LIBRARY = _load()
_enabled = os.environ.get("SATGRAPH_NATIVE", "1") != "0"


def available() -> bool:
    """Whether the kernels were built, load, suit this CPU and are switched on."""
    return _LIBRARY is not None and _enabled


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Run the PyTorch path inside the block (for comparisons and tests)."""
    global _enabled
    saved, _enabled = _enabled, False
    try:
        yield
    finally:
        _enabled = saved


def usable(h: th.Tensor, weight: th.Tensor, adjacency: th.Tensor) -> bool:
    """Whether :class:`NativePlaceReadouts` takes these arguments (see the module text)."""
    return (
        available()
        and h.dtype == th.float32
        and weight.dtype == th.float32
        and adjacency.values().dtype == th.float32
        and adjacency.crow_indices().dtype == th.int64
        and h.device.type == "cpu"
        and h.dim() == 2
        and h.shape[1] % 16 == 0
        and weight.shape[0] % 16 == 0
        and weight.shape[1] % 16 == 0
    )


def _address(tensor: th.Tensor) -> int:
    return tensor.data_ptr()


def _matmul(
    x: th.Tensor, weight_t: th.Tensor, bias: th.Tensor | None = None, relu: bool = False
) -> th.Tensor:
    """``x @ weight_t`` (``+ bias``, then ``relu``) by the C kernel, for ``(N, K) @ (K, M)``
    with ``M`` a multiple of 16: ~1.4x MKL's rate for these shapes here."""
    x, weight_t = x.contiguous(), weight_t.contiguous()
    out = x.new_empty(len(x), weight_t.shape[1])
    _LIBRARY.satgraph_matmul(
        _address(x),
        _address(weight_t),
        None if bias is None else _address(bias.contiguous()),
        _address(out),
        len(x),
        x.shape[1],
        weight_t.shape[1],
        int(relu),
        th.get_num_threads(),
    )
    return out


def assemble(rollout, indices: th.Tensor, counts: th.Tensor, tables: list[th.Tensor]):
    """The index work of :meth:`~sb3_satgraph.policies.decode.DecodedRollout.batch` in
    one call: ``place_batch``, the CSR ``crow, cols, values`` in the minibatch's numbering,
    the neighbours' places (0 where none) and, for each of ``tables`` (per-place rows of
    the rollout), the minibatch's rows. ``counts`` are the samples' place counts."""
    indices = indices.contiguous()
    tables = [table.contiguous() for table in tables]  # rows copied as raw bytes
    num_places = int(counts.sum())
    num_entries = int(rollout.sample_entries.index_select(0, indices).sum())
    batch_size = len(indices)
    place_batch = th.empty(num_places, dtype=th.long)
    crow = th.empty(num_places + 1, dtype=th.long)
    cols = th.empty(num_entries, dtype=th.long)
    values = th.empty(num_entries, dtype=rollout.values.dtype)
    neighbors = th.empty(batch_size, 4, dtype=th.long)
    offsets = th.empty(2, batch_size, dtype=th.long)
    rows = [table.new_empty(num_places, *table.shape[1:]) for table in tables]
    triples = th.tensor(
        [
            [_address(table), _address(out), math.prod(table.shape[1:]) * table.element_size()]
            for table, out in zip(tables, rows, strict=True)
        ],
        dtype=th.long,
    ).reshape(-1)
    _LIBRARY.satgraph_assemble(
        _address(indices),
        batch_size,
        *map(_address, (rollout.counts, rollout.place_ptr, rollout.graph_of)),
        *map(_address, (rollout.graph_place_ptr, rollout.crow, rollout.cols, rollout.values)),
        *map(_address, (rollout.neighbors, rollout.has_neighbor, triples)),
        len(tables),
        *map(_address, (offsets[0], offsets[1], place_batch, crow, cols, values, neighbors)),
        th.get_num_threads(),
    )
    return place_batch, crow, cols, values, neighbors, rows


def readouts_forward(h, query_rows, weight, att, segments, slope, adjacency, rows):
    """The forward of :class:`NativePlaceReadouts` without autograd (acting uses it too).

    Returns ``pooled``, ``row_values``, ``mean`` and, for the backward, ``activated``,
    ``alpha`` and the mean's weights.
    """
    h, query_rows, att, rows = (t.contiguous() for t in (h, query_rows, att, rows))
    num_graphs, width = segments.num_graphs, h.shape[1]
    activated = _matmul(h, weight.t())  # the keys' transform; the kernel adds the query
    alpha, mean_weights = h.new_empty(len(h)), h.new_empty(len(h))
    pooled, mean = h.new_empty(num_graphs, width), h.new_empty(num_graphs, width)
    row_values = h.new_empty(len(rows), width)
    crow, col, values = adjacency.crow_indices(), adjacency.col_indices(), adjacency.values()
    _LIBRARY.satgraph_readouts_forward(
        *map(_address, (activated, query_rows, h, att, segments.ptr, crow, col, values, rows)),
        len(rows),
        *map(_address, (alpha, mean_weights, pooled, mean, row_values)),
        num_graphs,
        activated.shape[1],
        width,
        float(slope),
        th.get_num_threads(),
    )
    return pooled, row_values, mean, activated, alpha, mean_weights


def _spread(adjacency: th.Tensor, dense: th.Tensor, z: th.Tensor | None) -> th.Tensor:
    """``A relu(dense)`` (``z`` None) or ``[z > 0] * (A dense)`` (relu's backward), in C."""
    out = th.empty_like(dense)
    crow, col, values = adjacency.crow_indices(), adjacency.col_indices(), adjacency.values()
    _LIBRARY.satgraph_spread(
        *map(_address, (crow, col, values, dense, dense if z is None else z, out)),
        len(dense),
        dense.shape[1],
        int(z is None),
        th.get_num_threads(),
    )
    return out


class NativeGCNTail(th.autograd.Function):
    """Layer 2's GCN and layer 3's readouts from layer 1's pre-activation ``z1``, by the
    native kernels, forward and backward.

    ``h2 = relu((A relu(z1)) W2^T + b2)``, then what
    :class:`~sb3_satgraph.policies.pooling.PlaceReadouts` returns for ``h2``: the attention
    pooled ``(B, C)``, ``(A h2)`` at ``rows`` and ``mean_i (A h2)_i``. Taking both layers in
    one function lets the kernels apply each relu's mask inside a pass they make anyway
    (no ``relu(z1)`` is stored, and no separate relu backward runs) and sum layer 2's bias
    gradient on the way. The matrix products stay in PyTorch's BLAS.

    Forward arguments: ``z1`` ``(N, C1)``, ``weight2`` ``(C2, C1)``, ``bias2`` ``(C2,)``,
    then those of ``PlaceReadouts`` after ``h``: ``query_rows``, ``weight3``, ``att``,
    segments, slope, the CSR ``A`` and ``rows``.
    """

    @staticmethod
    def forward(
        ctx, z1, weight2, bias2, query_rows, weight3, att, segments, slope, adjacency, rows
    ):
        z1 = z1.contiguous()
        spread = _spread(adjacency, z1, None)
        h2 = _matmul(spread, weight2.t(), bias2, relu=True)
        pooled, row_values, mean, activated, alpha, mean_weights = readouts_forward(
            h2, query_rows, weight3, att, segments, slope, adjacency, rows
        )
        ctx.segments, ctx.slope, ctx.adjacency = segments, slope, adjacency
        ctx.save_for_backward(
            z1, spread, weight2, h2, weight3, att, activated, alpha, mean_weights, rows.contiguous()
        )
        return pooled, row_values, mean

    @staticmethod
    def backward(ctx, grad_pooled, grad_rows, grad_mean):
        z1, spread, weight2, h2, weight3, att, activated, alpha, mean_weights, rows = (
            ctx.saved_tensors
        )
        segments, adjacency = ctx.segments, ctx.adjacency
        num_graphs, depth, width = segments.num_graphs, activated.shape[1], h2.shape[1]
        grad_pooled, grad_rows, grad_mean = (
            g.contiguous() for g in (grad_pooled, grad_rows, grad_mean)
        )
        grad_activated = th.empty_like(activated)
        grad_query, grad_att = h2.new_empty(num_graphs, depth), h2.new_empty(num_graphs, depth)
        scratch = h2.new_empty(len(h2))
        _LIBRARY.satgraph_readouts_backward_scores(
            *map(_address, (h2, activated, alpha, att, segments.ptr, grad_pooled)),
            *map(_address, (grad_activated, grad_query, grad_att, scratch)),
            num_graphs,
            depth,
            width,
            float(ctx.slope),
            th.get_num_threads(),
        )
        grad_z2 = _matmul(grad_activated, weight3)  # the keys' transform's part, then the rest
        bias_parts = h2.new_empty(num_graphs, width)
        owners = th.empty(len(rows), dtype=th.long)
        crow, col, values = adjacency.crow_indices(), adjacency.col_indices(), adjacency.values()
        _LIBRARY.satgraph_readouts_backward_places(
            *map(_address, (grad_z2, h2, alpha, mean_weights, segments.ptr)),
            *map(_address, (crow, col, values, rows)),
            len(rows),
            *map(_address, (grad_pooled, grad_rows, grad_mean, bias_parts, owners)),
            num_graphs,
            width,
            th.get_num_threads(),
        )
        grad_z1 = None
        if ctx.needs_input_grad[0]:
            grad_z1 = _spread(adjacency, _matmul(grad_z2, weight2), z1)
        return (
            grad_z1,
            grad_z2.t() @ spread,
            bias_parts.sum(0),
            grad_query,
            grad_activated.t() @ h2,
            grad_att.sum(0),
            None,
            None,
            None,
            None,
        )
