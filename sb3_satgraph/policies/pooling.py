"""Layer 3's readouts as autograd functions: the attention into the abstract node, and
the last GCN layer's rows at the robot's neighbours and its mean over the places.

**Attention.**
In layer 3 every place node of a sample attends into its abstract node. Written with
PyTorch's autograd, that is about twelve passes over place-sized ``(N, 64)`` tensors forward
and twenty backward: gathers of the query rows, a ``(N, 64)`` product of the weights with
the keys, a scatter softmax, a scatter sum, and each one's backward. It is the largest
share of an SGD update after the matrix products (``benchmarks/profile_policy.py``).
:class:`PlaceAttentionPool` computes the same function with fewer passes:

* the message ``sum_j alpha_j (W p_j + b)`` equals ``W (sum_j alpha_j p_j) + b`` because
  the weights of a sample sum to 1, so the keys' transform is needed only inside the
  scores and the weighted sum runs on the ``p_j`` (the caller applies ``W`` to ``B`` rows);
* a sample's places are one contiguous run of rows (the decoder numbers them so), so the
  sums over a sample are products with a ``(B, N)`` CSR matrix of one entry per place, and
  the spreading of a sample's row back to its places is the transposed matrix: one pass
  each, against a multiply and a scatter;
* the backward is written by hand from the saved activations, and the score gradient
  ``p_j . g_b`` is a sampled matrix product (only the ``N`` entries that exist).

Only one attention head is fused; :func:`place_attention_pool` is called for that case.

**GCN readout.** Only ``A h`` at the robot's 4 neighbours and its mean over each sample's
places are read from layer 3's GCN. Both are linear in ``h`` with known coefficients: the
neighbours' rows of ``A`` (at most 5 entries each) and, since ``A`` is symmetric,
``mean_i (A h)_i = sum_j (rowsum(A)_j / n) h_j``. :class:`GCNReadout` computes them from
``h`` directly, forward and backward, instead of forming ``A h`` at every place and
scattering its gradient back through a second sparse product.

``tests/test_pooling.py`` checks both functions and their gradients against PyTorch's
autograd in double precision.
"""

from __future__ import annotations

import torch as th
import torch.nn.functional as F

from sb3_satgraph.policies.sparse import csr_matmul, csr_tensor


class PlaceSegments:
    """Which sample each place row belongs to, as the CSR layouts the pooling needs.

    Parameters
    ----------
    batch : torch.Tensor
        ``(N,)`` sample of each place, non-decreasing (each sample's places contiguous).
    num_graphs : int
        Number of samples ``B``.
    """

    def __init__(self, batch: th.Tensor, num_graphs: int) -> None:
        if len(batch) > 1 and not bool((batch[1:] >= batch[:-1]).all()):
            raise ValueError("batch must be sorted: every sample's places contiguous")
        num_places = len(batch)
        self.batch = batch
        self.num_graphs = num_graphs
        self.counts = th.bincount(batch, minlength=num_graphs)
        self.ptr = th.zeros(num_graphs + 1, dtype=th.long, device=batch.device)
        th.cumsum(self.counts, 0, out=self.ptr[1:])
        self.rows = th.arange(num_places, device=batch.device)
        self.unit = th.ones(num_places, dtype=th.float32, device=batch.device)

    def _matrix(self, values: th.Tensor) -> th.Tensor:
        """``(B, N)``: row b holds ``values`` at the columns of sample b's places."""
        return csr_tensor(self.ptr, self.rows, values, (self.num_graphs, len(self.rows)))

    def _spread_matrix(self, values: th.Tensor) -> th.Tensor:
        """``(N, B)``: row j holds ``values[j]`` at the column of its sample."""
        num_places = len(self.rows)
        crow = th.arange(num_places + 1, device=self.batch.device)
        return csr_tensor(crow, self.batch, values, (num_places, self.num_graphs))

    def weighted_sum(self, weights: th.Tensor, rows: th.Tensor) -> th.Tensor:
        """``(B, d)``: ``sum_j weights_j rows_j`` over each sample's places."""
        return csr_matmul(self._matrix(weights.to(rows.dtype)), rows)

    def sum(self, rows: th.Tensor) -> th.Tensor:
        """``(B, d)`` sum of each sample's rows (``rows`` may also be ``(N,)``)."""
        unit = self.unit if rows.dtype == th.float32 else self.unit.to(rows.dtype)
        if rows.dim() == 1:
            return csr_matmul(self._matrix(unit), rows.unsqueeze(1)).squeeze(1)
        return csr_matmul(self._matrix(unit), rows)

    def mean(self, rows: th.Tensor) -> th.Tensor:
        """``(B, d)`` mean of each sample's rows, differentiable (0 for a sample without)."""
        sums = _SegmentSum.apply(rows, self)
        return sums / self.counts.clamp(min=1).to(rows.dtype).unsqueeze(1)

    def spread(self, weights: th.Tensor, per_sample: th.Tensor) -> th.Tensor:
        """``(N, d)``: row j is ``weights_j * per_sample[batch_j]``."""
        return csr_matmul(self._spread_matrix(weights.to(per_sample.dtype)), per_sample)

    def softmax(self, scores: th.Tensor) -> th.Tensor:
        """Softmax of ``(N,)`` scores within each sample."""
        peak = th.full(
            (self.num_graphs,), -th.inf, dtype=scores.dtype, device=scores.device
        ).scatter_reduce_(0, self.batch, scores, "amax")
        exp = th.exp(scores - peak.index_select(0, self.batch))
        total = self.sum(exp)
        return exp / total.index_select(0, self.batch)


class _SegmentSum(th.autograd.Function):
    """Per-sample sums of place rows; the backward spreads each sample's gradient back."""

    @staticmethod
    def forward(ctx, rows, segments):
        ctx.segments = segments
        return segments.sum(rows)

    @staticmethod
    def backward(ctx, grad):
        segments = ctx.segments
        unit = segments.unit if grad.dtype == th.float32 else segments.unit.to(grad.dtype)
        return segments.spread(unit, grad), None


class PlaceAttentionPool(th.autograd.Function):
    """``sum_j alpha_j p_j`` per sample, ``alpha`` GATv2's one-head attention weights.

    ``alpha_j = softmax_j(att . leaky_relu(W p_j + query_rows[b_j]))`` over the places ``j``
    of sample ``b``, where ``query_rows`` already holds ``W_r q_b + b_r + b_l``.

    Forward arguments: ``places`` ``(N, C)``, ``query_rows`` ``(B, D)``, ``weight``
    ``(D, C)`` (the keys' ``lin_l.weight``), ``att`` ``(D,)``, a :class:`PlaceSegments`
    and the leaky-ReLU slope. Returns ``(B, C)``.
    """

    @staticmethod
    def forward(ctx, places, query_rows, weight, att, segments, slope):
        batch = segments.batch
        activated = query_rows.index_select(0, batch).addmm_(places, weight.t())
        activated = F.leaky_relu(activated, slope, inplace=True)
        alpha = segments.softmax(activated @ att)
        ctx.segments, ctx.slope = segments, slope
        ctx.save_for_backward(places, weight, att, activated, alpha)
        return segments.weighted_sum(alpha, places)

    @staticmethod
    def backward(ctx, grad):
        places, weight, att, activated, alpha = ctx.saved_tensors
        segments = ctx.segments
        grad = grad.contiguous()
        # d out_b / d alpha_j = p_j . g_b: only the N (place, own sample) entries of P G^T.
        pattern = segments._spread_matrix(alpha)
        grad_alpha = th.sparse.sampled_addmm(pattern, places, grad.t(), beta=0.0).values()
        # Softmax backward: alpha_j (grad_alpha_j - sum_k alpha_k grad_alpha_k).
        expected = segments.sum(alpha * grad_alpha)
        grad_scores = alpha * (grad_alpha - expected.index_select(0, segments.batch))
        grad_activated = th.ops.aten.leaky_relu_backward(
            grad_scores.unsqueeze(1) * att, activated, ctx.slope, True
        )
        grad_places = segments.spread(alpha, grad).addmm_(grad_activated, weight)
        return (
            grad_places,
            segments.sum(grad_activated),
            grad_activated.t() @ places,
            activated.t() @ grad_scores,
            None,
            None,
        )


def place_attention_pool(gat, places: th.Tensor, query: th.Tensor, segments: PlaceSegments):
    """Messages ``(B, D)`` of a one-head bipartite ``GATv2Conv`` from every place to its
    sample's abstract node (before the residual and the bias).

    Parameters
    ----------
    gat : torch_geometric.nn.GATv2Conv
        One head, ``share_weights=False``, no edge features.
    places : torch.Tensor
        ``(N, C)`` place embeddings, each sample's rows contiguous.
    query : torch.Tensor
        ``(B, C_q)`` abstract-node embeddings.
    segments : PlaceSegments
        The places' samples.
    """
    key_bias = gat.lin_l.bias
    query_rows = gat.lin_r(query)
    if key_bias is not None:
        query_rows = query_rows + key_bias
    pooled = PlaceAttentionPool.apply(
        places, query_rows, gat.lin_l.weight, gat.att.view(-1), segments, gat.negative_slope
    )
    messages = F.linear(pooled, gat.lin_l.weight, key_bias)
    # A sample without places receives no message (PyG's sum over no edges is 0).
    return messages * (segments.counts > 0).unsqueeze(1).to(messages.dtype)


class GCNReadout(th.autograd.Function):
    """``(A h)`` at the given rows and ``mean_i (A h)_i`` per sample, for a symmetric CSR
    ``A`` that is block-diagonal by sample.

    Forward arguments: ``h`` ``(N, C)``, ``A``, ``rows`` ``(R,)`` place indices and a
    :class:`PlaceSegments`. Returns ``(R, C)`` and ``(B, C)``.
    """

    @staticmethod
    def forward(ctx, h, adjacency, rows, segments):
        crow, col, values = adjacency.crow_indices(), adjacency.col_indices(), adjacency.values()
        starts = crow.index_select(0, rows)
        lengths = crow.index_select(0, rows + 1) - starts
        width = int(lengths.max()) if len(rows) else 0
        offsets = th.arange(width, device=h.device)
        entries = starts.unsqueeze(1) + offsets  # (R, width), padded past each row's end
        present = offsets < lengths.unsqueeze(1)
        entries = entries.masked_fill(~present, 0)
        neighbours = col.index_select(0, entries.view(-1))
        weights = values.index_select(0, entries.view(-1)).to(h.dtype)
        weights = weights.masked_fill(~present.view(-1), 0.0).view(len(rows), width, 1)
        gathered = h.index_select(0, neighbours).view(len(rows), width, -1)
        row_values = (weights * gathered).sum(dim=1)
        row_sums = csr_matmul(adjacency, th.ones(len(h), 1, dtype=values.dtype, device=h.device))
        counts = segments.counts.clamp(min=1).index_select(0, segments.batch)
        mean_weights = row_sums.squeeze(1).to(h.dtype) / counts.to(h.dtype)
        ctx.segments, ctx.num_places = segments, len(h)
        ctx.save_for_backward(neighbours, weights, mean_weights)
        return row_values, segments.weighted_sum(mean_weights, h)

    @staticmethod
    def backward(ctx, grad_rows, grad_mean):
        neighbours, weights, mean_weights = ctx.saved_tensors
        grad = ctx.segments.spread(mean_weights, grad_mean)
        spread_rows = (weights * grad_rows.unsqueeze(1)).flatten(0, 1)
        grad.index_add_(0, neighbours, spread_rows)
        return grad, None, None, None
