"""The native kernels (``policies/_native.c``) and their ops (``policies/native.py``).

They must compute what :class:`~sb3_satgraph.policies.pooling.PlaceReadouts` computes,
forward and backward, up to float32 rounding, for every width they accept; give the same
bits for any thread count; be registered correctly as ``torch.library`` ops (``opcheck``);
refuse a library whose declared signatures differ from native.py's; and say why they do
not take what they do not take.
"""

from __future__ import annotations

import ctypes
import os
import platform
import re
from pathlib import Path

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
    """What satgraph::gcn_tail computes, by the package's PyTorch path."""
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
    return native.gcn_tail(*inputs, segments, 0.2, adjacency, rows)


@needs_native
@pytest.mark.parametrize(
    "counts, width, depth",
    [
        ([30, 1, 17, 44], 64, 64),
        ([5, 3, 9], 16, 32),
        ([1], 32, 16),
        ([200, 150], 64, 32),
        # Every width a multiple of 8: 8-column tails of the matrix product, 32-column
        # blocks of the passes with 8, 16 or 24 left.
        ([7, 12], 8, 8),
        ([9, 4, 13], 24, 40),
        ([20, 6], 48, 48),
        ([11, 30], 128, 128),
        ([6, 5], 56, 120),
    ],
)
def test_native_matches_the_pytorch_path_and_autograd(counts, width, depth):
    batch, inputs, segments, adjacency, rows = _problem(counts, width, depth)
    got = _outputs_and_grads(_native(inputs, segments, adjacency, rows), inputs)
    pytorch = _outputs_and_grads(_by_pytorch(*inputs, segments, 0.2, adjacency, rows), inputs)
    inputs64 = [t.detach().double().requires_grad_() for t in inputs]
    want = _outputs_and_grads(_by_autograd(batch, *inputs64, 0.2, adjacency, rows), inputs64)
    assert len(got) == len(pytorch) == len(want) == 9
    for index, (ours, theirs, reference) in enumerate(zip(got, pytorch, want, strict=True)):
        # Both float32 paths round; the kernels may not round worse than PyTorch's, up to
        # float32's rounding of the sums they order otherwise (per sample, then over the
        # samples): the quantities here are O(1), and sums over hundreds of places that
        # cancel leave ~5e-4 of the largest entry to both.
        scale = max(float(reference.abs().max()), 1.0)
        ours_error = float((ours.double() - reference).abs().max())
        pytorch_error = float((theirs.double() - reference).abs().max())
        assert ours_error <= 2 * pytorch_error + 2e-6 * scale, (index, ours_error, pytorch_error)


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
    assert not native.usable(h[:, :12], weight[:, :12], adjacency)  # not a multiple of 8
    assert not native.usable(h, weight[:12], adjacency)
    assert not native.usable(h, weight, adjacency, heads=2)
    with native.disabled():
        assert not native.available()
        assert not native.usable(h, weight, adjacency)


@needs_native
def test_unusable_reason_names_the_first_thing_the_kernels_do_not_take():
    _, inputs, _, adjacency, _ = _problem([4, 3], 32, 16)
    h, weight = inputs[0], inputs[4]
    reason = native.unusable_reason
    for width in (8, 16, 24, 32, 48, 64, 128):
        assert reason(th.zeros(7, width), th.zeros(width, width), adjacency) is None
    assert reason(h[:, :12], weight, adjacency) == (
        "the place rows' width 12 is not a multiple of 8"
    )
    assert reason(h, weight[:12], adjacency) == "the attention width 12 is not a multiple of 8"
    assert reason(h, weight[:, :4], adjacency) == (
        "the attention's input width 4 is not a multiple of 8"
    )
    assert reason(h, weight, adjacency, heads=2) == (
        "the attention has 2 heads; the native kernels fuse one"
    )
    assert (
        reason(h.double(), weight, adjacency)
        == "h is torch.float64; the native kernels take float32"
    )
    assert "sparse_csr" in reason(h, weight, adjacency.to_sparse_coo())
    with native.disabled():
        assert "switched off" in reason(h, weight, adjacency)
    for reasons in (reason(h[:, :12], weight, adjacency), reason(h, weight, adjacency, 3)):
        assert "\n" not in reasons


def test_unusable_reason_says_the_extension_is_not_built(monkeypatch):
    _, inputs, _, adjacency, _ = _problem([4, 3], 32, 16)
    monkeypatch.setattr(native, "_LIBRARY", None)
    monkeypatch.setattr(
        native, "_LOAD_PROBLEM", "the extension sb3_satgraph.policies._native is not built"
    )
    assert native.unusable_reason(inputs[0], inputs[4], adjacency) == (
        "the extension sb3_satgraph.policies._native is not built"
    )
    assert not native.available()


@needs_native
@pytest.mark.parametrize("hidden_dim", [8, 24, 48, 128])
def test_the_network_takes_the_kernels_at_every_width_and_gives_the_pytorch_paths_result(
    hidden_dim,
):
    """Through the callers (``SATGraphNetwork.forward``): training (``satgraph::gcn_tail``)
    and acting (``satgraph::readouts``) with the kernels against the PyTorch path."""
    from sb3_satgraph.policies import SATGraphNetwork, decode_observation

    th.manual_seed(hidden_dim)
    meta = {"task": "sat", "observation_channels": ["belief_mass", "view_gain"]}
    obs = _observations(meta, 11, "cluttered", n=6)
    network = SATGraphNetwork("hetero", hidden_dim=hidden_dim, in_dim=8, abstract_input="pooled")

    def run():
        network.zero_grad()
        logits, latent = network(decode_observation(obs))
        loss = th.log_softmax(logits, -1)[:, 0].sum() + latent.square().sum()
        loss.backward()
        grads = [p.grad.clone() for p in network.parameters() if p.grad is not None]
        with th.no_grad():
            acting = network(decode_observation(obs))
        return [logits.detach(), latent.detach(), *acting, *grads]

    ours = run()
    with native.disabled():
        theirs = run()
    assert len(ours) == len(theirs) > 4
    for index, (a, b) in enumerate(zip(ours, theirs, strict=True)):
        scale = max(1.0, float(b.abs().max()))
        assert float((a - b).abs().max()) <= 1e-5 * scale, index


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
        library, reason = native._checked(Stale(), "old.so")
    assert library is None and "stale build" in reason

    class Older:
        def satgraph_native_version(self):
            return native._VERSION - 1

    with pytest.warns(RuntimeWarning, match="stale build"):
        assert native._checked(Older(), "old.so")[0] is None


_NATIVE_C = Path(native.__file__).with_name("_native.c")


def test_the_c_files_signature_strings_state_its_definitions_and_native_pys():
    """Each exported function's string in SIGNATURES is its parameter list's types, and
    native.py declares the same (the load refuses the library otherwise)."""
    source = _NATIVE_C.read_text()
    stated = dict(re.findall(r'\{"(satgraph_\w+)", "([^"]+)"\}', source))
    codes = {"float*": "F", "int64_t*": "L", "uint8_t*": "B", "int64_t": "I", "int": "i"}
    codes.update({"float": "f", "void": "v"})

    def code(parameter: str) -> str:
        kind = re.sub(r"\b(const|restrict)\b", "", parameter)
        return codes[re.sub(r"\w+\s*$", "", kind.strip()).replace(" ", "")]

    defined = {}
    for result, name, parameters in re.findall(
        r"^(void|int) (satgraph_\w+)\(([^)]*)\)\s*\{", source, re.M
    ):
        if parameters.strip() not in ("void", "const char *name"):
            defined[name] = codes[result] + ":" + "".join(map(code, parameters.split(",")))
    assert defined == stated
    assert {name: native._signature(d) for name, d in native._DECLARATIONS.items()} == stated


@needs_native
def test_a_declaration_that_differs_from_the_c_files_is_refused():
    from sb3_satgraph.policies import _native

    library = ctypes.CDLL(_native.__file__)  # its own function objects: _LIBRARY is untouched
    declarations = dict(native._DECLARATIONS)
    result, parameters = declarations["satgraph_matmul"]
    swapped = dict(parameters, num_rows=native._INT)  # int where the C file has int64_t
    declarations["satgraph_matmul"] = (result, swapped)
    with pytest.warns(RuntimeWarning, match="satgraph_matmul is declared v:FFFFiIIii .*FFFFIIIii"):
        kernels, reason = native._checked(library, _native.__file__, declarations)
    assert kernels is None and "satgraph_matmul" in reason
    missing = {**native._DECLARATIONS, "satgraph_gone": (native._VOID, {})}
    with pytest.warns(RuntimeWarning, match="satgraph_gone is declared v: .* but None"):
        assert native._checked(library, _native.__file__, missing)[0] is None
    assert native._checked(library, _native.__file__)[0] is not None


@needs_native
def test_a_kernel_call_names_every_argument_and_checks_its_tensors():
    matmul = native._LIBRARY.matmul
    x, weight_t, out = th.ones(6, 8), th.ones(8, 16), th.empty(6, 16)
    named = dict(x=x, weight_t=weight_t, bias=None, out=out, num_rows=6, inner=8, width=16, relu=0)
    matmul(**named)
    assert th.equal(out, th.full((6, 16), 8.0))
    with pytest.raises(TypeError, match="missing \\['relu'\\]"):
        matmul(**{k: v for k, v in named.items() if k != "relu"})
    with pytest.raises(TypeError, match="unknown \\['rows'\\]"):
        matmul(**named, rows=6)
    with pytest.raises(TypeError, match="x must be a torch.float32 tensor"):
        matmul(**{**named, "x": x.double()})
    with pytest.raises(TypeError, match="weight_t must be contiguous"):
        matmul(**{**named, "weight_t": th.ones(16, 8).t()})


def _readouts_args(counts, width, depth, seed=0):
    _, inputs, segments, adjacency, rows = _problem(counts, width, depth, seed)
    z1, weight2, bias2, query_rows, weight3, att = (t.detach() for t in inputs)
    # Copies: the CSR's index tensors are views of the sparse tensor (opcheck fakes them).
    parts = adjacency.crow_indices(), adjacency.col_indices(), adjacency.values()
    graph = (segments.ptr, *(part.clone() for part in parts))
    return (z1, weight2, bias2, query_rows, weight3, att), (*graph, rows)


@needs_native
@pytest.mark.parametrize("counts, width, depth", [([5, 3, 9], 16, 32), ([4, 0, 6], 24, 8)])
def test_opcheck_readouts_and_gcn_tail(counts, width, depth):
    (z1, weight2, bias2, query_rows, weight3, att), graph = _readouts_args(counts, width, depth)
    h = th.relu(z1)
    th.library.opcheck(th.ops.satgraph.readouts.default, (h, query_rows, weight3, att, *graph, 0.2))
    tail = [t.clone().requires_grad_() for t in (z1, weight2, bias2, query_rows, weight3, att)]
    th.library.opcheck(th.ops.satgraph.gcn_tail.default, (*tail, *graph, 0.2))
    outputs = th.ops.satgraph.gcn_tail(*(t.detach() for t in tail), *graph, 0.2)
    gen = th.Generator().manual_seed(1)
    grads = [th.randn(o.shape, generator=gen) for o in outputs[:3]]
    saved = (z1, outputs[3], weight2, outputs[4], weight3, att, *outputs[5:])
    for z1_grad in (True, False):
        th.library.opcheck(
            th.ops.satgraph.gcn_tail_backward.default,
            (*grads, *saved, *graph, 0.2, z1_grad),
        )


@needs_native
def test_the_ops_refuse_arguments_the_kernels_do_not_take():
    (z1, weight2, bias2, query_rows, weight3, att), graph = _readouts_args([5, 3], 16, 16)
    with pytest.raises(ValueError, match="not a multiple of 8"):
        th.ops.satgraph.readouts(z1[:, :12], query_rows, weight3[:, :12], att, *graph, 0.2)
    with pytest.raises(ValueError, match="rows out of range"):
        bad = (*graph[:4], th.tensor([0, 8]))
        th.ops.satgraph.readouts(z1, query_rows, weight3, att, *bad, 0.2)
    with pytest.raises(ValueError, match="the width 12 is not a multiple of 8"):
        narrow = (weight2[:12], bias2[:12], query_rows, weight3[:, :12], att)
        th.ops.satgraph.gcn_tail(z1, *narrow, *graph, 0.2)
    with pytest.raises(ValueError, match="column index"):
        bad = (graph[0], graph[1], graph[2].clone().fill_(8), *graph[3:])
        th.ops.satgraph.readouts(z1, query_rows, weight3, att, *bad, 0.2)
    with pytest.raises(ValueError, match="ptr must run"):
        bad = (graph[0].flip(0), *graph[1:])
        th.ops.satgraph.readouts(z1, query_rows, weight3, att, *bad, 0.2)
    with pytest.raises(ValueError, match="query_rows"):
        th.ops.satgraph.readouts(z1, query_rows[:1], weight3, att, *graph, 0.2)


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


@needs_native
def test_opcheck_assemble_and_its_count_check():
    from sb3_satgraph.policies.decode import DecodedRollout
    from tests.test_rollout_decode import _observations as rollout_observations

    rollout = DecodedRollout(rollout_observations(), chunk=7)
    arrays = rollout._native_arrays()
    indices = th.tensor([5, 5, 0, 39, 12])
    tables = [rollout.place_x, rollout.place_x[:, :2].double().contiguous()]
    num_places = int(arrays.counts.index_select(0, indices).sum())
    num_entries = int(arrays.sample_entries.index_select(0, indices).sum())
    fields = [getattr(arrays, f.name) for f in native.dataclasses.fields(arrays)]
    by_name = dict(zip([f.name for f in native.dataclasses.fields(arrays)], fields, strict=True))
    args = (
        indices,
        *(by_name[name] for name in ("counts", "place_ptr", "graph_of", "neighbors")),
        *(by_name[name] for name in ("has_neighbor", "graph_place_ptr", "crow", "cols")),
        by_name["values"],
        tables,
    )
    th.library.opcheck(th.ops.satgraph.assemble.default, (*args, num_places, num_entries))
    minibatch = native.assemble(arrays, indices, tables)
    assert len(minibatch.place_batch) == num_places and len(minibatch.cols) == num_entries
    assert th.equal(minibatch.rows[1], minibatch.rows[0][:, :2].double())
    with pytest.raises(ValueError, match="num_places or num_entries"):
        th.ops.satgraph.assemble(*args, num_places - 1, num_entries)
    with pytest.raises(ValueError, match="indices must lie"):
        th.ops.satgraph.assemble(th.tensor([0, len(arrays.counts)]), *args[1:], 1, 1)
