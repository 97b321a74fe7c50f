"""The observation channels' C kernels (``world/_kernels.c``, ``world/kernels.py``).

They must give the numpy path's numbers bit for bit (not merely close: greedy's ties and a
policy's observations must not depend on whether the extension is built), on single
graphs and on a batch's segmented axis, with ``p_detect`` 1 and below; refuse bad
arrays with an error naming them; and leave whole episodes unchanged.
"""

from __future__ import annotations

import os
import platform

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp
from scipy import special

import sb3_satgraph  # noqa: F401  (registers the envs)
from sb3_satgraph.baselines import GreedyAgent
from sb3_satgraph.envs import SATGraphVecEnv
from sb3_satgraph.envs.observation import ReachDiscount, reach_gains, segmented_reach_gains
from sb3_satgraph.world import kernels, model
from sb3_satgraph.world.segments import Segments

needs_kernels = pytest.mark.skipif(not kernels.available(), reason="C kernels not built")
CHANNELS = ("belief_mass", "view_gain", "reach_gain")


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal arrays, bit for bit, except the sign of a zero."""
    return a.shape == b.shape and np.array_equal(np.abs(a).view(np.int64), np.abs(b).view(np.int64))


def _beliefs(rng, rows: int, nodes: int, zero_rows: int = 1) -> np.ndarray:
    """Normalised beliefs: sparse ones, a one-hot, a spread one, and all-zero rows."""
    beliefs = np.zeros((rows, nodes))
    for row in range(rows - zero_rows):
        kind = row % 3
        if kind == 0:
            beliefs[row, rng.integers(nodes)] = 1.0
        else:
            support = rng.random(nodes) < (0.1 if kind == 1 else 0.9)
            support[rng.integers(nodes)] = True
            beliefs[row, support] = rng.random(support.sum())
            beliefs[row] /= beliefs[row].sum()
    return beliefs


def _views(rng, nodes: int, density: float = 0.05) -> sp.csr_matrix:
    view = sp.random(nodes, nodes, density=density, random_state=rng, format="csr")
    view = (view + sp.eye(nodes, format="csr")).astype(bool)
    return view.astype(np.float64).tocsr()


def test_the_kernels_are_built_where_they_can_be():
    # A broken build would otherwise pass every test below by skipping it.
    if os.environ.get("SATGRAPH_NATIVE") == "0" or os.environ.get("SATGRAPH_ALLOW_NO_NATIVE"):
        pytest.skip("native kernels switched off")
    if platform.system() != "Linux":
        pytest.skip("the kernels are built and tested on Linux")
    assert kernels.available(), kernels.LOAD_PROBLEM


@needs_kernels
@pytest.mark.parametrize("p_detect", [1.0, 0.7])
def test_expected_entropy_is_the_numpy_paths_bit_for_bit(p_detect):
    rng = np.random.default_rng(0)
    for nodes, rows in [(30, 4), (120, 9), (7, 1)]:
        beliefs, view = _beliefs(rng, rows, nodes), _views(rng, nodes)
        fast = model.expected_entropy_after_sensing(beliefs, view, p_detect)
        with kernels.disabled():
            slow = model.expected_entropy_after_sensing(beliefs, view, p_detect)
        assert _same_bits(fast, slow)
        assert (fast[:, -1] == 0).all()  # the all-zero row
    no_beliefs = np.zeros((0, 12))
    assert model.expected_entropy_after_sensing(no_beliefs, _views(rng, 12), p_detect).shape == (
        12,
        0,
    )


@needs_kernels
@pytest.mark.parametrize("p_detect", [1.0, 0.8])
def test_expected_entropy_on_a_segmented_axis_is_the_numpy_paths(p_detect):
    rng = np.random.default_rng(1)
    sizes = [25, 40, 13]
    segments = Segments(np.array(sizes))
    views = sp.block_diag([_views(rng, n) for n in sizes], format="csr")
    beliefs = np.concatenate([_beliefs(rng, 5, n, zero_rows=b) for b, n in enumerate(sizes)], 1)
    fast = model.expected_entropy_after_sensing(beliefs, views, p_detect, segments)
    with kernels.disabled():
        slow = model.expected_entropy_after_sensing(beliefs, views, p_detect, segments)
    assert _same_bits(fast, slow)
    # And the gains summed from it, as the batched world's view_gain.
    entropies = model.belief_entropy(beliefs, segments)
    fast = model.information_gains(beliefs, views, p_detect, entropies, segments)
    with kernels.disabled():
        slow = model.information_gains(beliefs, views, p_detect, entropies, segments)
    assert _same_bits(fast, slow)


@needs_kernels
def test_entropy_terms_and_fused_gains_are_the_numpy_paths():
    rng = np.random.default_rng(5)
    beliefs = _beliefs(rng, 6, 50)
    ends = np.array([[0.0, 1.0, 1e-300, 5e-324, 0.5]])  # 0, log(1), tiny, subnormal
    for probabilities in (beliefs, ends):
        expected = special.entr(probabilities) / np.log(2.0)
        assert _same_bits(kernels.entropy_terms(probabilities, np.log(2.0)), expected)
    with pytest.raises(ValueError, match="out must be as large as beliefs"):
        kernels._MODULE.entropy_terms(beliefs, 0.69, np.empty(3))
    # information_gains on one episode, fused into the kernel (gains_from), as greedy's.
    view = _views(rng, 50)
    for p_detect in (1.0, 0.6):
        fast = model.information_gains(beliefs, view, p_detect)
        with kernels.disabled():
            slow = model.information_gains(beliefs, view, p_detect)
        assert _same_bits(fast, slow)
        assert (fast >= -1e-12).all()  # normalised beliefs lose no information
    # The fused form is gains_from minus the expectation for every row, all-zero ones too.
    terms = special.entr(beliefs) / np.log(2.0)
    entropies, starts = terms.sum(axis=1)[None, :], np.zeros(1, np.int64)
    arguments = (view, beliefs, terms, entropies, starts, 0.6, np.log2(0.4), np.log(2.0))
    gains_from = rng.random((1, beliefs.shape[0]))
    fused = kernels.expected_entropy(*arguments, gains_from=gains_from)
    assert _same_bits(fused, gains_from - kernels.expected_entropy(*arguments))


@needs_kernels
@pytest.mark.parametrize("p_detect", [1.0, 0.8])
def test_the_batched_worlds_kept_gains_are_a_fresh_computation(p_detect):
    # The batch computes again only the gains of beliefs that changed (stale pairs); every
    # step, through target ticks, detections and a slot's reset, that must be the numbers
    # of a fresh computation, bit for bit.
    from sb3_satgraph.world.batch import BatchedWorld
    from sb3_satgraph.world.config import WorldConfig

    config = WorldConfig(task="sat", grid_size=11, num_targets=(2, 6), p_detect=p_detect, n_vel=3)
    batch = BatchedWorld(config, 5)
    batch.reset(list(range(5)))
    rng = np.random.default_rng(0)
    partial = 0
    for step in range(90):
        masks = batch.action_masks()
        batch.step((rng.random(masks.shape) * masks).argmax(1))
        if step in (30, 50):  # slots out of step: their target ticks fall apart
            batch.reset([99, 98], slots=[2, 4] if step == 30 else [2, 0])
        partial += int(batch._information is not None and not batch._stale.all())
        kept = batch.viewpoint_gains(config.w_search, config.w_track)
        fresh = model.viewpoint_gains(
            batch.fov_float,
            batch.search_entropy,
            batch.beliefs,
            batch.belief_entropies,
            config.p_detect,
            config.w_search,
            config.w_track,
            batch.segments,
        )
        assert _same_bits(kept, fresh), step
    assert partial > 45  # most steps reused some columns


def _graph(grid_size: int = 11, seed: int = 0):
    env = gym.make("SATGraph-v0", grid_size=grid_size, obstacles="cluttered", num_targets=2)
    env.reset(seed=seed)
    return env.unwrapped.world.graph


@needs_kernels
def test_reach_gains_are_the_numpy_paths_for_any_gains():
    rng = np.random.default_rng(2)
    graph = _graph()
    discount = ReachDiscount(graph.hop_distances)
    n = graph.num_nodes
    cases = [
        rng.random(n),
        np.where(rng.random(n) < 0.9, 0.0, rng.random(n)),  # most gains zero
        np.zeros(n),
        np.round(rng.random(n) * 3) / 3,  # ties
        np.eye(n)[rng.integers(n)],  # one gain, far from most nodes
        rng.random(n) - 0.5,  # negative gains: the kernel scans every node
    ]
    for gains in cases:
        fast = reach_gains(discount, gains)
        with kernels.disabled():
            slow = reach_gains(discount, gains)
        assert _same_bits(fast, slow)
    # The definition itself, from the hop counts.
    gains = cases[0]
    expected = (gains[None, :] / (1.0 + graph.hop_distances)).max(axis=1)
    np.testing.assert_allclose(reach_gains(discount, gains), expected, rtol=1e-15)


@needs_kernels
def test_segmented_reach_gains_are_each_graphs_own():
    rng = np.random.default_rng(3)
    graphs = [_graph(9, seed) for seed in range(3)]
    discounts = [ReachDiscount(g.hop_distances) for g in graphs]
    segments = Segments(np.array([g.num_nodes for g in graphs]))
    gains = rng.random(segments.total)
    fast = segmented_reach_gains(discounts, gains, segments)
    each = [reach_gains(d, g) for d, g in zip(discounts, segments.split(gains), strict=True)]
    with kernels.disabled():
        slow = segmented_reach_gains(discounts, gains, segments)
    assert _same_bits(fast, np.concatenate(each)) and _same_bits(fast, slow)


def _scipy_hops(graph) -> np.ndarray:
    from scipy.sparse.csgraph import shortest_path

    hops = shortest_path(graph.adjacency, method="D", unweighted=True)
    return np.where(np.isfinite(hops), hops, -1).astype(np.int64)


@needs_kernels
@pytest.mark.parametrize(
    "options",
    [
        dict(grid_size=11, obstacles="cluttered"),
        dict(graph="prm", obstacles="cluttered", prm_nodes=120),
        dict(obstacles="building", resolution=1.5),
    ],
    ids=["lattice", "prm", "ros"],
)
def test_hop_counts_are_scipys_shortest_paths(options):
    if options["obstacles"] == "building":
        from sb3_satgraph.world.ros_map import BUILDING_MAP

        options = {**options, "obstacles": str(BUILDING_MAP)}
    env = gym.make("SATGraph-v0", num_targets=2, **options)
    env.reset(seed=5)
    graph = env.unwrapped.world.graph
    fast = graph.hop_distances
    assert fast.dtype == np.int64 and np.array_equal(fast, _scipy_hops(graph))


@needs_kernels
def test_hop_counts_follow_directed_edges_and_mark_the_unreachable():
    from sb3_satgraph.world.graph import WorldGraph

    # 0 -> 1 <-> 2 (no edge back to 0), and 3 on its own.
    neighbors = np.array([[1, -1], [2, -1], [1, -1], [-1, -1]])
    graph = WorldGraph(np.arange(8.0).reshape(4, 2), neighbors)
    expected = np.array([[0, 1, 2, -1], [-1, 0, 1, -1], [-1, 1, 0, -1], [-1, -1, -1, 0]])
    assert np.array_equal(kernels.hop_counts(neighbors), expected)
    assert np.array_equal(_scipy_hops(graph), expected)
    with pytest.raises(ValueError, match="outside"):
        kernels.hop_counts(np.array([[1, 4], [0, -1]]))
    with pytest.raises(TypeError, match="neighbors must be int64"):
        kernels._MODULE.hop_counts(neighbors.astype(np.float64), np.empty((4, 4), np.int64))


def _segmented_update_case(rng, p_detect: float):
    """Beliefs of 5 episodes (one of 300 nodes: sums past numpy's 128-value blocks) with
    views of 1 to 160 nodes, known, undetected, detected and unknown slots, one belief
    held wholly in its view (nothing left after a sure miss) and one wholly outside."""
    sizes = np.array([40, 300, 9, 130, 60])
    segments = Segments(sizes)
    m = 4
    beliefs = np.zeros((m, segments.total))
    known = rng.random((m, len(sizes))) < 0.8
    views, counts = [], []
    for b, (first, size) in enumerate(zip(segments.starts, sizes, strict=True)):
        count = int(rng.integers(1, min(size - 1, 160) + 1))  # something outside the view
        view = np.sort(rng.choice(size, count, replace=False)) + first
        views.append(view)
        counts.append(count)
        for row in range(m):
            if known[row, b]:
                values = rng.random(size) ** 4
                values[rng.random(size) < 0.3] = 0.0
                values[0] += 1e-3
                beliefs[row, first : first + size] = values / values.sum()
    # Slot 0 of episode 2: all its mass in view; slot 1 of episode 4: none of it.
    known[0, 2] = known[1, 4] = True
    beliefs[0, segments.starts[2] : segments.starts[2] + sizes[2]] = 0.0
    beliefs[0, views[2]] = 1.0 / counts[2]
    outside = slice(segments.starts[4], segments.starts[4] + sizes[4])
    beliefs[1, outside] = 1.0
    beliefs[1, views[4]] = 0.0
    beliefs[1, outside] /= beliefs[1, outside].sum()
    detected = np.full((m, len(sizes)), -1)
    detected[2, 1] = views[1][0]
    known[2, 1] = True
    entropies = model.belief_entropy(beliefs, segments)
    return beliefs, known, np.concatenate(views), detected, segments, entropies, np.array(counts)


@needs_kernels
@pytest.mark.parametrize("p_detect", [1.0, 0.7])
def test_segmented_belief_update_is_the_numpy_paths_bit_for_bit(p_detect):
    rng = np.random.default_rng(11)
    for _ in range(3):
        beliefs, known, views, detected, segments, entropies, counts = _segmented_update_case(
            rng, p_detect
        )
        fast, slow = beliefs.copy(), beliefs.copy()
        args = (known, views, detected, p_detect, segments, entropies)
        changed, fast_entropies = model.update_segmented_beliefs(fast, *args, counts)
        with kernels.disabled():
            slow_changed, slow_entropies = model.update_segmented_beliefs(slow, *args, counts)
        assert np.array_equal(changed, slow_changed) and changed.sum() >= 5
        assert np.array_equal(fast.view(np.int64), slow.view(np.int64))
        assert _same_bits(fast_entropies, slow_entropies)
        # Still probabilities: every known belief sums to 1 in its episode.
        sums = segments.sums(fast)[known]
        np.testing.assert_allclose(sums, 1.0, rtol=1e-12)


@needs_kernels
@pytest.mark.parametrize("slots", [1, 6, 20])
def test_segmented_target_xi_is_the_einsums_bit_for_bit(slots):
    rng = np.random.default_rng(slots)
    segments = Segments(rng.integers(1, 300, 12))
    beliefs = rng.random((slots, segments.total))
    beliefs[rng.random(beliefs.shape) < 0.5] = 0.0
    entropies = rng.random((slots, 12)) * 10.0 ** rng.integers(-5, 3, (slots, 12))
    fast = model.target_xi(beliefs, entropies, segments)
    with kernels.disabled():
        slow = model.target_xi(beliefs, entropies, segments)
    assert np.array_equal(fast.view(np.int64), slow.view(np.int64))
    # Node by node the entropies of the beliefs that hold it, in its own episode.
    node = int(segments.starts[3]) + 0
    held = beliefs[:, node] > 0
    assert fast[node] == pytest.approx(entropies[held, 3].sum(), rel=1e-12)


@needs_kernels
def test_the_kernels_pairwise_sums_are_numpys_reduceat():
    rng = np.random.default_rng(12)
    # A miss with p_detect 0 keeps the view, so total is the row's reduceat sum itself.
    for size in (1, 2, 7, 8, 9, 15, 16, 17, 127, 128, 129, 255, 256, 1000, 4099):
        segments = Segments(np.array([size]))
        beliefs = rng.random((1, size)) * 10.0 ** rng.integers(-9, 3, (1, size))
        missed, total, terms, _ = kernels.miss_update(
            beliefs.copy(),
            np.ones((1, 1), bool),
            np.zeros((1, 1), bool),
            np.arange(size),
            np.array([size]),
            segments,
            0.0,
            model._LN2,
        )
        assert missed[0, 0]
        expected = np.add.reduceat(beliefs, segments.starts, axis=1)
        assert total[0, 0].view(np.int64) == expected[0, 0].view(np.int64), size
        expected_terms = np.add.reduceat(special.entr(beliefs), [0], axis=1) / model._LN2
        assert terms[0, 0].view(np.int64) == expected_terms[0, 0].view(np.int64), size


@needs_kernels
def test_bad_arrays_raise_errors_that_name_them():
    rng = np.random.default_rng(4)
    beliefs, view = _beliefs(rng, 3, 20), _views(rng, 20)
    terms = np.zeros_like(beliefs)
    entropies = np.zeros((1, 3))
    ok = (view.indptr.astype(np.int64), view.indices, view.data, beliefs, terms, entropies)
    out = np.empty((20, 3))
    run = kernels._MODULE.expected_entropy
    with pytest.raises(TypeError, match="beliefs must be float64"):
        run(
            *ok[:3], beliefs.astype(np.float32), *ok[4:], np.zeros(1, np.int64), 1.0, 0.0, 0.69, out
        )
    with pytest.raises(TypeError, match="out must be a C-contiguous writable"):
        run(*ok, np.zeros(1, np.int64), 1.0, 0.0, 0.69, np.empty((3, 20)).T)
    with pytest.raises(ValueError, match="arrays disagree"):
        run(*ok, np.zeros(1, np.int64), 1.0, 0.0, 0.69, np.empty((20, 4)))
    bad_indices = view.indices.copy()
    bad_indices[0] = 20
    with pytest.raises(ValueError, match="outside its episode"):
        run(*ok[:1], bad_indices, *ok[2:], np.zeros(1, np.int64), 1.0, 0.0, 0.69, out)
    graph = _graph(9)
    discount = ReachDiscount(graph.hop_distances)
    gains = rng.random(graph.num_nodes)
    order = discount.order.copy()
    order[0, 1] = graph.num_nodes
    with pytest.raises(ValueError, match="order matrix holds a node past n"):
        kernels.reach_max([discount.levels], [order], gains, np.zeros(1, dtype=np.int64))
    with pytest.raises(TypeError, match="a levels matrix must be uint16"):
        kernels.reach_max(
            [discount.levels.astype(np.int64)], [discount.order], gains, np.zeros(1, np.int64)
        )


def _greedy_episode(seed: int, steps: int) -> list:
    env = gym.make("SATGraph-v0", grid_size=11, obstacles="cluttered", num_targets=4, p_detect=0.9)
    agent = GreedyAgent()
    obs, info = env.reset(seed=seed)
    agent.reset(env.unwrapped, seed=seed)
    trace = []
    for _ in range(steps):
        action = agent.act(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        trace.append((int(action), reward))
        if terminated or truncated:
            break
    return trace


@needs_kernels
def test_greedy_plays_the_same_episode_with_and_without_the_kernels():
    fast = _greedy_episode(5, 150)
    with kernels.disabled():
        slow = _greedy_episode(5, 150)
    assert fast == slow


@needs_kernels
def test_batched_observations_with_channels_are_the_numpy_paths():
    venv = SATGraphVecEnv(
        3, env_id="SATGraph-v0", grid_size=9, num_targets=3, observation_channels=CHANNELS
    )
    venv.seed(7)
    obs = venv.reset()
    rng = np.random.default_rng(7)
    for step in range(60):
        mask = obs["action_mask"]
        obs, *_ = venv.step((rng.random(mask.shape) * mask).argmax(1))
        if step % 15 == 0:
            with kernels.disabled():
                slow = venv._builder.build(venv.world)
            assert np.array_equal(obs["x"], slow["x"])
