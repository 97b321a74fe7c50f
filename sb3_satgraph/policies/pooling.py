"""Layer 3's readouts as autograd functions: the attention into the abstract node, and
the last GCN layer's rows at the robot's neighbours and its mean over the places.

**Attention.**
In layer 3 every place node of a sample attends into its abstract node. Written with
PyTorch's autograd, that is about twelve passes over place-sized ``(N, 64)`` tensors forward
and twenty backward: gathers of the query rows, a ``(N, 64)`` product of the weights with
the keys, a scatter softmax, a scatter sum, and each one's backward. It is the largest
share of an SGD update after the matrix products (``benchmarks/profile_policy.py``).
:class:`PlaceReadouts` computes the same function with fewer passes:

* the message ``sum_j alpha_j (W p_j + b)`` equals ``W (sum_j alpha_j p_j) + b`` because
  the weights of a sample sum to 1, so the keys' transform is needed only inside the
  scores and the weighted sum runs on the ``p_j`` (the caller applies ``W`` to ``B`` rows);
* a sample's places are one contiguous run of rows (the decoder numbers them so), so the
  sums over a sample are products with a ``(B, N)`` CSR matrix of one entry per place, and
  the spreading of a sample's row back to its places is the transposed matrix: one pass
  each, against a multiply and a scatter;
* the backward is written by hand from the saved activations, and the score gradient
  ``p_j . g_b`` is a sampled matrix product (only the ``N`` entries that exist).

Only one attention head is fused.

**GCN readout.** Only ``A h`` at the robot's 4 neighbours and its mean over each sample's
places are read from layer 3's GCN. Both are linear in ``h`` with known coefficients: the
neighbours' rows of ``A`` (at most 5 entries each) and, since ``A`` is symmetric,
``mean_i (A h)_i = sum_j (rowsum(A)_j / n) h_j``. They are computed from ``h`` directly,
forward and backward, instead of forming ``A h`` at every place and scattering its
gradient back through a second sparse product.

**Both at once.** :class:`PlaceReadouts` computes the attention and the GCN readout in one
autograd function, so that their backward writes one place-sized gradient instead of two
that autograd then adds.

**Native kernels.** Where :func:`~sb3_satgraph.policies.native.unusable_reason` is None,
the same functions run as the ``torch.library`` ops of
:mod:`~sb3_satgraph.policies.native`: acting calls ``satgraph::readouts``
(:func:`place_readouts` without gradients) and training ``satgraph::gcn_tail``
(:func:`gcn_tail_readouts`, which also takes layer 2's GCN).

``tests/test_pooling.py`` checks the function and its gradients against PyTorch's
autograd in double precision.
"""

from __future__ import annotations

import torch as th
import torch.nn.functional as F

from sb3_satgraph.policies import native
from sb3_satgraph.policies.sparse import csr_matmul, csr_tensor


class PlaceSegments:
    """Which sample each place row belongs to, as the CSR layouts the pooling needs.

    Parameters
    ----------
    batch : torch.Tensor
        ``(N,)`` sample of each place, non-decreasing (each sample's places contiguous).
    num_graphs : int
        Number of samples ``B``.
    counts : torch.Tensor, optional
        ``(B,)`` places per sample, when the caller built ``batch`` from them (then
        ``batch`` is sorted by construction and is not checked).
    """

    def __init__(self, batch: th.Tensor, num_graphs: int, counts: th.Tensor | None = None) -> None:
        if counts is None:
            if len(batch) > 1 and not bool((batch[1:] >= batch[:-1]).all()):
                raise ValueError("batch must be sorted: every sample's places contiguous")
            counts = th.bincount(batch, minlength=num_graphs)
        num_places = len(batch)
        self.batch = batch
        self.num_graphs = num_graphs
        self.counts = counts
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
        if rows.requires_grad and th.is_grad_enabled():
            sums = _SegmentSum.apply(rows, self)
        else:  # acting: an autograd function costs tens of microseconds even then
            sums = self.sum(rows)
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


def _attention_weights(places, query_rows, weight, att, segments, slope):
    """GATv2's one-head scores into each sample's abstract node, and their softmax.

    ``query_rows`` ``(B, D)`` already holds ``W_r q_b + b_r + b_l``. Returns the activated
    ``leaky_relu(W p_j + query_rows[b_j])`` ``(N, D)`` and the weights ``alpha`` ``(N,)``.
    """
    activated = query_rows.index_select(0, segments.batch).addmm_(places, weight.t())
    activated = F.leaky_relu(activated, slope, inplace=True)
    return activated, segments.softmax(activated @ att)


def _readout_coefficients(h, adjacency, rows, segments):
    """The coefficients of ``(A h)`` at ``rows`` and of ``mean_i (A h)_i`` in ``h``.

    Returns the columns ``(R * width,)`` and values ``(R, width, 1)`` of ``A``'s rows
    ``rows`` (padded with weight 0 past each row's end), and the mean's weight of each
    place, ``rowsum(A)_j / n_b`` (``A`` is symmetric, so ``sum_i (A h)_i = sum_j
    rowsum(A)_j h_j``).
    """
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
    row_sums = csr_matmul(adjacency, th.ones(len(h), 1, dtype=values.dtype, device=h.device))
    counts = segments.counts.clamp(min=1).index_select(0, segments.batch)
    mean_weights = row_sums.squeeze(1).to(h.dtype) / counts.to(h.dtype)
    return neighbours, weights, mean_weights


class PlaceReadouts(th.autograd.Function):
    """Layer 3's two readouts of the place embeddings ``h``, forward and backward by hand.

    * ``sum_j alpha_j h_j`` per sample, ``alpha`` GATv2's one-head attention weights
      ``softmax_j(att . leaky_relu(W h_j + query_rows[b_j]))`` over the sample's places;
    * ``(A h)`` at ``rows`` (the robot's neighbours) and ``mean_i (A h)_i`` per sample.

    Both read the same ``h``. The forward forms the attention's and the mean's per-sample
    sums in one ``(2B, N)`` CSR product, so ``h`` is read once. The backward writes a single
    place-sized gradient: one ``(N, 2B)`` spread of both per-sample gradients, then the
    keys' transform added in place, then the neighbours' rows. Two separate functions
    would each write their own gradient and autograd would add them.

    Forward arguments: ``h`` ``(N, C)``, ``query_rows`` ``(B, D)``, ``weight`` ``(D, C)``
    (the keys' ``lin_l.weight``), ``att`` ``(D,)``, a :class:`PlaceSegments`, the leaky-ReLU
    slope, the symmetric block-diagonal CSR ``A`` and ``rows`` ``(R,)``. Returns the
    attention-pooled ``(B, C)``, the rows ``(R, C)`` and the mean ``(B, C)``.
    """

    @staticmethod
    def forward(ctx, h, query_rows, weight, att, segments, slope, adjacency, rows):
        num_places, num_graphs = len(h), segments.num_graphs
        activated, alpha = _attention_weights(h, query_rows, weight, att, segments, slope)
        neighbours, weights, mean_weights = _readout_coefficients(h, adjacency, rows, segments)
        row_values = (weights * h.index_select(0, neighbours).view(*weights.shape[:2], -1)).sum(1)
        stacked = csr_tensor(
            th.cat([segments.ptr[:-1], segments.ptr + num_places]),
            th.cat([segments.rows, segments.rows]),
            th.cat([alpha, mean_weights]),
            (2 * num_graphs, num_places),
        )
        sums = csr_matmul(stacked, h)
        ctx.segments, ctx.slope = segments, slope
        ctx.save_for_backward(h, weight, att, activated, alpha, neighbours, weights, mean_weights)
        return sums[:num_graphs], row_values, sums[num_graphs:]

    @staticmethod
    def backward(ctx, grad_pooled, grad_rows, grad_mean):
        h, weight, att, activated, alpha, neighbours, weights, mean_weights = ctx.saved_tensors
        segments = ctx.segments
        batch, num_graphs, num_places = segments.batch, segments.num_graphs, len(h)
        grad_pooled = grad_pooled.contiguous()
        # d pooled_b / d alpha_j = h_j . g_b: only the N (place, own sample) entries of H G^T.
        pattern = segments._spread_matrix(alpha)
        grad_alpha = th.sparse.sampled_addmm(pattern, h, grad_pooled.t(), beta=0.0).values()
        # Softmax backward: alpha_j (grad_alpha_j - sum_k alpha_k grad_alpha_k).
        expected = segments.sum(alpha * grad_alpha)
        grad_scores = alpha * (grad_alpha - expected.index_select(0, batch))
        grad_activated = th.ops.aten.leaky_relu_backward(
            grad_scores.unsqueeze(1) * att, activated, ctx.slope, True
        )
        # Row j of the spread holds alpha_j at column b_j and mean_weights_j at B + b_j.
        spread = csr_tensor(
            th.arange(0, 2 * num_places + 1, 2, device=batch.device),
            th.stack([batch, batch + num_graphs], dim=1).view(-1),
            th.stack([alpha, mean_weights], dim=1).view(-1),
            (num_places, 2 * num_graphs),
        )
        grad_h = csr_matmul(spread, th.cat([grad_pooled, grad_mean]))
        grad_h.addmm_(grad_activated, weight)
        grad_h.index_add_(0, neighbours, (weights * grad_rows.unsqueeze(1)).flatten(0, 1))
        return (
            grad_h,
            segments.sum(grad_activated),
            grad_activated.t() @ h,
            activated.t() @ grad_scores,
            None,
            None,
            None,
            None,
        )


def apply_linear(layer, x: th.Tensor) -> th.Tensor:
    """``layer(x)`` for a linear layer (``torch.nn.Linear`` or PyG's ``Linear``), by
    ``F.linear`` on its parameters. A module call costs a few microseconds of Python; a
    decision runs about twenty of these small layers."""
    return F.linear(x, layer.weight, layer.bias)


def _score_inputs(gat, query: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """``query_rows``, ``weight`` and ``att`` of :func:`_attention_weights` from a
    ``GATv2Conv``; ``query_rows = W_r q + b_r + b_l`` is all of a score that depends on the
    sample alone."""
    query_rows = apply_linear(gat.lin_r, query)
    if gat.lin_l.bias is not None:
        query_rows = query_rows + gat.lin_l.bias
    return query_rows, gat.lin_l.weight, gat.att.view(-1)


def _messages(gat, pooled: th.Tensor, segments: PlaceSegments) -> th.Tensor:
    """``sum_j alpha_j (W h_j + b) = W (sum_j alpha_j h_j) + b`` (the weights sum to 1)."""
    messages = F.linear(pooled, gat.lin_l.weight, gat.lin_l.bias)
    # A sample without places receives no message (PyG's sum over no edges is 0).
    return messages * (segments.counts > 0).unsqueeze(1).to(messages.dtype)


def place_readouts(
    gat,
    places: th.Tensor,
    query: th.Tensor,
    adjacency: th.Tensor,
    rows: th.Tensor,
    segments: PlaceSegments,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """Layer 3's readouts: :class:`PlaceReadouts`, or without gradients, where
    :func:`~sb3_satgraph.policies.native.usable`, the op ``satgraph::readouts``
    (:func:`~sb3_satgraph.policies.native.readouts`), which computes the same forward.

    Returns the messages ``(B, D)`` of a one-head bipartite ``GATv2Conv`` from every place
    to its sample's abstract node (before the residual and the bias), ``(A h)`` at ``rows``
    and ``mean_i (A h)_i`` per sample.

    Parameters
    ----------
    gat : torch_geometric.nn.GATv2Conv
        One head, ``share_weights=False``, no edge features.
    places : torch.Tensor
        ``(N, C)`` place embeddings ``h``, each sample's rows contiguous.
    query : torch.Tensor
        ``(B, C_q)`` abstract-node embeddings.
    adjacency : torch.Tensor
        The symmetric, block-diagonal normalised GCN operator ``A`` (CSR).
    rows : torch.Tensor
        ``(R,)`` place indices whose ``A h`` rows are wanted.
    segments : PlaceSegments
        The places' samples.
    """
    inputs = (places, *_score_inputs(gat, query), segments, gat.negative_slope, adjacency, rows)
    gradients = th.is_grad_enabled() and any(t.requires_grad for t in inputs[:4])
    if gradients or not native.usable(places, gat.lin_l.weight, adjacency):
        pooled, row_values, mean = PlaceReadouts.apply(*inputs)
    else:  # acting: the kernels' forward, with no autograd function around it
        pooled, row_values, mean = native.readouts(*inputs)
    return _messages(gat, pooled, segments), row_values, mean


def gcn_tail_readouts(
    gcn,
    gat,
    z1: th.Tensor,
    query: th.Tensor,
    adjacency: th.Tensor,
    rows: th.Tensor,
    segments: PlaceSegments,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """:func:`place_readouts` of ``h2 = relu(gcn(relu(z1)))``, from the pre-activation
    ``z1`` of the layer before ``gcn``, with gradients, by the op ``satgraph::gcn_tail``
    (:func:`~sb3_satgraph.policies.native.gcn_tail`; check
    :func:`~sb3_satgraph.policies.native.unusable_reason` first). ``gcn`` is the
    ``GCNConv`` of the layer before the last, ``gat`` the last layer's one-head
    ``GATv2Conv``; ``query`` the abstract embeddings before the last layer."""
    weight = gcn.lin.weight
    bias = gcn.bias if gcn.bias is not None else weight.new_zeros(len(weight))
    pooled, row_values, mean = native.gcn_tail(
        z1, weight, bias, *_score_inputs(gat, query), segments, gat.negative_slope, adjacency, rows
    )
    return _messages(gat, pooled, segments), row_values, mean


def place_attention_pool(gat, places: th.Tensor, query: th.Tensor, segments: PlaceSegments):
    """The messages of :func:`place_readouts` alone, without gradients (acting needs
    nothing else)."""
    if th.is_grad_enabled() and places.requires_grad:
        raise ValueError("place_attention_pool takes no gradients; use place_readouts")
    _, alpha = _attention_weights(places, *_score_inputs(gat, query), segments, gat.negative_slope)
    return _messages(gat, segments.weighted_sum(alpha, places), segments)
