"""The normalised adjacency of a batch, built once and shared by every GCN layer.

MODEL.md 7 stores every place-place edge in both directions, so the GCN operator
``D^-1/2 (A + I) D^-1/2`` is symmetric. Two things follow, and both matter on a laptop
CPU, where sorting indices costs as much as the matrix products:

* the CSR matrix can be laid out from the edge list in the order it arrives (the env
  lists edges by source node), with the self-loop inserted at the start of each row, and
  no sort (an edge list that is not grouped by source is stably sorted once);
* the backward pass of ``A @ X`` is ``A^T @ G = A @ G``: the same matrix serves, where
  PyTorch's own sparse ``mm`` backward would transpose (and so sort) it in each layer.

:class:`SymmetricGCNConv` is PyG's ``GCNConv`` with ``message_and_aggregate`` (its fused
sparse message-passing hook) pointed at that product.
"""

from __future__ import annotations

import warnings

import torch as th
from torch_geometric.nn import GCNConv


def gcn_adjacency(edge_index: th.Tensor, num_nodes: int, dtype: th.dtype = th.float32) -> th.Tensor:
    """``D^-1/2 (A + I) D^-1/2`` of a symmetric edge list, as a CSR tensor.

    Parameters
    ----------
    edge_index : torch.Tensor
        ``(2, E)`` directed edges containing both directions of every edge, no
        self-loops.
    num_nodes : int
        Number of nodes.
    dtype : torch.dtype
        Of the values: that of the node features it will multiply.
    """
    src, dst = edge_index
    if len(src) > 1 and not bool((src[1:] >= src[:-1]).all()):
        order = th.argsort(src, stable=True)
        src, dst = src[order], dst[order]
    degree = th.bincount(src, minlength=num_nodes) + 1  # + the self-loop
    inv_sqrt = degree.to(dtype).rsqrt()
    crow = th.zeros(num_nodes + 1, dtype=th.long, device=src.device)
    th.cumsum(degree, 0, out=crow[1:])
    # Row r holds its self-loop at crow[r], then its edges in arrival order; edge e (the
    # src[e]-th row) therefore moves from position e to e + src[e] + 1.
    cols = th.empty(len(src) + num_nodes, dtype=th.long, device=src.device)
    values = th.empty(len(src) + num_nodes, dtype=dtype, device=src.device)
    loops = crow[:-1]
    cols[loops] = th.arange(num_nodes, device=src.device)
    values[loops] = inv_sqrt * inv_sqrt
    moved = th.arange(len(src), device=src.device) + src + 1
    cols.index_copy_(0, moved, dst)
    values.index_copy_(0, moved, inv_sqrt.index_select(0, src) * inv_sqrt.index_select(0, dst))
    return csr_tensor(crow, cols, values, (num_nodes, num_nodes))


def csr_tensor(crow: th.Tensor, cols: th.Tensor, values: th.Tensor, shape: tuple) -> th.Tensor:
    """``torch.sparse_csr_tensor`` without its "CSR support is in beta" warning: matrix @
    dense, the only operation used on these matrices, is stable."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return th.sparse_csr_tensor(crow, cols, values, shape)


def csr_matmul(adjacency: th.Tensor, dense: th.Tensor) -> th.Tensor:
    """``adjacency @ dense`` for a CSR ``adjacency``, written once into a fresh tensor.

    ``adjacency @ dense`` on the CPU zero-fills a result, computes into a temporary and
    copies it over: three place-sized passes where one will do. ``addmm`` into an empty
    tensor with ``beta=0`` (whose contents are then ignored) gives the same numbers in one
    pass.
    """
    dense = dense.contiguous()
    out = dense.new_empty(adjacency.shape[0], dense.shape[1])
    return th.addmm(out, adjacency, dense, beta=0, out=out)


def spread_with_ones(adjacency: th.Tensor, x: th.Tensor) -> th.Tensor:
    """``[A x, 1]``: ``A x`` with a column of ones appended, for a linear layer whose bias
    rides in its weight (``[A x, 1] [W, b]^T = (A x) W^T + b``).

    ``A x`` is written straight into the first columns of the result (the CSR product
    takes a strided output), so the ones column costs no copy. Where ``x`` needs a
    gradient, autograd's path (``symmetric_spmm``, then a concatenation) is taken.
    """
    if x.requires_grad:
        spread = symmetric_spmm(adjacency, x)
        return th.cat([spread, spread.new_ones(len(spread), 1)], dim=1)
    num_rows, width = adjacency.shape[0], x.shape[1]
    out = x.new_empty(num_rows, width + 1)
    out[:, width] = 1.0
    view = out[:, :width]
    th.addmm(view, adjacency, x.contiguous(), beta=0, out=view)
    return out


class _SymmetricSparseProduct(th.autograd.Function):
    """``A @ X`` for a constant symmetric sparse ``A``: the backward reuses ``A``."""

    @staticmethod
    def forward(ctx, adjacency: th.Tensor, x: th.Tensor) -> th.Tensor:
        ctx.adjacency = adjacency
        return csr_matmul(adjacency, x)

    @staticmethod
    def backward(ctx, grad: th.Tensor) -> tuple[None, th.Tensor]:
        return None, csr_matmul(ctx.adjacency, grad)


def symmetric_spmm(adjacency: th.Tensor, x: th.Tensor) -> th.Tensor:
    """``adjacency @ x`` with a backward that needs no transpose (``adjacency`` symmetric).

    Without a gradient to take (acting) it is the plain product: an autograd function
    costs tens of microseconds per call even then."""
    if not (x.requires_grad and th.is_grad_enabled()):
        return csr_matmul(adjacency, x)
    return _SymmetricSparseProduct.apply(adjacency, x)


class SymmetricGCNConv(GCNConv):
    """``GCNConv`` fed a precomputed symmetric normalised adjacency (:func:`gcn_adjacency`).

    Construct it like ``GCNConv``; ``normalize`` is forced off since the adjacency
    arrives normalised. Its forward takes ``(x, adjacency)``.
    """

    def __init__(self, in_channels: int, out_channels: int, **kwargs) -> None:
        super().__init__(in_channels, out_channels, normalize=False, **kwargs)

    def message_and_aggregate(self, adj_t: th.Tensor, x: th.Tensor) -> th.Tensor:
        return symmetric_spmm(adj_t, x)
