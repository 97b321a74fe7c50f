"""The optional native kernels (``_native.c``) as ``torch.library`` ops.

The place-sized tensors of a minibatch (thousands of rows) do not stay in cache from one
PyTorch operator to the next, and layer 2's GCN with layer 3's readouts is about 35
operators in PyTorch. The C kernels make one pass per sample while its places are in cache,
apply the ReLU masks and sum a bias's gradient inside passes they make anyway, and run the
tall, narrow matrix products with a register-blocked kernel. They compute the same function
as the PyTorch path (:mod:`~sb3_satgraph.policies.pooling`), up to float32 rounding.

The ops (each also callable as ``torch.ops.satgraph.<name>``):

* ``satgraph::gcn_tail``: layer 2's GCN and layer 3's readouts from layer 1's
  pre-activation, with its backward (``satgraph::gcn_tail_backward``) registered as its
  autograd; training uses it through :func:`gcn_tail`.
* ``satgraph::readouts``: layer 3's readouts of given place embeddings, forward only;
  acting uses it through :func:`readouts`.
* ``satgraph::assemble``: a PPO minibatch's graph from a decoded rollout (index work, no
  autograd), through :func:`assemble`.

Each op has a fake (meta) implementation, so it works under ``torch.compile`` and
``torch.export``; its real implementation checks its arguments, then calls the C kernels
through ctypes. ctypes cannot see a C function's parameters, so each function's
parameters are declared here by name and type (``_DECLARATIONS``), the C file states each
function's types as a string (``satgraph_native_signature``), and the library is refused,
with a ``RuntimeWarning``, where any of them differ: a mismatch makes the PyTorch path run
instead of corrupting memory. Calls name every argument (``_Kernel``), and a tensor's dtype
and layout are checked against its declaration.

Whether the kernels take a layer's arguments is an explicit question:
:func:`unusable_reason` answers None or a one-line reason (the extension is not built, a
width is not a multiple of 8, more than one attention head, ...). They need the extension
(``setup.py``: x86-64 with a C compiler and OpenMP), a CPU with AVX2 and FMA, and
``SATGRAPH_NATIVE`` not ``0`` (read at import; :func:`disabled` switches them off for a
block).

The kernels' results do not depend on the thread count (each sum runs in a fixed order).
``tests/test_native.py`` compares them with the PyTorch path, forward and backward, and
runs ``torch.library.opcheck`` on each op.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import warnings
from typing import NamedTuple

import torch as th

from sb3_satgraph import native_switch
from sb3_satgraph.native_switch import disabled

__all__ = [
    "Minibatch",
    "RolloutArrays",
    "assemble",
    "available",
    "disabled",
    "gcn_tail",
    "readouts",
    "unusable_reason",
    "usable",
]

#: ``satgraph_native_version()`` of the C file these declarations were written for.
_VERSION = 6
#: The kernels' widths (every embedding width and attention width) are multiples of this:
#: their loops step over 8 float32 lanes (one AVX2 register) without a remainder loop.
WIDTH_MULTIPLE = 8


@dataclasses.dataclass(frozen=True)
class _Type:
    """One C parameter type: its code in the C file's signature strings, its ctypes type,
    and for a pointer the tensor dtypes it takes."""

    code: str
    ctype: type | None
    dtypes: tuple[th.dtype, ...] = ()


_FLOATS = _Type("F", ctypes.c_void_p, (th.float32,))  # float *
_INT64S = _Type("L", ctypes.c_void_p, (th.int64,))  # int64_t *
_BYTES = _Type("B", ctypes.c_void_p, (th.bool, th.uint8))  # uint8_t *
_INT64 = _Type("I", ctypes.c_int64)
_INT = _Type("i", ctypes.c_int)
_FLOAT = _Type("f", ctypes.c_float)
_VOID = _Type("v", None)

#: Every exported kernel: its return type and its parameters in order, by name.
_DECLARATIONS: dict[str, tuple[_Type, dict[str, _Type]]] = {
    "satgraph_readouts_forward": (
        _VOID,
        dict(
            act=_FLOATS,
            query=_FLOATS,
            h=_FLOATS,
            att=_FLOATS,
            ptr=_INT64S,
            crow=_INT64S,
            col=_INT64S,
            values=_FLOATS,
            rows=_INT64S,
            num_rows=_INT64,
            alpha=_FLOATS,
            mean_weights=_FLOATS,
            pooled=_FLOATS,
            mean=_FLOATS,
            row_values=_FLOATS,
            num_graphs=_INT64,
            depth=_INT64,
            width=_INT64,
            negative_slope=_FLOAT,
            threads=_INT,
        ),
    ),
    "satgraph_readouts_backward_scores": (
        _VOID,
        dict(
            h=_FLOATS,
            act=_FLOATS,
            alpha=_FLOATS,
            att=_FLOATS,
            ptr=_INT64S,
            grad_pooled=_FLOATS,
            grad_act=_FLOATS,
            grad_query=_FLOATS,
            grad_att_parts=_FLOATS,
            scratch=_FLOATS,
            num_graphs=_INT64,
            depth=_INT64,
            width=_INT64,
            negative_slope=_FLOAT,
            threads=_INT,
        ),
    ),
    "satgraph_readouts_backward_places": (
        _VOID,
        dict(
            grad_h=_FLOATS,
            h=_FLOATS,
            alpha=_FLOATS,
            mean_weights=_FLOATS,
            ptr=_INT64S,
            crow=_INT64S,
            col=_INT64S,
            values=_FLOATS,
            rows=_INT64S,
            num_rows=_INT64,
            grad_pooled=_FLOATS,
            grad_rows=_FLOATS,
            grad_mean=_FLOATS,
            bias_parts=_FLOATS,
            row_owner=_INT64S,
            num_graphs=_INT64,
            width=_INT64,
            threads=_INT,
        ),
    ),
    "satgraph_spread": (
        _VOID,
        dict(
            crow=_INT64S,
            col=_INT64S,
            values=_FLOATS,
            dense=_FLOATS,
            z=_FLOATS,
            out=_FLOATS,
            num_rows=_INT64,
            width=_INT64,
            relu_input=_INT,
            threads=_INT,
        ),
    ),
    "satgraph_matmul": (
        _VOID,
        dict(
            x=_FLOATS,
            weight_t=_FLOATS,
            bias=_FLOATS,
            out=_FLOATS,
            num_rows=_INT64,
            inner=_INT64,
            width=_INT64,
            relu=_INT,
            threads=_INT,
        ),
    ),
    "satgraph_assemble": (
        _INT,
        dict(
            indices=_INT64S,
            batch_size=_INT64,
            counts=_INT64S,
            place_ptr=_INT64S,
            graph_of=_INT64S,
            graph_place_ptr=_INT64S,
            crow=_INT64S,
            cols=_INT64S,
            values=_FLOATS,
            neighbors=_INT64S,
            has_neighbor=_BYTES,
            num_slots=_INT64,
            tables=_INT64S,
            num_tables=_INT64,
            place_offsets=_INT64S,
            entry_offsets=_INT64S,
            out_batch=_INT64S,
            out_crow=_INT64S,
            out_cols=_INT64S,
            out_values=_FLOATS,
            out_neighbors=_INT64S,
            num_places=_INT64,
            num_entries=_INT64,
            threads=_INT,
        ),
    ),
    "satgraph_check_graph": (
        _INT,
        dict(
            ptr=_INT64S,
            num_graphs=_INT64,
            crow=_INT64S,
            col=_INT64S,
            num_places=_INT64,
            num_entries=_INT64,
            rows=_INT64S,
            num_rows=_INT64,
        ),
    ),
}


def _signature(declaration: tuple[_Type, dict[str, _Type]]) -> str:
    """A declaration as the C file's signature string, e.g. ``"v:FFIi"``."""
    result, parameters = declaration
    return result.code + ":" + "".join(kind.code for kind in parameters.values())


class _Kernel:
    """A C function called with every argument named: a tensor becomes its data pointer
    after its dtype and contiguity are checked against the declaration, ``None`` is a null
    pointer, and ``threads`` defaults to ``torch.get_num_threads()``."""

    def __init__(self, function, name: str, declaration: tuple[_Type, dict[str, _Type]]):
        result, parameters = declaration
        function.argtypes = [kind.ctype for kind in parameters.values()]
        function.restype = result.ctype
        self.function, self.name = function, name
        self.parameters = parameters
        #: (name, tensor dtypes or None for a scalar), in the C function's order
        self.order = [(name, kind.dtypes or None) for name, kind in parameters.items()]
        self.threads = "threads" in parameters

    def __call__(self, **arguments):
        if self.threads and "threads" not in arguments:
            arguments["threads"] = th.get_num_threads()
        if len(arguments) != len(self.order) or not all(n in arguments for n, _ in self.order):
            raise TypeError(
                f"{self.name}: missing {sorted(self.parameters.keys() - arguments.keys())}, "
                f"unknown {sorted(arguments.keys() - self.parameters.keys())}"
            )
        values = []
        for name, dtypes in self.order:
            value = arguments[name]
            if dtypes is not None and value is not None:
                if not (isinstance(value, th.Tensor) and value.dtype in dtypes):
                    raise TypeError(f"{self.name}: {name} must be a {dtypes[0]} tensor or None")
                if not value.is_contiguous():
                    raise TypeError(f"{self.name}: {name} must be contiguous")
                value = value.data_ptr()
            values.append(value)
        return self.function(*values)


class _Library:
    """The loaded kernels, one :class:`_Kernel` attribute per declared function."""

    def __init__(self, library, declarations: dict) -> None:
        for name, declaration in declarations.items():
            setattr(
                self,
                name.removeprefix("satgraph_"),
                _Kernel(getattr(library, name), name, declaration),
            )


def _checked(library, path: str, declarations: dict | None = None) -> tuple[_Library | None, str]:
    """The kernels of ``library`` and "", or None and why not (with a RuntimeWarning for a
    stale build or a declaration the C file does not state)."""
    declarations = _DECLARATIONS if declarations is None else declarations
    version = getattr(library, "satgraph_native_version", lambda: 1)()
    if version != _VERSION:
        reason = f"{path} is a stale build of _native.c (version {version}, expected {_VERSION})"
        warnings.warn(
            f"{reason}; the PyTorch path runs. Rebuild it: pip install -e . (or make install)",
            RuntimeWarning,
            stacklevel=3,
        )
        return None, reason
    library.satgraph_native_signature.argtypes = [ctypes.c_char_p]
    library.satgraph_native_signature.restype = ctypes.c_char_p
    for name, declaration in declarations.items():
        stated = library.satgraph_native_signature(name.encode())
        stated = None if stated is None else stated.decode()
        if stated != _signature(declaration):
            reason = (
                f"{name} is declared {_signature(declaration)} in native.py but {stated} in {path}"
            )
            warnings.warn(f"{reason}; the PyTorch path runs", RuntimeWarning, stacklevel=3)
            return None, reason
    if not library.satgraph_native_cpu_ok():
        return None, "this CPU lacks AVX2 or FMA"
    return _Library(library, declarations), ""


def _load() -> tuple[_Library | None, str]:
    try:
        from sb3_satgraph.policies import _native
    except ImportError:  # not built: no compiler, another CPU architecture, ...
        return None, "the extension sb3_satgraph.policies._native is not built"
    # torch is imported (above), so the library's libgomp.so.1 resolves to torch's own.
    return _checked(ctypes.CDLL(_native.__file__), _native.__file__)


_LIBRARY, _LOAD_PROBLEM = _load()


def available() -> bool:
    """Whether the kernels were built, load, suit this CPU and are switched on
    (:mod:`sb3_satgraph.native_switch`; :func:`disabled` runs the PyTorch path for a
    block)."""
    return _LIBRARY is not None and native_switch.enabled()


def _kernels() -> _Library:
    if _LIBRARY is None:
        raise RuntimeError(f"the native kernels are unavailable: {_LOAD_PROBLEM}")
    return _LIBRARY


def unusable_reason(
    h: th.Tensor, weight: th.Tensor, adjacency: th.Tensor, heads: int = 1
) -> str | None:
    """None where the kernels take a layer's arguments, otherwise why not, in one line.

    ``h`` ``(N, C)`` are the place rows the kernels read (layer 1's pre-activation for
    :func:`gcn_tail`, the place embeddings for :func:`readouts`), ``weight`` ``(D, C2)``
    the attention's keys' weight (``lin_l.weight``), ``adjacency`` the CSR GCN operator and
    ``heads`` the attention's heads. The kernels take float32 tensors on the CPU, int64 CSR
    indices, one head, and widths ``C``, ``D`` and ``C2`` that are multiples of 8 (their
    loops step over 8 float32 lanes without a remainder; the matrix product's blocks are 16
    columns and then one of 8). The depth of the network does not matter: the kernels
    compute the last two layers, whatever comes before.
    """
    if _LIBRARY is None:
        return _LOAD_PROBLEM
    if not native_switch.enabled():
        return "the native kernels are switched off (SATGRAPH_NATIVE=0 or native.disabled())"
    if heads != 1:
        return f"the attention has {heads} heads; the native kernels fuse one"
    if adjacency.layout != th.sparse_csr:
        return f"the adjacency is {adjacency.layout}; the native kernels take sparse_csr"
    for name, tensor in (("h", h), ("the attention weight", weight)):
        if tensor.device.type != "cpu":
            return f"{name} is on {tensor.device}; the native kernels run on the CPU"
        if tensor.dtype != th.float32:
            return f"{name} is {tensor.dtype}; the native kernels take float32"
        if tensor.dim() != 2:
            return f"{name} has {tensor.dim()} dimensions, not 2"
    if adjacency.values().dtype != th.float32:
        return f"the adjacency's values are {adjacency.values().dtype}, not float32"
    if adjacency.crow_indices().dtype != th.int64:
        return f"the adjacency's indices are {adjacency.crow_indices().dtype}, not int64"
    widths = (
        ("the place rows' width", h.shape[1]),
        ("the attention width", weight.shape[0]),
        ("the attention's input width", weight.shape[1]),
    )
    for name, width in widths:
        if width % WIDTH_MULTIPLE:
            return f"{name} {width} is not a multiple of {WIDTH_MULTIPLE}"
    return None


def usable(h: th.Tensor, weight: th.Tensor, adjacency: th.Tensor, heads: int = 1) -> bool:
    """Whether the kernels take these arguments: :func:`unusable_reason` is None."""
    return unusable_reason(h, weight, adjacency, heads) is None


# ----------------------------------------------------------------------------------------
# Argument checks of the ops' real implementations (the kernels assume them).


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def _check_width(name: str, width: int) -> None:
    _require(width % WIDTH_MULTIPLE == 0, f"{name} {width} is not a multiple of {WIDTH_MULTIPLE}")


_GRAPH_PROBLEMS = {
    1: "ptr must run from 0 to N without decreasing",
    2: "crow must run from 0 to len(col) without decreasing",
    3: "a column index of the adjacency lies outside [0, N)",
    4: "rows out of range [0, N)",
}


def _check_graph(num_places, ptr, crow, col, values, rows) -> None:
    """The samples' runs ``ptr``, the CSR ``A`` (N x N) and the rows read of ``A h``: every
    index the kernels follow (one C pass over them)."""
    _require(ptr.dim() == 1 and len(ptr) >= 1, "ptr must be (B + 1,)")
    _require(len(crow) == num_places + 1, "crow must be (N + 1,)")
    _require(len(col) == len(values), "col and values must have one length")
    problem = _kernels().check_graph(
        ptr=ptr,
        num_graphs=len(ptr) - 1,
        crow=crow,
        col=col,
        num_places=num_places,
        num_entries=len(col),
        rows=rows,
        num_rows=len(rows),
    )
    _require(problem == 0, _GRAPH_PROBLEMS.get(problem, "the graph"))


# ----------------------------------------------------------------------------------------
# The kernels' Python wrappers.


def _matmul(x: th.Tensor, weight_t: th.Tensor, bias=None, relu: bool = False) -> th.Tensor:
    """``x @ weight_t`` (``+ bias``, then ``relu``) for ``(N, K) @ (K, M)``, ``M`` a
    multiple of 8."""
    x, weight_t = x.contiguous(), weight_t.contiguous()
    out = x.new_empty(len(x), weight_t.shape[1])
    _kernels().matmul(
        x=x,
        weight_t=weight_t,
        bias=None if bias is None else bias.contiguous(),
        out=out,
        num_rows=len(x),
        inner=x.shape[1],
        width=weight_t.shape[1],
        relu=int(relu),
    )
    return out


def _spread(crow, col, values, dense: th.Tensor, z: th.Tensor | None) -> th.Tensor:
    """``A relu(dense)`` (``z`` None) or ``[z > 0] * (A dense)`` (relu's backward)."""
    out = th.empty_like(dense)
    _kernels().spread(
        crow=crow,
        col=col,
        values=values,
        dense=dense,
        z=dense if z is None else z,
        out=out,
        num_rows=len(dense),
        width=dense.shape[1],
        relu_input=int(z is None),
    )
    return out


def _readouts(h, query_rows, weight, att, ptr, crow, col, values, rows, slope):
    """The readouts' forward by the kernels: ``pooled``, ``row_values``, ``mean`` and, for
    the backward, ``activated``, ``alpha`` and the mean's weights."""
    num_graphs, width = len(ptr) - 1, h.shape[1]
    activated = _matmul(h, weight.t())  # the keys' transform; the kernel adds the query
    alpha, mean_weights = h.new_empty(len(h)), h.new_empty(len(h))
    pooled, mean = h.new_empty(num_graphs, width), h.new_empty(num_graphs, width)
    row_values = h.new_empty(len(rows), width)
    _kernels().readouts_forward(
        act=activated,
        query=query_rows,
        h=h,
        att=att,
        ptr=ptr,
        crow=crow,
        col=col,
        values=values,
        rows=rows,
        num_rows=len(rows),
        alpha=alpha,
        mean_weights=mean_weights,
        pooled=pooled,
        mean=mean,
        row_values=row_values,
        num_graphs=num_graphs,
        depth=activated.shape[1],
        width=width,
        negative_slope=float(slope),
    )
    return pooled, row_values, mean, activated, alpha, mean_weights


def _check_readouts(shape, query_rows, weight, att, ptr, crow, col, values, rows) -> None:
    """What the readout kernels assume of ``h`` (of this ``shape``) and the rest."""
    _require(weight.dim() == 2, "weight must be (D, C)")
    depth, width = weight.shape
    _require(len(shape) == 2 and shape[1] == width, f"h must be (N, {width})")
    _require(query_rows.shape == (len(ptr) - 1, depth), f"query_rows must be (B, {depth})")
    _require(att.shape == (depth,), f"att must be ({depth},)")
    _check_width("the width", width)
    _check_width("the attention width", depth)
    _check_graph(shape[0], ptr, crow, col, values, rows)


# ----------------------------------------------------------------------------------------
# satgraph::readouts


@th.library.custom_op("satgraph::readouts", mutates_args=())
def _readouts_op(
    h: th.Tensor,
    query_rows: th.Tensor,
    weight: th.Tensor,
    att: th.Tensor,
    ptr: th.Tensor,
    crow: th.Tensor,
    col: th.Tensor,
    values: th.Tensor,
    rows: th.Tensor,
    slope: float,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """Layer 3's readouts of ``h`` (what :class:`~sb3_satgraph.policies.pooling.
    PlaceReadouts` returns), forward only."""
    return _readouts_checked(h, query_rows, weight, att, ptr, crow, col, values, rows, slope)


def _readouts_checked(h, query_rows, weight, att, ptr, crow, col, values, rows, slope):
    inputs = [t.contiguous() for t in (h, query_rows, weight, att, ptr, crow, col, values, rows)]
    _check_readouts(inputs[0].shape, *inputs[1:])
    return _readouts(*inputs, slope)[:3]


@_readouts_op.register_fake
def _(h, query_rows, weight, att, ptr, crow, col, values, rows, slope):
    num_graphs, width = ptr.shape[0] - 1, h.shape[1]
    return (
        h.new_empty(num_graphs, width),
        h.new_empty(rows.shape[0], width),
        h.new_empty(num_graphs, width),
    )


def readouts(h, query_rows, weight, att, segments, slope, adjacency, rows):
    """Layer 3's readouts of the place embeddings ``h``, without gradients (acting).

    Arguments and results are those of :class:`~sb3_satgraph.policies.pooling.
    PlaceReadouts`: ``h`` ``(N, C)``, ``query_rows`` ``(B, D)``, the keys' ``weight``
    ``(D, C)``, ``att`` ``(D,)``, a :class:`~sb3_satgraph.policies.pooling.PlaceSegments`,
    the leaky-ReLU slope, the symmetric block-diagonal CSR ``A`` and ``rows`` ``(R,)``;
    returns the attention-pooled ``(B, C)``, ``(A h)`` at ``rows`` ``(R, C)`` and
    ``mean_i (A h)_i`` ``(B, C)``.

    Eager and without gradients (a decision), the op's implementation is called directly:
    the dispatcher's round trip through Python costs tens of microseconds, about 1 % of a
    decision. Traced (``torch.compile``, export) or with gradients, the op runs.
    """
    graph = adjacency.crow_indices(), adjacency.col_indices(), adjacency.values()
    args = (h, query_rows, weight, att, segments.ptr, *graph, rows, float(slope))
    if th.compiler.is_compiling() or (
        th.is_grad_enabled() and any(t.requires_grad for t in (h, query_rows, weight, att))
    ):
        return th.ops.satgraph.readouts(*args)
    return _readouts_checked(*args)


# ----------------------------------------------------------------------------------------
# satgraph::gcn_tail and its backward


@th.library.custom_op("satgraph::gcn_tail", mutates_args=())
def _gcn_tail_op(
    z1: th.Tensor,
    weight2: th.Tensor,
    bias2: th.Tensor,
    query_rows: th.Tensor,
    weight3: th.Tensor,
    att: th.Tensor,
    ptr: th.Tensor,
    crow: th.Tensor,
    col: th.Tensor,
    values: th.Tensor,
    rows: th.Tensor,
    slope: float,
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """``h2 = relu((A relu(z1)) W2^T + b2)`` and its readouts: ``pooled``, ``row_values``,
    ``mean``, then what the backward reads: ``spread = A relu(z1)``, ``h2``, the activated
    scores' inputs, ``alpha`` and the mean's weights."""
    return _gcn_tail_forward(
        *(t.contiguous() for t in (z1, weight2, bias2, query_rows, weight3, att)),
        *(t.contiguous() for t in (ptr, crow, col, values, rows)),
        slope,
    )


def _gcn_tail_forward(
    z1, weight2, bias2, query_rows, weight3, att, ptr, crow, col, values, rows, slope
):
    _require(z1.dim() == 2, "z1 must be (N, C1)")
    width1 = z1.shape[1]
    _require(weight2.dim() == 2 and weight2.shape[1] == width1, f"weight2 must be (C2, {width1})")
    _require(bias2.shape == weight2.shape[:1], "bias2 must be (C2,)")
    _check_width("layer 1's width", width1)
    h2_shape = (len(z1), len(weight2))
    _check_readouts(h2_shape, query_rows, weight3, att, ptr, crow, col, values, rows)
    spread = _spread(crow, col, values, z1, None)
    h2 = _matmul(spread, weight2.t(), bias2, relu=True)
    outputs = _readouts(h2, query_rows, weight3, att, ptr, crow, col, values, rows, slope)
    pooled, row_values, mean, activated, alpha, mean_weights = outputs
    return pooled, row_values, mean, spread, h2, activated, alpha, mean_weights


@_gcn_tail_op.register_fake
def _(z1, weight2, bias2, query_rows, weight3, att, ptr, crow, col, values, rows, slope):
    num_places, num_graphs = z1.shape[0], ptr.shape[0] - 1
    width, depth = weight2.shape[0], weight3.shape[0]
    return (
        z1.new_empty(num_graphs, width),
        z1.new_empty(rows.shape[0], width),
        z1.new_empty(num_graphs, width),
        z1.new_empty(num_places, z1.shape[1]),
        z1.new_empty(num_places, width),
        z1.new_empty(num_places, depth),
        z1.new_empty(num_places),
        z1.new_empty(num_places),
    )


@th.library.custom_op("satgraph::gcn_tail_backward", mutates_args=())
def _gcn_tail_backward_op(
    grad_pooled: th.Tensor,
    grad_rows: th.Tensor,
    grad_mean: th.Tensor,
    z1: th.Tensor,
    spread: th.Tensor,
    weight2: th.Tensor,
    h2: th.Tensor,
    weight3: th.Tensor,
    att: th.Tensor,
    activated: th.Tensor,
    alpha: th.Tensor,
    mean_weights: th.Tensor,
    ptr: th.Tensor,
    crow: th.Tensor,
    col: th.Tensor,
    values: th.Tensor,
    rows: th.Tensor,
    slope: float,
    z1_grad: bool,
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """The gradients of ``z1`` (``(0, C1)`` unless ``z1_grad``), ``weight2``, ``bias2``,
    ``query_rows``, ``weight3`` and ``att`` from those of ``satgraph::gcn_tail``'s
    ``pooled``, ``row_values`` and ``mean`` and its saved outputs."""
    return _gcn_tail_backward(
        *(t.contiguous() for t in (grad_pooled, grad_rows, grad_mean, z1, spread, weight2)),
        *(t.contiguous() for t in (h2, weight3, att, activated, alpha, mean_weights)),
        *(t.contiguous() for t in (ptr, crow, col, values, rows)),
        slope,
        z1_grad,
    )


def _gcn_tail_backward(
    grad_pooled,
    grad_rows,
    grad_mean,
    z1,
    spread,
    weight2,
    h2,
    weight3,
    att,
    activated,
    alpha,
    mean_weights,
    ptr,
    crow,
    col,
    values,
    rows,
    slope,
    z1_grad,
):
    num_graphs, depth, width = len(ptr) - 1, activated.shape[1], h2.shape[1]
    _require(grad_pooled.shape == grad_mean.shape == (num_graphs, width), "grad_pooled, grad_mean")
    _require(grad_rows.shape == (len(rows), width), "grad_rows must be (R, C2)")
    num_places = len(h2)
    _require(activated.shape == (num_places, depth), "activated must be (N, D)")
    _require(alpha.shape == mean_weights.shape == (num_places,), "alpha, mean_weights: (N,)")
    _require(spread.shape == z1.shape and len(z1) == num_places, "z1 and spread: (N, C1)")
    _require(weight3.shape == (depth, width) and att.shape == (depth,), "weight3, att")
    _require(weight2.shape == (width, z1.shape[1]), "weight2 must be (C2, C1)")
    for name, size in (("layer 1's width", z1.shape[1]), ("the width", width), ("depth", depth)):
        _check_width(name, size)
    _check_graph(num_places, ptr, crow, col, values, rows)
    kernels = _kernels()
    grad_activated = th.empty_like(activated)
    grad_query, grad_att = h2.new_empty(num_graphs, depth), h2.new_empty(num_graphs, depth)
    kernels.readouts_backward_scores(
        h=h2,
        act=activated,
        alpha=alpha,
        att=att,
        ptr=ptr,
        grad_pooled=grad_pooled,
        grad_act=grad_activated,
        grad_query=grad_query,
        grad_att_parts=grad_att,
        scratch=h2.new_empty(len(h2)),
        num_graphs=num_graphs,
        depth=depth,
        width=width,
        negative_slope=float(slope),
    )
    grad_z2 = _matmul(grad_activated, weight3)  # the keys' transform's part, then the rest
    bias_parts = h2.new_empty(num_graphs, width)
    kernels.readouts_backward_places(
        grad_h=grad_z2,
        h=h2,
        alpha=alpha,
        mean_weights=mean_weights,
        ptr=ptr,
        crow=crow,
        col=col,
        values=values,
        rows=rows,
        num_rows=len(rows),
        grad_pooled=grad_pooled,
        grad_rows=grad_rows,
        grad_mean=grad_mean,
        bias_parts=bias_parts,
        row_owner=th.empty(len(rows), dtype=th.long),
        num_graphs=num_graphs,
        width=width,
    )
    if z1_grad:
        grad_z1 = _spread(crow, col, values, _matmul(grad_z2, weight2), z1)
    else:
        grad_z1 = z1.new_empty(0, z1.shape[1])
    return (
        grad_z1,
        grad_z2.t() @ spread,
        bias_parts.sum(0),
        grad_query,
        grad_activated.t() @ h2,
        grad_att.sum(0),
    )


@_gcn_tail_backward_op.register_fake
def _(grad_pooled, grad_rows, grad_mean, z1, spread, weight2, h2, weight3, att, *rest):
    z1_grad = rest[-1]
    num_graphs, depth = grad_pooled.shape[0], weight3.shape[0]
    return (
        z1.new_empty(z1.shape[0] if z1_grad else 0, z1.shape[1]),
        weight2.new_empty(weight2.shape),
        weight2.new_empty(weight2.shape[0]),
        h2.new_empty(num_graphs, depth),
        weight3.new_empty(weight3.shape),
        att.new_empty(depth),
    )


def _gcn_tail_setup_context(ctx, inputs, output):
    z1, weight2, _, _, weight3, att, ptr, crow, col, values, rows, slope = inputs
    _, _, _, spread, h2, activated, alpha, mean_weights = output
    ctx.mark_non_differentiable(spread, h2, activated, alpha, mean_weights)
    ctx.set_materialize_grads(False)  # no zero gradients of those five
    ctx.slope = slope
    ctx.save_for_backward(
        z1, spread, weight2, h2, weight3, att, activated, alpha, mean_weights,
        ptr, crow, col, values, rows,
    )  # fmt: skip


def _gcn_tail_autograd(ctx, grad_pooled, grad_rows, grad_mean, *_):
    z1, spread, weight2, h2, weight3, att, activated, alpha, mean_weights, *graph = (
        ctx.saved_tensors
    )
    ptr, rows = graph[0], graph[-1]
    shapes = ((len(ptr) - 1, h2.shape[1]), (len(rows), h2.shape[1]), (len(ptr) - 1, h2.shape[1]))
    grad_pooled, grad_rows, grad_mean = (
        h2.new_zeros(shape) if grad is None else grad
        for grad, shape in zip((grad_pooled, grad_rows, grad_mean), shapes, strict=True)
    )
    gradients = th.ops.satgraph.gcn_tail_backward(
        grad_pooled, grad_rows, grad_mean,
        z1, spread, weight2, h2, weight3, att, activated, alpha, mean_weights,
        *graph, ctx.slope, ctx.needs_input_grad[0],
    )  # fmt: skip
    grad_z1 = gradients[0] if ctx.needs_input_grad[0] else None
    return (grad_z1, *gradients[1:], None, None, None, None, None, None)


_gcn_tail_op.register_autograd(_gcn_tail_autograd, setup_context=_gcn_tail_setup_context)


def gcn_tail(z1, weight2, bias2, query_rows, weight3, att, segments, slope, adjacency, rows):
    """Layer 2's GCN and layer 3's readouts from layer 1's pre-activation ``z1``, with
    autograd (``satgraph::gcn_tail``).

    ``h2 = relu((A relu(z1)) W2^T + b2)``, then what
    :class:`~sb3_satgraph.policies.pooling.PlaceReadouts` returns for ``h2``: the attention
    pooled ``(B, C2)``, ``(A h2)`` at ``rows`` ``(R, C2)`` and ``mean_i (A h2)_i``
    ``(B, C2)``. Taking both layers in one op lets the kernels apply each ReLU's mask
    inside a pass they make anyway (no ``relu(z1)`` is stored and no separate ReLU
    backward runs) and sum ``b2``'s gradient on the way.

    Arguments: ``z1`` ``(N, C1)``, ``weight2`` ``(C2, C1)``, ``bias2`` ``(C2,)``, then
    those of ``PlaceReadouts`` after ``h``: ``query_rows`` ``(B, D)``, ``weight3``
    ``(D, C2)``, ``att`` ``(D,)``, the :class:`~sb3_satgraph.policies.pooling.
    PlaceSegments`, the slope, the CSR ``A`` and ``rows``.
    """
    outputs = th.ops.satgraph.gcn_tail(
        z1,
        weight2,
        bias2,
        query_rows,
        weight3,
        att,
        segments.ptr,
        adjacency.crow_indices(),
        adjacency.col_indices(),
        adjacency.values(),
        rows,
        float(slope),
    )
    return outputs[:3]


# ----------------------------------------------------------------------------------------
# satgraph::assemble


@dataclasses.dataclass(frozen=True)
class RolloutArrays:
    """What :func:`assemble` reads of a decoded rollout (``DecodedRollout``).

    Per rollout sample ``s``: ``counts[s]`` places, the first at row ``place_ptr[s]`` of
    the per-place tables, its graph ``graph_of[s]``, ``sample_entries[s]`` adjacency
    entries, its neighbours' places ``neighbors[s]`` ``(S, K)`` in its graph's numbering
    and ``has_neighbor[s]`` ``(S, K)`` (bool), ``K`` the move slots. Per graph ``g``: its
    first place ``graph_place_ptr[g]`` in the graphs' numbering, whose CSR rows are
    ``crow``, ``cols``, ``values`` (all graphs' rows stacked, ``crow`` one longer).
    """

    counts: th.Tensor
    place_ptr: th.Tensor
    graph_of: th.Tensor
    sample_entries: th.Tensor
    neighbors: th.Tensor
    has_neighbor: th.Tensor
    graph_place_ptr: th.Tensor
    crow: th.Tensor
    cols: th.Tensor
    values: th.Tensor


class Minibatch(NamedTuple):
    """A minibatch's graph from :func:`assemble`, numbered within the minibatch."""

    place_batch: th.Tensor  #: ``(N,)`` the minibatch sample of each place
    crow: th.Tensor  #: ``(N + 1,)`` the adjacency's CSR rows
    cols: th.Tensor  #: ``(nnz,)``
    values: th.Tensor  #: ``(nnz,)``
    neighbors: th.Tensor  #: ``(B, K)`` the neighbours' places, 0 where there is none
    rows: list[th.Tensor]  #: each table's rows of the minibatch's places


@th.library.custom_op("satgraph::assemble", mutates_args=())
def _assemble_op(
    indices: th.Tensor,
    counts: th.Tensor,
    place_ptr: th.Tensor,
    graph_of: th.Tensor,
    neighbors: th.Tensor,
    has_neighbor: th.Tensor,
    graph_place_ptr: th.Tensor,
    crow: th.Tensor,
    cols: th.Tensor,
    values: th.Tensor,
    tables: list[th.Tensor],
    num_places: int,
    num_entries: int,
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor, list[th.Tensor]]:
    """:func:`assemble` on the arrays; ``num_places`` and ``num_entries`` are the
    minibatch's places and adjacency entries (the kernel writes nothing and this raises
    where the samples hold another number)."""
    indices = indices.contiguous()
    num_samples, batch_size = len(counts), len(indices)
    _require(
        batch_size == 0 or (0 <= int(indices.min()) and int(indices.max()) < num_samples),
        f"indices must lie in [0, {num_samples})",
    )
    num_slots = neighbors.shape[-1] if neighbors.dim() == 2 else -1
    _require(neighbors.shape == has_neighbor.shape == (num_samples, num_slots), "neighbors: (S, K)")
    _require(len(place_ptr) == len(graph_of) == num_samples, "place_ptr, graph_of: (S,)")
    _require(len(cols) == len(values), "cols and values must have one length")
    extent = int((place_ptr + counts).max()) if num_samples else 0
    tables = [table.contiguous() for table in tables]  # rows copied as raw bytes
    for table in tables:
        _require(table.dim() >= 1 and len(table) >= extent, f"a table must have {extent} rows")
    place_batch = th.empty(num_places, dtype=th.long)
    out_crow = th.empty(num_places + 1, dtype=th.long)
    out_cols = th.empty(num_entries, dtype=th.long)
    out_values = th.empty(num_entries, dtype=values.dtype)
    out_neighbors = th.empty(batch_size, num_slots, dtype=th.long)
    offsets = th.empty(2, batch_size, dtype=th.long)
    rows = [table.new_empty(num_places, *table.shape[1:]) for table in tables]
    triples = th.tensor(
        [
            [table.data_ptr(), out.data_ptr(), math.prod(table.shape[1:]) * table.element_size()]
            for table, out in zip(tables, rows, strict=True)
        ],
        dtype=th.long,
    ).reshape(-1)
    status = _kernels().assemble(
        indices=indices,
        batch_size=batch_size,
        counts=counts.contiguous(),
        place_ptr=place_ptr.contiguous(),
        graph_of=graph_of.contiguous(),
        graph_place_ptr=graph_place_ptr.contiguous(),
        crow=crow.contiguous(),
        cols=cols.contiguous(),
        values=values.contiguous(),
        neighbors=neighbors.contiguous(),
        has_neighbor=has_neighbor.contiguous(),
        num_slots=num_slots,
        tables=triples,
        num_tables=len(tables),
        place_offsets=offsets[0],
        entry_offsets=offsets[1],
        out_batch=place_batch,
        out_crow=out_crow,
        out_cols=out_cols,
        out_values=out_values,
        out_neighbors=out_neighbors,
        num_places=num_places,
        num_entries=num_entries,
    )
    _require(status == 0, "num_places or num_entries is not what the samples hold")
    return place_batch, out_crow, out_cols, out_values, out_neighbors, rows


@_assemble_op.register_fake
def _(indices, counts, place_ptr, graph_of, neighbors, has_neighbor, graph_place_ptr, crow,
      cols, values, tables, num_places, num_entries):  # fmt: skip
    long = {"dtype": th.long}
    return (
        indices.new_empty(num_places, **long),
        indices.new_empty(num_places + 1, **long),
        indices.new_empty(num_entries, **long),
        values.new_empty(num_entries),
        indices.new_empty(indices.shape[0], neighbors.shape[-1], **long),
        [table.new_empty(num_places, *table.shape[1:]) for table in tables],
    )


def assemble(arrays: RolloutArrays, indices: th.Tensor, tables: list[th.Tensor]) -> Minibatch:
    """A minibatch's graph (``satgraph::assemble``): the index work of
    :meth:`~sb3_satgraph.policies.decode.DecodedRollout.batch` without edges, in one call.

    ``indices`` ``(B,)`` are rollout samples in minibatch order; ``tables`` per-place rows
    of the rollout (any dtype, first axis the rollout's places). Returns each place's
    sample, the adjacency's CSR rows shifted into the minibatch's numbering, the
    neighbours' places (0 where none) and each table's rows of the minibatch's places.
    """
    num_places = int(arrays.counts.index_select(0, indices).sum())
    num_entries = int(arrays.sample_entries.index_select(0, indices).sum())
    place_batch, crow, cols, values, neighbors, rows = th.ops.satgraph.assemble(
        indices,
        arrays.counts,
        arrays.place_ptr,
        arrays.graph_of,
        arrays.neighbors,
        arrays.has_neighbor,
        arrays.graph_place_ptr,
        arrays.crow,
        arrays.cols,
        arrays.values,
        list(tables),
        num_places,
        num_entries,
    )
    return Minibatch(place_batch, crow, cols, values, neighbors, list(rows))
