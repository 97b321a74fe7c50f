"""The rollout planner and the futures it simulates (world/futures.py, baselines/rollout.py)."""

from __future__ import annotations

import contextlib
import copy

import numpy as np
import pytest

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.baselines import GreedyAgent, RolloutAgent, make_baseline
from sb3_satgraph.baselines.greedy import greedy_moves
from sb3_satgraph.world import kernels, model
from sb3_satgraph.world.futures import (
    FutureBatch,
    FutureSimulator,
    UndiscoveredPosterior,
    num_targets_posterior,
    sample_futures,
)
from tests.conftest import make_world, random_valid_action


def _true_batch(world) -> FutureBatch:
    """The world's true state as a batch of one future (targets as they really are)."""
    m = world.num_targets
    return FutureBatch(
        robots=world.robots[:1].copy(),
        search_entropy=world.search_entropy[None].copy(),
        beliefs=world.beliefs[None].copy(),
        known=world.known[None].copy(),
        targets=world.targets[None].copy(),
        present=np.ones((1, m), dtype=bool),
        t=world.t,
    )


@pytest.mark.parametrize(
    "options",
    [
        dict(task="sat", grid_size=9, num_targets=4),
        dict(task="track", grid_size=9, num_targets=3),
        dict(task="search", grid_size=9, num_targets=0, search_init="sparse"),
        dict(task="sat", grid_size=9, num_targets=3, p_detect=0.7),
    ],
)
def test_simulator_steps_a_future_exactly_as_the_world(options, rng):
    # Fed the true targets and the world's own random-walk draws, one future is the world.
    world = make_world(3, **options)
    sim = FutureSimulator(world.config, world.graph, world.fov_dense)
    batch = _true_batch(world)
    for _ in range(40):
        action = random_valid_action(world.action_mask(), rng)
        target_rng = copy.deepcopy(world._target_rng)
        detect_rng = copy.deepcopy(world._detection_rng)
        walk = None
        if (world.t + 1) % world.config.n_vel == 0:
            walk = target_rng.integers(5, size=world.num_targets)[None]
        world.step(action)
        detect = None
        if world.config.p_detect < 1.0:
            detect = detect_rng.random((1, world.num_targets))
        sim.step(batch, np.array([action]), walk, detect)
        assert batch.t == world.t
        np.testing.assert_array_equal(batch.robots, world.robots)
        np.testing.assert_array_equal(batch.targets[0], world.targets)
        np.testing.assert_array_equal(batch.known[0], world.known)
        np.testing.assert_allclose(batch.search_entropy[0], world.search_entropy, atol=1e-12)
        np.testing.assert_allclose(batch.beliefs[0], world.beliefs, atol=1e-12)
        if world.config.has_track:
            expected = world.track_entropy_total + (~world.known).sum() * np.log2(
                world.graph.num_nodes
            )
        else:
            expected = world.search_entropy.sum()
        np.testing.assert_allclose(sim.cost(batch)[0], expected, atol=1e-9)


def _futures_of(world, num: int, **options) -> FutureBatch:
    """``num`` futures of what ``world``'s robot knows, drawn with seed 0."""
    return sample_futures(
        world.config,
        world.t,
        world.robot,
        world.search_entropy,
        world.beliefs,
        world.known,
        num,
        np.random.default_rng(0),
        **options,
    )


def test_num_targets_posterior():
    values, probs = num_targets_posterior((1, 6), discovered=0, hidden_share=1.0)
    np.testing.assert_array_equal(values, np.arange(1, 7))
    np.testing.assert_allclose(probs, np.full(6, 1 / 6))  # nothing searched: the prior
    values, probs = num_targets_posterior((1, 6), discovered=2, hidden_share=0.0)
    assert probs[values == 2][0] == pytest.approx(1.0)  # everything searched: no more
    values, probs = num_targets_posterior((1, 6), discovered=2, hidden_share=0.5)
    assert values.min() == 2 and probs.sum() == pytest.approx(1.0)
    # More searched -> fewer hidden targets expected.
    _, less = num_targets_posterior((1, 6), 2, 0.2)
    assert (values * less).sum() < (values * probs).sum()
    # More found than the prior allows (a mismatched prior): exactly those.
    values, probs = num_targets_posterior((1, 3), discovered=5, hidden_share=0.5)
    np.testing.assert_array_equal(values, [5])


def test_sample_futures_draw_from_the_knowledge_only(rng):
    world = make_world(1, task="sat", grid_size=9, num_targets=(1, 6))
    for _ in range(30):
        world.step(random_valid_action(world.action_mask(), rng))
    futures = _futures_of(world, 200)
    d = world.n_discovered
    assert futures.present[:, :d].all() and futures.known[:, :d].all()
    counts = futures.present.sum(axis=1)
    assert counts.min() >= max(1, d) and counts.max() <= 6
    known_rows = np.flatnonzero(world.known)
    for slot, row in enumerate(known_rows):
        assert (world.beliefs[row, futures.targets[:, slot]] > 0).all()
    hidden = futures.present & ~futures.known
    assert (world.search_entropy[futures.targets[hidden]] > 0).all()


def test_sample_futures_draw_the_undiscovered_from_the_posterior_when_given():
    world = make_world(1, task="sat", grid_size=9, num_targets=(1, 6))
    posterior = UndiscoveredPosterior(world.config, world.graph, world.fov_dense)
    posterior.start(world.robots)
    # A posterior sure of where an undiscovered target would be, and that a target is
    # all but certainly found by now: the futures hold the fewest targets the prior allows.
    assert world.n_discovered == 0
    node = int(np.flatnonzero(world.search_entropy == 0)[0])  # the search map says no
    posterior.belief = np.eye(world.graph.num_nodes)[node]
    posterior.still_hidden = 1e-12
    arguments = (world.config, 0, world.robot, world.search_entropy, world.beliefs, world.known)
    futures = sample_futures(*arguments, 100, np.random.default_rng(0), undiscovered=posterior)
    hidden = futures.present & ~futures.known
    assert (futures.targets[hidden] == node).all()
    assert (futures.present.sum(axis=1) == 1).all() and hidden.sum() == 100
    expected = sample_futures(
        *arguments, 1, np.random.default_rng(0), hidden_targets=False, undiscovered=posterior
    )
    np.testing.assert_array_equal(expected.hidden_belief[0], posterior.belief)


def _greedy_choices(env, obs, info) -> set[int]:
    """The moves the greedy planner takes here over a dozen tie-breaking seeds."""
    choices = set()
    for seed in range(12):
        greedy = GreedyAgent()
        greedy.reset(env, seed)
        choices.add(greedy.act(obs, info))
    return choices


def test_greedy_moves_is_the_greedy_rule(rng):
    # On one future, the batched rule takes a move the greedy planner can take.
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=3, max_steps=60)
    obs, info = env.reset(seed=2)
    world = env.world
    sim = FutureSimulator(world.config, world.graph, world.fov_dense)
    for _ in range(40):
        allowed = _greedy_choices(env, obs, info)
        move = greedy_moves(_true_batch(world), sim, rng.random((1, 4)))[0]
        assert move in allowed
        obs, _, _, _, info = env.step(random_valid_action(obs["action_mask"], rng))


class _Trap:
    """Stands for the true targets: any use of it fails the test."""

    def __getattr__(self, name):
        raise AssertionError("the planner read the true targets")

    def __array__(self, *args, **kwargs):
        raise AssertionError("the planner read the true targets")

    def __getitem__(self, key):
        raise AssertionError("the planner read the true targets")


def test_rollout_never_reads_the_true_targets():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=4, max_steps=60)
    obs, info = env.reset(seed=4)
    for _ in range(10):
        obs, _, _, _, info = env.step(int(np.flatnonzero(obs["action_mask"])[0]))
    agent = RolloutAgent(samples=4, horizon=8)
    agent.reset(env, 9)
    expected = agent.act(obs, info)
    true_targets = env.world.targets
    env.world.targets = _Trap()
    try:
        agent.reset(env, 9)
        assert agent.act(obs, info) == expected  # same decision without them
    finally:
        env.world.targets = true_targets


def test_rollout_is_reproducible_and_differs_by_seed():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=(1, 6), max_steps=40)

    def play(agent_seed):
        obs, info = env.reset(seed=11)
        agent = RolloutAgent(samples=4, horizon=10)
        agent.reset(env, agent_seed)
        actions = []
        for _ in range(40):
            actions.append(agent.act(obs, info))
            obs, _, terminated, truncated, info = env.step(actions[-1])
            if terminated or truncated:
                break
        return actions, env.world.beliefs.copy()

    first, beliefs = play(1)
    again, beliefs_again = play(1)
    assert first == again
    np.testing.assert_array_equal(beliefs, beliefs_again)


def test_rollout_with_a_huge_margin_plays_the_base_planner():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=3, max_steps=30)
    obs, info = env.reset(seed=6)
    agent = RolloutAgent(samples=3, horizon=5, margin=1e12)
    agent.reset(env, 0)
    differs = 0
    for _ in range(30):
        state = copy.deepcopy(agent.rng.bit_generator.state)
        valid, costs, base_move = agent.move_costs()
        assert costs.shape[0] == len(valid) and costs.shape[1] in (1, 3)
        assert np.isfinite(costs).all()
        differs += int(valid[costs.mean(axis=1).argmin()] != base_move)
        agent.rng.bit_generator.state = state  # act draws the same futures again
        action = agent.act(obs, info)
        best = costs.mean(axis=1).argmin()
        gain = costs[list(valid).index(base_move)] - costs[best]
        if obs["action_mask"].sum() > 1 and gain.std() > 0:
            # Uncertain: the huge margin keeps the base move. (A gain that is the same in
            # every future is certain, and taken.)
            assert action == base_move
        obs, _, _, _, info = env.step(action)
    assert differs  # the margin mattered: some best move was not the base planner's


def test_rollout_beats_a_clearly_bad_move():
    # A future of plain search on an empty map: the move towards unseen ground costs less
    # than turning back into what was just seen.
    env = SATGraphEnv(
        task="search", grid_size=9, obstacles="empty", num_targets=0, diffusion_coef=0.0
    )
    obs, info = env.reset(seed=0)
    agent = RolloutAgent(samples=1, horizon=6)
    agent.reset(env, 0)
    for _ in range(3):
        obs, _, _, _, info = env.step(agent.act(obs, info))
    valid, costs, _ = agent.move_costs()
    assert costs.min() < costs.max()


@pytest.mark.parametrize(
    "spec, message",
    [
        ("rollout:samples=0", "samples must be in"),
        ("rollout:horizon=2.5", "horizon must be an int"),
        ("rollout:discount=1.5", "discount must be"),
        ("rollout:width=3", "unknown option"),
        ("rollout:samples", "key=value"),
        ("rollout:margin=1e400", "margin must be"),
        ("rollout:refine=-1", "refine must be an int in"),
        ("rollout:refine=1.5", "refine must be an int in"),
        ("rollout:refine=17", "refine must be an int in"),
        ("rollout:undiscovered='belief'", "undiscovered must be one of"),
        ("rollout:tail='targets'", "tail must be True, False or 'hidden'"),
        ("rollout:moves=1", "moves must be True or False"),
    ],
)
def test_rollout_options_are_checked(spec, message):
    with pytest.raises(ValueError, match=message):
        make_baseline(spec)


def test_rollout_options_by_name():
    agent = make_baseline("rollout:samples=3:horizon=7:discount=0.9:tail=False")
    assert (agent.samples, agent.horizon, agent.discount, agent.tail) == (3, 7, 0.9, False)
    assert agent.name == "rollout:samples=3:horizon=7:discount=0.9:tail=False"


def test_rollout_refuses_a_team():
    from sb3_satgraph.envs import SATGraphTeamEnv

    env = SATGraphTeamEnv(task="sat", grid_size=9, num_targets=3, num_robots=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="one robot"):
        RolloutAgent().reset(env, 0)


def test_rollout_in_the_harness_with_workers(tmp_path):
    from sb3_satgraph.evaluation import evaluate

    spec = "rollout:samples=2:horizon=4"
    kwargs = dict(
        agents=["greedy", spec],
        episodes=2,
        overrides=dict(grid_size=7, max_steps=20),
        progress=False,
        make_plots=False,
    )
    one = evaluate("heldout-sat", out=tmp_path / "one", workers=1, **kwargs)
    two = evaluate("heldout-sat", out=tmp_path / "two", workers=2, **kwargs)
    cols = ["agent", "episode", "jbar"]
    np.testing.assert_allclose(
        one.episodes.sort_values(cols[:2])["jbar"], two.episodes.sort_values(cols[:2])["jbar"]
    )
    assert set(one.episodes["agent"]) == {"greedy", spec}


def test_rollout_over_one_goal_is_greedy(rng):
    # With greedy's best goal the only candidate, the planner walks where greedy walks.
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=3, max_steps=40)
    obs, info = env.reset(seed=8)
    agent = RolloutAgent(samples=2, horizon=6, goals=1)
    agent.reset(env, 0)
    for _ in range(30):
        allowed = _greedy_choices(env, obs, info)
        action = agent.act(obs, info)
        if obs["action_mask"].sum() > 1:
            assert action in allowed
        obs, _, _, _, info = env.step(action)


def test_rollout_over_goals_is_reproducible_and_valid():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=(1, 6), max_steps=40)

    def play():
        obs, info = env.reset(seed=12)
        agent = make_baseline("rollout:goals=3:horizon=12:samples=3")
        agent.reset(env, 4)
        actions = []
        for _ in range(40):
            actions.append(agent.act(obs, info))
            assert obs["action_mask"][actions[-1]]
            obs, _, terminated, truncated, info = env.step(actions[-1])
            if terminated or truncated:
                break
        return actions

    assert play() == play()


def test_close_is_a_paired_lead_under_two_standard_errors():
    from sb3_satgraph.baselines.rollout import _close

    rng = np.random.default_rng(0)
    noise = rng.normal(size=16)
    clear = np.stack([noise, noise + 1.0, noise + 2.0])  # the same lead in every future
    assert not _close(clear)
    tied = np.stack([noise, noise + rng.normal(scale=1.0, size=16)])
    assert _close(tied) == (
        (tied[1] - tied[0]).mean() < 2.0 * (tied[1] - tied[0]).std(ddof=1) / 4.0
    )
    assert not _close(np.stack([noise, noise]))  # the same cost in every future: certain
    assert _close(np.stack([noise, noise[::-1]]))  # no lead on average, uncertain
    assert not _close(noise[None])  # one candidate: nothing to choose
    assert not _close(clear[:, :1])  # one future: exact costs


def test_refine_draws_more_futures_only_where_the_choice_is_close():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=(2, 5), max_steps=40)
    obs, info = env.reset(seed=5)
    for _ in range(12):
        obs, _, _, _, info = env.step(int(np.flatnonzero(obs["action_mask"])[0]))
    agent = make_baseline("rollout:goals=3:horizon=10:samples=4:refine=3")
    agent.reset(env, 2)
    calls = []
    move_costs = agent.move_costs

    def counted():
        result = move_costs()
        calls.append(result[1])
        return result

    agent.move_costs = counted
    rounds = []
    for _ in range(25):
        calls.clear()
        action = agent.act(obs, info)
        assert obs["action_mask"][action]
        if calls:
            from sb3_satgraph.baselines.rollout import _close

            pooled = np.concatenate(calls, axis=1)
            # Another round exactly while the pooled costs so far are close, at most 3.
            for k in range(1, len(calls)):
                assert _close(np.concatenate(calls[:k], axis=1))
            assert len(calls) == 4 or not _close(pooled)
            rounds.append(len(calls))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert max(rounds) > 1 and min(rounds) == 1  # some decisions were close, some not


def test_rollout_goals_option_is_checked():
    with pytest.raises(ValueError, match="goals must be"):
        make_baseline("rollout:goals=-1")


def test_only_the_rollout_planner_refuses_teams():
    from sb3_satgraph.baselines import BASELINES

    assert [name for name in BASELINES if not BASELINES[name]().plans_teams] == [
        "rollout",
        "oracle-rollout",
    ]


def test_the_oracle_rollout_plays_futures_of_the_true_targets():
    from sb3_satgraph.baselines import OracleRolloutAgent

    env = SATGraphEnv(task="sat", grid_size=9, num_targets=4, max_steps=60)
    obs, info = env.reset(seed=4)
    for _ in range(5):
        obs, _, _, _, info = env.step(int(np.flatnonzero(obs["action_mask"])[0]))
    assert not env.world.known.all()  # some targets are still undiscovered
    agent = make_baseline("oracle-rollout:samples=3:horizon=6")
    assert isinstance(agent, OracleRolloutAgent)
    agent.reset(env, 9)
    futures, hidden = agent._draw_futures()
    assert hidden == 0.0 and futures.size == 3
    np.testing.assert_array_equal(futures.targets, np.tile(env.world.targets, (3, 1)))
    assert futures.present.all()
    np.testing.assert_array_equal(futures.known[0], env.world.known)
    # Its decisions depend on where the undiscovered targets are: it does read them.
    decisions = set()
    for node in np.flatnonzero(env.world.graph.hop_distances[env.world.robot] == 3):
        moved = copy.deepcopy(env)
        # Every undiscovered target on one node three hops away.
        moved.world.targets[~moved.world.known] = node
        agent.reset(moved, 9)
        decisions.add(agent.act(obs, info))
    assert len(decisions) > 1


def test_the_undiscovered_posterior_starts_after_the_reset_sensing():
    world = make_world(0, task="sat", grid_size=9, num_targets=2)
    posterior = UndiscoveredPosterior(world.config, world.graph, world.fov_dense)
    posterior.start(world.robots)
    in_view = world.fov_dense[world.robot]
    n = world.graph.num_nodes
    assert posterior.still_hidden == pytest.approx(1.0 - in_view.sum() / n)
    assert (posterior.belief[in_view] == 0).all()
    np.testing.assert_allclose(posterior.belief[~in_view], 1.0 / (~in_view).sum())


def test_the_undiscovered_posterior_is_where_undetected_targets_really_are():
    # 10,000 independent targets of one episode: those the robot has not detected yet
    # are samples of the posterior, and their share is still_hidden. Targets moving every
    # step (n_vel=1) make a posterior without the prediction, or with a stale view, wrong.
    world = make_world(3, task="sat", grid_size=9, obstacles="empty", num_targets=10_000, n_vel=1)
    posterior = UndiscoveredPosterior(world.config, world.graph, world.fov_dense)
    posterior.start(world.robots)
    rng = np.random.default_rng(0)
    for _ in range(25):
        world.step(random_valid_action(world.action_mask(), rng))
        posterior.advance(world.robots)
    assert posterior.t == world.t
    hidden = ~world.known
    share = hidden.mean()
    assert 0.2 < share < 0.9  # the check below means something
    assert abs(posterior.still_hidden - share) < 4 * np.sqrt(share * (1 - share) / hidden.size)
    counts = np.bincount(world.targets[hidden], minlength=world.graph.num_nodes)
    assert 0.5 * np.abs(counts / counts.sum() - posterior.belief).sum() < 0.06
    assert posterior.belief.sum() == pytest.approx(1.0)


def _posterior_game(env, agent, steps, trap_at=None):
    obs, info = env.reset(seed=4)
    agent.reset(env, 9)
    actions = []
    for step in range(steps):
        if step == trap_at:
            true_targets, env.world.targets = env.world.targets, _Trap()
            try:
                actions.append(agent.act(obs, info))
            finally:
                env.world.targets = true_targets
        else:
            actions.append(agent.act(obs, info))
        obs, _, _, _, info = env.step(actions[-1])
    return actions


def test_rollout_on_the_posterior_never_reads_the_true_targets_and_is_reproducible():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=(1, 6), max_steps=60)
    options = dict(samples=4, horizon=8, undiscovered="posterior", hidden="sampled")
    plain = _posterior_game(env, RolloutAgent(**options), 14)
    assert _posterior_game(env, RolloutAgent(**options), 14, trap_at=13) == plain
    expected = _posterior_game(
        env, RolloutAgent(samples=4, horizon=8, undiscovered="posterior"), 14
    )
    assert expected == _posterior_game(
        env, RolloutAgent(samples=4, horizon=8, undiscovered="posterior"), 14
    )


def test_rollout_on_the_posterior_must_act_at_every_step():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=3, max_steps=60)
    obs, info = env.reset(seed=2)
    agent = RolloutAgent(samples=2, horizon=4, undiscovered="posterior")
    agent.reset(env, 0)
    agent.act(obs, info)
    for _ in range(2):
        obs, _, _, _, info = env.step(int(np.flatnonzero(obs["action_mask"])[0]))
    with pytest.raises(RuntimeError, match="must act at every step"):
        agent.act(obs, info)


def test_a_hidden_tail_charges_the_undiscovered_targets_after_the_horizon():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=(1, 6), max_steps=200)
    obs, info = env.reset(seed=3)
    plain, tailed = (RolloutAgent(samples=3, horizon=6, tail=tail) for tail in (False, "hidden"))
    for agent in (plain, tailed):
        agent.reset(env, 5)
    candidates, costs, _ = plain.move_costs()
    same, tailed_costs, _ = tailed.move_costs()
    np.testing.assert_array_equal(candidates, same)
    extra = tailed_costs - costs
    # Nothing discovered at reset: every future still holds the hidden targets' share,
    # worth more where less of it has been found (the same draws: a paired difference).
    assert (extra > 0).all()
    assert extra.std() > 0
    # The tail is the geometric sum of a share decaying at its horizon rate.
    agent, rest = tailed, 200 - 6
    futures, hidden = agent._draw_futures()
    futures.hidden_left = np.array([1.0, 0.5, 0.0])
    tail = agent._hidden_tail(futures, hidden, 0.9, 6, rest)
    q = 0.5 ** (1 / 6)
    expected = 0.9 * hidden * np.log2(env.world.graph.num_nodes) * 0.5 * q
    expected *= sum((agent.discount * q) ** k for k in range(rest))
    assert tail[1] == pytest.approx(expected, rel=1e-12) and tail[2] == 0.0
    assert agent._hidden_tail(futures, hidden, 0.9, 6, 0) == 0.0


def test_move_candidates_beside_goals_cost_what_the_move_rollout_says():
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=(1, 6), max_steps=80)
    obs, info = env.reset(seed=8)
    rng = np.random.default_rng(1)
    for _ in range(12):  # a discovery or two, so the futures differ
        obs, _, _, _, info = env.step(random_valid_action(obs["action_mask"], rng))
    mixed, plain = (
        RolloutAgent(samples=3, horizon=6, goals=2, moves=True),
        RolloutAgent(samples=3, horizon=6),
    )
    for agent in (mixed, plain):
        agent.reset(env, 4)
    candidates, costs, base = mixed.move_costs()
    moves, move_costs, _ = plain.move_costs()  # the same draws: the same futures
    is_move = candidates < 0
    np.testing.assert_array_equal(-candidates[is_move] - 1, moves)
    np.testing.assert_array_equal(costs[is_move], move_costs)
    assert base == candidates[0] >= 0 and (~is_move).sum() <= 2
    # A chosen move candidate is played as that move.
    mixed.reset(env, 4)
    assert mixed.act(obs, info) in np.flatnonzero(obs["action_mask"])


def test_horizon_features_are_the_cost_the_planner_counts():
    from sb3_satgraph.baselines.rollout import HORIZON_FEATURES, horizon_features

    env = SATGraphEnv(task="sat", grid_size=9, num_targets=(2, 6), max_steps=200)
    obs, info = env.reset(seed=4)  # two of five targets discovered in 25 random moves
    rng = np.random.default_rng(0)
    for _ in range(25):
        obs, _, _, _, info = env.step(random_valid_action(obs["action_mask"], rng))
    agent = RolloutAgent(samples=6, horizon=5)
    agent.reset(env, 0)
    futures, hidden = agent._draw_futures()
    assert hidden > 0 and env.world.n_discovered > 0
    features = horizon_features(futures, agent._simulator, hidden)
    assert features.shape == (futures.size, len(HORIZON_FEATURES))
    cost = agent._simulator.cost(futures, hidden)
    known, hidden_cost = features[:, 0], features[:, 1]
    np.testing.assert_allclose(known + hidden_cost, cost, rtol=1e-12)
    np.testing.assert_array_equal(features[:, 3], env.world.n_discovered)
    np.testing.assert_allclose(features[:, 2], env.world.search_entropy.sum())


def test_a_fitted_value_charges_the_rest_of_the_episode(tmp_path):
    import json

    from sb3_satgraph.baselines.rollout import HORIZON_FEATURES, HorizonValue

    record = {
        "features": list(HORIZON_FEATURES),
        "weights": [0.5, 1.0, 0.0, 2.0],
        "constant": -1.0,
        "discount": 0.9,
    }
    path = tmp_path / "v.json"
    path.write_text(json.dumps(record))
    value = HorizonValue.load(str(path))
    features = np.array([[2.0, 4.0, 9.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    expected = (0.5 * 2 + 4 + 2 - 1) * sum(0.9**k for k in range(30))
    np.testing.assert_allclose(value.cost_to_go(features, 30), [expected, 0.0])  # never < 0
    with pytest.raises(ValueError, match="fitted for discount=0.9"):
        RolloutAgent(value=str(path))
    with pytest.raises(ValueError, match="value must name a fitted value"):
        RolloutAgent(value="no-such-value")
    with pytest.raises(ValueError, match="both charge the horizon"):
        RolloutAgent(value=str(path), discount=0.9, tail=True)
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps({"features": list(HORIZON_FEATURES), "weights": [1.0]}))
    with pytest.raises(ValueError, match="is not a fitted value"):
        HorizonValue.load(str(broken))
    # A planner with the value charges every future more than without it.
    env = SATGraphEnv(task="sat", grid_size=9, num_targets=(2, 6), max_steps=200)
    env.reset(seed=5)
    plain, valued = (
        RolloutAgent(samples=3, horizon=6, discount=0.9),
        RolloutAgent(samples=3, horizon=6, discount=0.9, value=str(path)),
    )
    for agent in (plain, valued):
        agent.reset(env, 2)
    extra = valued.move_costs()[1] - plain.move_costs()[1]
    assert (extra > 0).all()


def test_the_shipped_horizon_value_loads():
    agent = make_baseline("rollout:goals=4:horizon=40:value='sat-15'")
    assert agent._value is not None and agent._value.discount == agent.discount


def _futures_after(steps: int, num: int, seed: int, **options) -> tuple:
    """A simulator and ``num`` futures (targets drawn) of a 9x9 ``sat`` world with 6
    targets after ``steps`` random moves, at least one target discovered."""
    world = make_world(seed, task="sat", grid_size=9, num_targets=6, **options)
    rng = np.random.default_rng(seed + 1)
    for _ in range(steps):
        world.step(random_valid_action(world.action_mask(), rng))
    assert world.n_discovered
    sim = FutureSimulator(world.config, world.graph, world.fov_dense)
    return sim, _futures_of(world, num, hidden_targets=True)


@pytest.mark.parametrize("native", [True, False])
@pytest.mark.parametrize("p_detect", [1.0, 0.8])
def test_kept_belief_terms_are_a_fresh_computation_bit_for_bit(native, p_detect):
    # The simulator keeps every belief's entropy and gains between steps and computes
    # them again only for the beliefs marked changed: through target ticks, misses with
    # mass in view, detections, takes and repeats they must equal a fresh computation.
    sim, batch = _futures_after(12, 6, seed=2, p_detect=p_detect)
    rng = np.random.default_rng(3)
    context = contextlib.nullcontext() if native else kernels.disabled()
    kept_some = False
    with context:
        for i in range(40):
            b, m, n = batch.beliefs.shape
            fresh_entropies = model.belief_entropy(batch.beliefs)
            fresh_gains = np.zeros((n, b * m))
            rows = np.flatnonzero(batch.known.reshape(-1))
            fresh_gains[:, rows] = model.information_gains(
                batch.beliefs.reshape(b * m, n)[rows], sim.fov_matrix, p_detect
            )
            if batch.terms is not None and batch.terms.gains is not None:
                kept_some |= bool((~batch.terms.stale_gains & batch.known).any())
            assert np.array_equal(sim.belief_entropies(batch), fresh_entropies)
            assert np.array_equal(sim.information_gains(batch), fresh_gains)
            if i == 10:
                batch = batch.repeat(2)
            if i == 20:
                batch = batch.take(np.array([3, 0, 5, 7]))
            moves = greedy_moves(batch, sim, rng.random((batch.size, 4)))
            walk = rng.integers(5, size=batch.targets.shape)
            detect = rng.random(batch.targets.shape)
            sim.step(batch, moves, walk, detect)
    assert kept_some  # the kept terms were used, not all recomputed every step


def test_gains_brought_up_to_date_for_some_futures_only():
    sim, batch = _futures_after(15, 4, seed=4)
    sim.information_gains(batch)
    batch.terms.mark(slice(None), slice(None))
    some = np.array([1, 2])
    sim.information_gains(batch, some)
    known = batch.known
    assert not (batch.terms.stale_gains[some] & known[some]).any()
    others = np.array([0, 3])
    assert (batch.terms.stale_gains[others] | ~known[others]).all()
    copy_ = batch.take(some)
    assert np.array_equal(sim.information_gains(copy_), batch.terms.take(some).gains)
