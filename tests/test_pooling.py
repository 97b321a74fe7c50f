"""Layer 3's fused place -> abstract attention (``policies/pooling.py``).

Its forward and its hand-written backward are compared with PyTorch's autograd through
the plain formula (and with PyG's ``GATv2Conv``) in double precision.
"""

from __future__ import annotations

import pytest
import torch as th
import torch.nn.functional as F
from torch_geometric.nn import GATv2Conv

from sb3_satgraph.policies.pooling import (
    GCNReadout,
    PlaceAttentionPool,
    PlaceSegments,
    place_attention_pool,
)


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


@pytest.mark.parametrize("counts", [[3, 1, 4], [1], [6, 2, 2, 5]])
def test_forward_and_gradients_match_autograd(counts):
    batch, *inputs = _problem(counts)
    segments = PlaceSegments(batch, len(counts))
    fused = PlaceAttentionPool.apply(*inputs, segments, 0.2)
    plain = _by_autograd(batch, *inputs, 0.2)
    th.testing.assert_close(fused, plain, rtol=1e-10, atol=1e-12)
    upstream = th.randn_like(plain)
    grads_fused = th.autograd.grad(fused, inputs, upstream)
    grads_plain = th.autograd.grad(plain, inputs, upstream)
    for got, want in zip(grads_fused, grads_plain, strict=True):
        th.testing.assert_close(got, want, rtol=1e-9, atol=1e-11)


def test_gradcheck():
    batch, *inputs = _problem([3, 2, 4], dim=3, seed=1)
    segments = PlaceSegments(batch, 3)
    assert th.autograd.gradcheck(
        lambda p, q, w, a: PlaceAttentionPool.apply(p, q, w, a, segments, 0.2), inputs
    )


def test_messages_equal_pyg_gatv2():
    th.manual_seed(0)
    gat = GATv2Conv((6, 5), 7, heads=1, add_self_loops=False, residual=True).double()
    counts = th.tensor([4, 1, 3])
    batch = th.repeat_interleave(th.arange(3), counts)
    places = th.randn(len(batch), 6, dtype=th.float64)
    query = th.randn(3, 5, dtype=th.float64)
    edge_index = th.stack([th.arange(len(batch)), batch])
    want = gat((places, query), edge_index)
    messages = place_attention_pool(gat, places, query, PlaceSegments(batch, 3))
    got = messages + gat.res(query) + gat.bias
    th.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


def test_a_sample_without_places_gets_no_message():
    gat = GATv2Conv((3, 3), 4, heads=1, add_self_loops=False).double()
    batch = th.tensor([0, 0, 2])  # sample 1 has no places
    places = th.randn(3, 3, dtype=th.float64)
    query = th.randn(3, 3, dtype=th.float64)
    messages = place_attention_pool(gat, places, query, PlaceSegments(batch, 3))
    assert th.equal(messages[1], th.zeros(4, dtype=th.float64))
    assert th.isfinite(messages).all()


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


def test_gcn_readout_matches_the_full_product():
    counts = [4, 1, 5]
    batch = th.repeat_interleave(th.arange(3), th.tensor(counts))
    adjacency = _block_adjacency(counts)
    dense = adjacency.to_dense().double()
    h = th.randn(10, 3, dtype=th.float64, requires_grad=True)
    rows = th.tensor([0, 3, 4, 9, 6, 6])  # repeated rows, as padded neighbours are
    segments = PlaceSegments(batch, 3)
    got_rows, got_mean = GCNReadout.apply(h, adjacency, rows, segments)
    spread = dense @ h
    want_mean = th.stack([spread[batch == b].mean(0) for b in range(3)])
    th.testing.assert_close(got_rows, spread[rows], rtol=1e-6, atol=1e-7)
    th.testing.assert_close(got_mean, want_mean, rtol=1e-6, atol=1e-7)
    upstream = th.randn_like(got_rows), th.randn_like(got_mean)
    (got,) = th.autograd.grad((got_rows, got_mean), h, upstream)
    (want,) = th.autograd.grad((spread[rows], want_mean), h, upstream)
    th.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)
