"""Layer 3's readouts as one autograd function (``policies/pooling.py``).

The attention into the abstract node and the GCN readout (rows of ``A h`` and its mean),
forward and hand-written backward, are compared with PyTorch's autograd through the
plain formulas, with a dense ``A`` and with PyG's ``GATv2Conv``, in double precision.
"""

from __future__ import annotations

import pytest
import torch as th
import torch.nn.functional as F
from torch_geometric.nn import GATv2Conv

from sb3_satgraph.policies.pooling import (
    PlaceReadouts,
    PlaceSegments,
    place_attention_pool,
    place_readouts,
)


def _block_adjacency(counts, seed=0):
    """A symmetric GCN operator of random graphs, one block per sample, as decoded."""
    from sb3_satgraph.policies.sparse import gcn_adjacency

    gen = th.Generator().manual_seed(seed)
    edges, offset = [], 0
    for n in counts:
        pairs = th.combinations(th.arange(n), 2)
        pairs = pairs[th.rand(len(pairs), generator=gen) < 0.5] + offset
        edges.append(th.cat([pairs, pairs.flip(1)]))
        offset += n
    edge_index = th.cat(edges).t()
    edge_index = edge_index[:, th.argsort(edge_index[0], stable=True)]
    return gcn_adjacency(edge_index, offset)


def _problem(counts, dim=5, seed=0):
    gen = th.Generator().manual_seed(seed)
    counts = th.as_tensor(counts)
    batch = th.repeat_interleave(th.arange(len(counts)), counts)
    places = th.randn(len(batch), dim, generator=gen, dtype=th.float64, requires_grad=True)
    query_rows = th.randn(len(counts), 4, generator=gen, dtype=th.float64, requires_grad=True)
    weight = th.randn(4, dim, generator=gen, dtype=th.float64, requires_grad=True)
    att = th.randn(4, generator=gen, dtype=th.float64, requires_grad=True)
    return batch, places, query_rows, weight, att


def _by_autograd(batch, places, query_rows, weight, att, slope):
    scores = F.leaky_relu(places @ weight.t() + query_rows[batch], slope) @ att
    pooled = []
    for b in range(len(query_rows)):
        rows = batch == b
        alpha = th.softmax(scores[rows], dim=0)
        pooled.append((alpha.unsqueeze(1) * places[rows]).sum(0))
    return th.stack(pooled)


def _readouts_by_autograd(batch, h, query_rows, weight, att, slope, adjacency, rows):
    spread = adjacency.to_dense().to(h.dtype) @ h
    mean = th.stack([spread[batch == b].mean(0) for b in range(len(query_rows))])
    return _by_autograd(batch, h, query_rows, weight, att, slope), spread[rows], mean


def _rows(counts):
    # Every sample's first and last place, and a repeated row, as padded neighbours are.
    ends = th.cumsum(th.as_tensor(counts), 0)
    return th.cat([ends - th.as_tensor(counts), ends - 1, ends[:1] - 1])


@pytest.mark.parametrize("counts", [[3, 1, 4], [1], [6, 2, 2, 5]])
def test_forward_and_gradients_match_autograd(counts):
    batch, *inputs = _problem(counts)
    segments = PlaceSegments(batch, len(counts))
    adjacency, rows = _block_adjacency(counts), _rows(counts)
    fused = PlaceReadouts.apply(*inputs, segments, 0.2, adjacency, rows)
    plain = _readouts_by_autograd(batch, *inputs, 0.2, adjacency, rows)
    for got, want in zip(fused, plain, strict=True):
        th.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)  # A is float32
    upstream = [th.randn_like(t) for t in plain]
    grads_fused = th.autograd.grad(fused, inputs, upstream)
    grads_plain = th.autograd.grad(plain, inputs, upstream)
    for got, want in zip(grads_fused, grads_plain, strict=True):
        th.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)


def test_gradcheck():
    counts = [3, 2, 4]
    batch, *inputs = _problem(counts, dim=3, seed=1)
    segments = PlaceSegments(batch, 3)
    adjacency, rows = _block_adjacency(counts, seed=1), _rows(counts)
    assert th.autograd.gradcheck(
        lambda p, q, w, a: PlaceReadouts.apply(p, q, w, a, segments, 0.2, adjacency, rows),
        inputs,
    )


def test_messages_equal_pyg_gatv2():
    th.manual_seed(0)
    gat = GATv2Conv((6, 5), 7, heads=1, add_self_loops=False, residual=True).double()
    counts = [4, 1, 3]
    batch = th.repeat_interleave(th.arange(3), th.tensor(counts))
    places = th.randn(len(batch), 6, dtype=th.float64, requires_grad=True)
    query = th.randn(3, 5, dtype=th.float64)
    edge_index = th.stack([th.arange(len(batch)), batch])
    want = gat((places, query), edge_index)
    segments = PlaceSegments(batch, 3)
    trained, _, _ = place_readouts(
        gat, places, query, _block_adjacency(counts), _rows(counts), segments
    )
    with th.no_grad():
        acting = place_attention_pool(gat, places, query, segments)
    for messages in (trained, acting):
        got = messages + gat.res(query) + gat.bias
        th.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


def test_a_sample_without_places_gets_no_message():
    gat = GATv2Conv((3, 3), 4, heads=1, add_self_loops=False).double()
    counts = [2, 0, 1]  # sample 1 has no places
    batch = th.tensor([0, 0, 2])
    places = th.randn(3, 3, dtype=th.float64, requires_grad=True)
    query = th.randn(3, 3, dtype=th.float64)
    segments = PlaceSegments(batch, 3)
    trained, rows, mean = place_readouts(
        gat, places, query, _block_adjacency(counts), th.tensor([0, 2]), segments
    )
    with th.no_grad():
        acting = place_attention_pool(gat, places, query, segments)
    for messages in (trained, acting):
        assert th.equal(messages[1], th.zeros(4, dtype=th.float64))
        assert th.isfinite(messages).all()
    assert th.equal(mean[1], th.zeros(3, dtype=th.float64))
    (grad,) = th.autograd.grad(trained.sum() + rows.sum() + mean.sum(), places)
    assert th.isfinite(grad).all()


def test_segment_mean_and_its_gradient():
    counts = th.tensor([2, 3])
    batch = th.repeat_interleave(th.arange(2), counts)
    rows = th.randn(5, 4, dtype=th.float64, requires_grad=True)
    segments = PlaceSegments(batch, 2)
    th.testing.assert_close(segments.mean(rows), th.stack([rows[:2].mean(0), rows[2:].mean(0)]))
    assert th.autograd.gradcheck(segments.mean, (rows,))


def test_unsorted_batch_is_refused():
    with pytest.raises(ValueError, match="batch must be sorted"):
        PlaceSegments(th.tensor([0, 1, 0]), 2)
