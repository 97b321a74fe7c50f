"""The native readout kernels (``policies/_native.c`` through ``policies/native.py``).

They must compute what :class:`~sb3_satgraph.policies.pooling.PlaceReadouts` computes,
forward and backward, up to float32 rounding; give the same bits for any thread count; and
step aside (the PyTorch path) for what they do not take.
"""

from __future__ import annotations

import os
import platform

import pytest
import torch as th

from sb3_satgraph.policies import native
from sb3_satgraph.policies.pooling import PlaceReadouts, PlaceSegments
from sb3_satgraph.pretrained import available_models, load_pretrained
from tests.test_fast_path import _observations
from tests.test_pooling import _block_adjacency, _readouts_by_autograd

needs_native = pytest.mark.skipif(not native.available(), reason="native kernels not built")


def test_the_kernels_are_built_where_they_can_be():
    # A broken build would otherwise pass every other test here by skipping them.
    if os.environ.get("SATGRAPH_NATIVE") == "0" or os.environ.get("SATGRAPH_ALLOW_NO_NATIVE"):
        pytest.skip("native kernels switched off")
    if platform.system() != "Linux" or platform.machine() != "x86_64":
        pytest.skip("the kernels are built for x86-64 Linux")
    cpu = open("/proc/cpuinfo").read()
    if " avx2" not in cpu or " fma" not in cpu:
        pytest.skip("this CPU lacks AVX2 or FMA")
    assert native.available()


def _problem(counts, width, depth, seed=0, dtype=th.float32):
    gen = th.Generator().manual_seed(seed)
    counts_t = th.as_tensor(counts)
    batch = th.repeat_interleave(th.arange(len(counts)), counts_t)
    h = th.randn(len(batch), width, generator=gen, dtype=dtype)
    query_rows = th.randn(len(counts), depth, generator=gen, dtype=dtype)
    weight = th.randn(depth, width, generator=gen, dtype=dtype) / width**0.5
    att = th.randn(depth, generator=gen, dtype=dtype)
    inputs = [t.requires_grad_() for t in (h, query_rows, weight, att)]
    segments = PlaceSegments(batch, len(counts), counts_t)
    adjacency = _block_adjacency(counts, seed)
    # Each sample's first and last place, and place 0 for every sample as a padded
    # neighbour is (it may lie in another sample).
    ends = th.cumsum(counts_t, 0)
    nonempty = counts_t > 0
    rows = th.cat([(ends - counts_t)[nonempty], (ends - 1)[nonempty], th.zeros(3, dtype=th.long)])
    return batch, inputs, segments, adjacency, rows


def _outputs_and_grads(function, inputs, segments, adjacency, rows, seed=3):
    outputs = function.apply(*inputs, segments, 0.2, adjacency, rows)
    gen = th.Generator().manual_seed(seed)
    upstream = [th.randn(o.shape, generator=gen, dtype=o.dtype) for o in outputs]
    grads = th.autograd.grad(outputs, inputs, upstream)
    return [o.detach() for o in outputs], list(grads)


@needs_native
@pytest.mark.parametrize(
    "counts, width, depth",
    [([30, 1, 17, 44], 64, 64), ([5, 3, 9], 16, 8), ([1], 8, 24), ([200, 150], 64, 32)],
)
def test_native_matches_the_pytorch_path_and_autograd(counts, width, depth):
    batch, inputs, segments, adjacency, rows = _problem(counts, width, depth)
    got = _outputs_and_grads(native.NativePlaceReadouts, inputs, segments, adjacency, rows)
    torch_path = _outputs_and_grads(PlaceReadouts, inputs, segments, adjacency, rows)
    # The plain formulas by autograd in float64: the reference both are held to.
    inputs64 = [t.detach().double().requires_grad_() for t in inputs]
    plain = _readouts_by_autograd(batch, *inputs64, 0.2, adjacency, rows)
    gen = th.Generator().manual_seed(3)
    upstream = [th.randn(o.shape, generator=gen, dtype=th.float32).double() for o in plain]
    reference = [[o.detach() for o in plain], list(th.autograd.grad(plain, inputs64, upstream))]
    for ours, theirs, want in zip(
        got[0] + got[1], torch_path[0] + torch_path[1], reference[0] + reference[1], strict=True
    ):
        scale = float(want.abs().max()) or 1.0
        assert float((ours.double() - want).abs().max()) <= 2e-5 * scale
        assert float((ours - theirs).abs().max()) <= 2e-5 * scale


@needs_native
def test_a_sample_without_places_gets_zeros_and_finite_gradients():
    batch, inputs, segments, adjacency, rows = _problem([3, 0, 2], 8, 8)
    (pooled, row_values, mean), grads = _outputs_and_grads(
        native.NativePlaceReadouts, inputs, segments, adjacency, rows
    )
    assert th.equal(pooled[1], th.zeros(8)) and th.equal(mean[1], th.zeros(8))
    assert all(bool(th.isfinite(g).all()) for g in grads)
    assert th.equal(grads[1][1], th.zeros(8))  # no place attended: no query gradient


@needs_native
def test_same_bits_on_one_thread_and_two():
    _, inputs, segments, adjacency, rows = _problem([40, 25, 31, 7, 60], 64, 64, seed=5)
    threads = th.get_num_threads()
    try:
        th.set_num_threads(2)
        two = _outputs_and_grads(native.NativePlaceReadouts, inputs, segments, adjacency, rows)
        th.set_num_threads(1)
        one = _outputs_and_grads(native.NativePlaceReadouts, inputs, segments, adjacency, rows)
    finally:
        th.set_num_threads(threads)
    # Not the BLAS products of the backward (h's and W's gradients): only the kernels' own.
    for a, b in zip(one[0] + one[1][1:2] + one[1][3:], two[0] + two[1][1:2] + two[1][3:]):
        assert th.equal(a, b)


def test_what_the_kernels_do_not_take_goes_to_pytorch():
    _, inputs, _, adjacency, _ = _problem([4, 3], 16, 8)
    h, _, weight, _ = inputs
    assert not native.usable(h.double(), weight.double(), adjacency)
    assert not native.usable(h[:, :12], weight[:, :12], adjacency)  # width not a multiple of 8
    assert not native.usable(h, weight[:6], adjacency)  # depth not a multiple of 8
    with native.disabled():
        assert not native.available()
        assert not native.usable(h, weight, adjacency)


@needs_native
def test_the_network_gives_the_same_logits_values_and_gradients_either_way():
    policy = load_pretrained("hetero-sat").policy
    obs = _observations(available_models()["hetero-sat"], 15, "cluttered", n=16)

    def run():
        policy.set_training_mode(True)
        policy.optimizer.zero_grad()
        values, log_prob, entropy = policy.evaluate_actions(obs, th.zeros(len(obs["x"])))
        (values.sum() + log_prob.sum() + entropy.sum()).backward()
        grads = [p.grad.clone() for p in policy.parameters() if p.grad is not None]
        policy.set_training_mode(False)
        with th.no_grad():
            acting = policy.get_distribution(obs).distribution.logits
        return [values.detach(), log_prob.detach(), acting] + grads

    native_run = run()
    with native.disabled():
        torch_run = run()
    assert len(native_run) == len(torch_run) > 3
    largest_grad = max(float(g.abs().max()) for g in torch_run[3:])
    for index, (ours, theirs) in enumerate(zip(native_run, torch_run, strict=True)):
        scale = float(theirs.abs().max())
        if index >= 3:  # a gradient that cancels to rounding noise is held to the largest
            scale = max(scale, 1e-3 * largest_grad)
        assert float((ours - theirs).abs().max()) <= 1e-4 * scale
