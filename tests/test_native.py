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
import torch.nn.functional as F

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


def _problem(counts, width, depth, seed=0):
    """Layer 1's pre-activation, layer 2's GCN weights and layer 3's attention inputs."""
    gen = th.Generator().manual_seed(seed)
    counts_t = th.as_tensor(counts)
    batch = th.repeat_interleave(th.arange(len(counts)), counts_t)
    z1 = th.randn(len(batch), width, generator=gen)
    weight2 = th.randn(width, width, generator=gen) / width**0.5
    bias2 = 0.1 * th.randn(width, generator=gen)
    query_rows = th.randn(len(counts), depth, generator=gen)
    weight3 = th.randn(depth, width, generator=gen) / width**0.5
    att = th.randn(depth, generator=gen)
    inputs = [t.requires_grad_() for t in (z1, weight2, bias2, query_rows, weight3, att)]
    segments = PlaceSegments(batch, len(counts), counts_t)
    adjacency = _block_adjacency(counts, seed)
    # Each sample's first and last place, and place 0 for every sample as a padded
    # neighbour is (it may lie in another sample).
    ends = th.cumsum(counts_t, 0)
    nonempty = counts_t > 0
    rows = th.cat([(ends - counts_t)[nonempty], (ends - 1)[nonempty], th.zeros(3, dtype=th.long)])
    return batch, inputs, segments, adjacency, rows


def _by_pytorch(z1, weight2, bias2, query_rows, weight3, att, segments, slope, adjacency, rows):
    """What NativeGCNTail computes, by the package's PyTorch path."""
    spread = adjacency.to(z1.dtype) @ th.relu(z1)
    h2 = th.relu(F.linear(spread, weight2, bias2))
    return PlaceReadouts.apply(h2, query_rows, weight3, att, segments, slope, adjacency, rows)


def _by_autograd(batch, z1, weight2, bias2, query_rows, weight3, att, slope, adjacency, rows):
    """The plain formulas (dense A, PyTorch's autograd), for float64."""
    dense = adjacency.to_dense().to(z1.dtype)
    h2 = th.relu(F.linear(dense @ th.relu(z1), weight2, bias2))
    return _readouts_by_autograd(batch, h2, query_rows, weight3, att, slope, adjacency, rows)


def _outputs_and_grads(outputs, inputs, seed=3):
    gen = th.Generator().manual_seed(seed)
    upstream = [th.randn(o.shape, generator=gen).to(o.dtype) for o in outputs]
    grads = th.autograd.grad(outputs, inputs, upstream)
    return [o.detach() for o in outputs] + list(grads)


def _native(inputs, segments, adjacency, rows):
    return native.NativeGCNTail.apply(*inputs, segments, 0.2, adjacency, rows)


@needs_native
@pytest.mark.parametrize(
    "counts, width, depth",
    [([30, 1, 17, 44], 64, 64), ([5, 3, 9], 16, 32), ([1], 32, 16), ([200, 150], 64, 32)],
)
def test_native_matches_the_pytorch_path_and_autograd(counts, width, depth):
    batch, inputs, segments, adjacency, rows = _problem(counts, width, depth)
    got = _outputs_and_grads(_native(inputs, segments, adjacency, rows), inputs)
    pytorch = _outputs_and_grads(_by_pytorch(*inputs, segments, 0.2, adjacency, rows), inputs)
    inputs64 = [t.detach().double().requires_grad_() for t in inputs]
    want = _outputs_and_grads(_by_autograd(batch, *inputs64, 0.2, adjacency, rows), inputs64)
    assert len(got) == len(pytorch) == len(want) == 9
    for ours, theirs, reference in zip(got, pytorch, want, strict=True):
        # Both float32 paths round; the kernels may not round worse than PyTorch's. (Sums
        # over hundreds of places that cancel leave ~5e-4 of the largest entry to both.)
        scale = float(reference.abs().max()) or 1.0
        ours_error = float((ours.double() - reference).abs().max())
        pytorch_error = float((theirs.double() - reference).abs().max())
        assert ours_error <= 2 * pytorch_error + 1e-6 * scale


@needs_native
def test_a_sample_without_places_gets_zeros_and_finite_gradients():
    batch, inputs, segments, adjacency, rows = _problem([3, 0, 2], 16, 16)
    got = _outputs_and_grads(_native(inputs, segments, adjacency, rows), inputs)
    pooled, row_values, mean, *grads = got
    assert th.equal(pooled[1], th.zeros(16)) and th.equal(mean[1], th.zeros(16))
    assert all(bool(th.isfinite(g).all()) for g in grads)
    assert th.equal(grads[3][1], th.zeros(16))  # no place attended: no query gradient


@needs_native
def test_same_bits_on_one_thread_and_two():
    _, inputs, segments, adjacency, rows = _problem([40, 25, 31, 7, 60], 64, 64, seed=5)
    threads = th.get_num_threads()
    try:
        th.set_num_threads(2)
        two = _outputs_and_grads(_native(inputs, segments, adjacency, rows), inputs)
        th.set_num_threads(1)
        one = _outputs_and_grads(_native(inputs, segments, adjacency, rows), inputs)
    finally:
        th.set_num_threads(threads)
    # The kernels' own results: the outputs, z1's, the query's and att's gradients (the
    # weights' gradients are BLAS products, whose sums may be split by thread).
    for index in (0, 1, 2, 3, 6, 8):
        assert th.equal(one[index], two[index])


def test_what_the_kernels_do_not_take_goes_to_pytorch():
    _, inputs, _, adjacency, _ = _problem([4, 3], 32, 16)
    h, weight = inputs[0], inputs[4]
    assert native.usable(h, weight, adjacency) == native.available()
    assert not native.usable(h.double(), weight.double(), adjacency)
    assert not native.usable(h[:, :24], weight[:, :24], adjacency)  # width not a multiple of 16
    assert not native.usable(h, weight[:8], adjacency)  # depth not a multiple of 16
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


def test_a_stale_build_is_refused_with_a_warning():
    class Stale:  # a library built from an older _native.c: no version function
        def satgraph_native_cpu_ok(self):
            raise AssertionError("a stale build must not be used at all")

    with pytest.warns(RuntimeWarning, match="stale build.*pip install -e"):
        assert native._checked(Stale(), "old.so") is None

    class Older:
        def satgraph_native_version(self):
            return native._VERSION - 1

    with pytest.warns(RuntimeWarning, match="stale build"):
        assert native._checked(Older(), "old.so") is None


@needs_native
def test_minibatch_assembly_gives_the_pytorch_paths_tensors():
    from sb3_satgraph.policies import SATGraphNetwork
    from sb3_satgraph.policies.decode import DecodedRollout
    from tests.test_rollout_decode import _assert_same_graph
    from tests.test_rollout_decode import _observations as rollout_observations

    obs = rollout_observations(observation_channels=["belief_mass", "view_gain", "reach_gain"])
    rollout = DecodedRollout(obs, chunk=7)
    network = SATGraphNetwork(in_dim=obs["x"].shape[-1], abstract_input="pooled")
    terms = rollout.terms("key", network.observation_terms)
    for indices in (th.tensor([5, 5, 0, 39]), th.randperm(40)[:16], th.arange(40)):
        got = rollout.batch(indices, edges=False, terms=terms)
        with native.disabled():
            want = rollout.batch(indices, edges=False, terms=terms)
        _assert_same_graph(got, want, edges=False)
        assert (
            got.observation_terms.keys()
            == want.observation_terms.keys()
            == {
                "place_spread",
                "abstract_input",
            }
        )
        for name, value in want.observation_terms.items():
            assert th.equal(got.observation_terms[name], value), name
