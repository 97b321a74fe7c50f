"""Run one episode of one agent and keep what the metrics need.

An episode is played in a :class:`~sb3_satgraph.envs.SATGraphEnv` (one robot) or a
:class:`~sb3_satgraph.envs.SATGraphTeamEnv` (a team, ``num_robots > 1``, MODEL.md 11);
:func:`make_env` picks the one an episode's options ask for, and the agent acts for every
robot at each step (:meth:`~sb3_satgraph.baselines.Agent.act_team`). A lockstep batch of
single-robot episodes of one config (:func:`run_episodes_batched`, a learned agent's) is
played on one :class:`~sb3_satgraph.world.batch.BatchedWorld` instead, each slot recorded
through its :class:`~sb3_satgraph.world.batch.BatchedEpisodeView`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium.utils import seeding

from sb3_satgraph.baselines.base import Agent
from sb3_satgraph.envs.observation import BatchObservationBuilder
from sb3_satgraph.envs.satgraph_env import SATGraphEnv
from sb3_satgraph.envs.team import SATGraphTeamEnv
from sb3_satgraph.evaluation import metrics
from sb3_satgraph.world.batch import MAX_BATCH, BatchedEpisodeView, BatchedWorld
from sb3_satgraph.world.world import SearchTrackWorld

#: Either env an episode is played in.
EvalEnv = SATGraphEnv | SATGraphTeamEnv


@dataclass
class EpisodeResult:
    """Everything the harness keeps of one episode.

    Per-step arrays have one entry per step ``0..T`` (0 = after reset).
    """

    seed: int
    num_targets: int
    num_free: int
    initial_search_entropy: float
    search_entropy: np.ndarray
    track_entropy: np.ndarray
    n_discovered: np.ndarray
    target_entropy: np.ndarray  # sum_j H(B_j), undiscovered = log2 N_free
    reward: np.ndarray
    candidates: np.ndarray  # (M,) at the end, -1 = never discovered
    j_max: float
    mean_target_distance: float  # mean pairwise distance between targets, lattice steps
    extra: dict = field(default_factory=dict)
    num_robots: int = 1
    #: Lattice steps each robot travelled (its moves that changed its node), robot order.
    robot_distance: tuple[int, ...] = ()
    #: Each robot's travelled distance in metres (MODEL.md 12): the length of its moves'
    #: edges (one lattice step is ``resolution`` metres).
    robot_metres: tuple[float, ...] = ()

    @property
    def steps(self) -> int:
        return len(self.search_entropy) - 1

    @property
    def all_discovered_step(self) -> float:
        """The first step at which every target had been discovered (0: at reset); NaN if
        that never happened or there are no targets."""
        return metrics.all_discovered_step(self.n_discovered, self.num_targets)

    @property
    def jbar(self) -> float:
        return metrics.normalized_entropy_sum(float(self.target_entropy[1:].sum()), self.j_max)

    def split(self) -> dict[str, int]:
        return metrics.threshold_split(self.candidates)


@functools.lru_cache(maxsize=64)
def _upper_pairs(count: int) -> tuple[np.ndarray, np.ndarray]:
    """The pairs ``i < j`` of ``count`` points (``np.triu_indices``, built once a count:
    it is asked for at every recorded step)."""
    return np.triu_indices(count, 1)


def _mean_pairwise_distance(cells: np.ndarray) -> float:
    if len(cells) < 2:
        return 0.0
    diff = cells[:, None, :] - cells[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    return float(dist[_upper_pairs(len(cells))].mean())


def make_env(options: dict[str, Any]) -> EvalEnv:
    """The env of an episode's options: a team env when ``num_robots > 1``, else the
    single-robot env (with R = 1 both play the same episodes, MODEL.md 11)."""
    if int(options.get("num_robots", 1)) > 1:
        return SATGraphTeamEnv(**options)
    # A team-aware model alone: with no other robot its gains are the plain gains.
    options = {key: value for key, value in options.items() if key != "team_aware_channels"}
    return SATGraphEnv(**options)


def reset_env(env: EvalEnv, seed: int) -> tuple[list[dict], list[dict]]:
    """``env.reset(seed=seed)`` as each robot's observation and info, in robot order."""
    if isinstance(env, SATGraphTeamEnv):
        observations, infos = env.reset(seed=seed)
        return [observations[a] for a in env.possible_agents], [
            infos[a] for a in env.possible_agents
        ]
    obs, info = env.reset(seed=seed)
    return [obs], [info]


def step_env(env: EvalEnv, actions: np.ndarray) -> tuple[list[dict], float, bool, bool, list[dict]]:
    """One step with one move per robot: each robot's observation, the (team's) reward,
    terminated, truncated and each robot's info."""
    if isinstance(env, SATGraphTeamEnv):
        agents = env.possible_agents
        observations, rewards, terminations, truncations, infos = env.step(
            {agent: int(action) for agent, action in zip(agents, actions, strict=True)}
        )
        first = agents[0]
        return (
            [observations[a] for a in agents],
            rewards[first],
            terminations[first],
            truncations[first],
            [infos[a] for a in agents],
        )
    obs, reward, terminated, truncated, info = env.step(int(actions[0]))
    return [obs], reward, terminated, truncated, [info]


class _Trace:
    """The per-step record of one episode, and the :class:`EpisodeResult` it becomes.

    ``world`` is the episode's :class:`~sb3_satgraph.world.world.SearchTrackWorld` (an
    env's ``world``) or a slot of a batched world
    (:class:`~sb3_satgraph.world.batch.BatchedEpisodeView`): the trace reads the same
    attributes of either, at reset, after every step and at the end.
    """

    def __init__(self, world: SearchTrackWorld | BatchedEpisodeView, seed: int) -> None:
        self.world, self.seed = world, seed
        self.search, self.track, self.found, self.target_h = [], [], [], []
        self.rewards, self.distances = [0.0], []
        self.robots = world.robots.copy()
        self.travelled = np.zeros(len(self.robots), dtype=np.int64)
        self.metres = np.zeros(len(self.robots))
        self.record()

    def record(self) -> None:
        world = self.world
        # A masked move leaves a robot in place: only moves that change its node count.
        self.travelled += world.robots != self.robots
        positions = world.graph.positions
        self.metres += np.linalg.norm(positions[world.robots] - positions[self.robots], axis=1)
        self.robots = world.robots.copy()
        n = world.graph.num_nodes
        self.search.append(world.search_entropy_total)
        self.track.append(world.track_entropy_total)
        self.found.append(world.n_discovered)
        self.target_h.append(metrics.target_entropy_sum(world.belief_entropies, world.known, n))
        graph = world.graph
        # Lattice steps on the lattice; on other graphs metres over the graph's spacing.
        where = graph.cells if graph.is_lattice else graph.positions / graph.spacing
        self.distances.append(_mean_pairwise_distance(where[world.targets]))

    def append(
        self,
        moved: bool,
        metres: float,
        search: float,
        track: float,
        found: int,
        target_h: float,
        distance: float,
    ) -> None:
        """Record one step computed elsewhere (:func:`_record_batch`), as :meth:`record`."""
        self.travelled += moved
        self.metres += metres
        self.robots = self.world.robots.copy()
        self.search.append(search)
        self.track.append(track)
        self.found.append(found)
        self.target_h.append(target_h)
        self.distances.append(distance)

    def result(self) -> EpisodeResult:
        world = self.world
        steps = len(self.search) - 1
        return EpisodeResult(
            seed=self.seed,
            num_targets=world.num_targets,
            num_free=world.graph.num_nodes,
            initial_search_entropy=world.initial_search_entropy,
            search_entropy=np.array(self.search),
            track_entropy=np.array(self.track),
            n_discovered=np.array(self.found),
            target_entropy=np.array(self.target_h),
            reward=np.array(self.rewards),
            candidates=metrics.candidate_counts(world.beliefs, world.known),
            j_max=metrics.no_observation_entropy(
                world.prior_beliefs,
                world.prior_known,
                steps,
                world.config.n_vel,
                world.graph.transition_t,
            ),
            mean_target_distance=float(np.mean(self.distances)),
            num_robots=len(self.robots),
            robot_distance=tuple(int(d) for d in self.travelled),
            robot_metres=tuple(float(d) for d in self.metres),
        )


def run_episode(
    env: EvalEnv, agent: Agent, seed: int, max_steps: int | None = None
) -> EpisodeResult:
    """Play one episode from ``env.reset(seed=seed)`` and record it (every robot of a
    team moved by ``agent.act_team``)."""
    observations, infos = reset_env(env, seed)
    agent.reset(env, seed)
    trace = _Trace(env.world, seed)
    limit = env.config.max_steps if max_steps is None else max_steps
    for _ in range(limit):
        actions = agent.act_team(observations, infos)
        observations, reward, terminated, truncated, infos = step_env(env, actions)
        trace.rewards.append(reward)
        trace.record()
        if terminated or truncated:
            break
    return trace.result()


def run_episodes_batched(
    envs: list[EvalEnv],
    act_batch: Callable[[dict[str, np.ndarray]], np.ndarray] | None,
    seeds: list[int],
    max_steps: int | None = None,
    act_world: Callable[[BatchedWorld], np.ndarray] | None = None,
) -> list[EpisodeResult]:
    """Play one episode per env in lockstep, one batched decision per step.

    ``act_batch`` maps stacked observations (leading axis: every robot of the episodes
    still running, episode by episode, robots in robot order) to one action each; it must
    not keep state across episodes (a learned policy). Each episode is the one
    :func:`run_episode` plays from the same seed, as long as the policy's decision for a
    sample does not depend on the other samples of its batch (true of the graph
    policies: every graph of a batch is decoded apart).

    When every env is a single-robot :class:`SATGraphEnv` of one config (world options,
    padding, channels) and every seed is an int, the episodes are played on one
    :class:`~sb3_satgraph.world.batch.BatchedWorld` (:func:`_run_on_batched_world`): one
    array step and one observation pass per step for all of them, the envs themselves
    left untouched. Its episodes are the envs' own to within 1e-12 in every float (the
    batched world's sums over an episode's nodes may round differently). Teams, mixed
    configs or a single env step the envs one by one.

    ``act_world`` instead of ``act_batch``: a planner of the batched world itself, which
    maps it to one move per slot (``GreedyAgent.batched_moves``); no observation is
    built. It needs the batched world (single-robot envs of one config).
    """
    if (act_batch is None) == (act_world is None):
        raise ValueError("give one of act_batch (observations) and act_world (the world)")
    if act_world is not None and not _one_batch(envs, seeds):
        raise ValueError(
            "act_world plans on the batched world: two or more single-robot envs of one "
            "config and int seeds"
        )
    if len(envs) != len(seeds):
        raise ValueError(f"need one seed per env, got {len(seeds)} seeds for {len(envs)} envs")
    if len({id(env) for env in envs}) != len(envs):
        raise ValueError("envs must be distinct objects: each plays its own episode")
    if _one_batch(envs, seeds):
        limit = envs[0].config.max_steps if max_steps is None else max_steps
        return _run_on_batched_world(envs[0], act_batch, seeds, limit, act_world)
    observations = [reset_env(env, seed)[0] for env, seed in zip(envs, seeds, strict=True)]
    traces = [_Trace(env.world, seed) for env, seed in zip(envs, seeds, strict=True)]
    running = list(range(len(envs)))
    limits = [env.config.max_steps if max_steps is None else max_steps for env in envs]
    step = 0
    while running:
        running = [i for i in running if step < limits[i]]
        if not running:
            break
        rows = [obs for i in running for obs in observations[i]]
        batch = {k: np.stack([obs[k] for obs in rows]) for k in rows[0]}
        actions = np.asarray(act_batch(batch))
        bounds = np.cumsum([0] + [len(observations[i]) for i in running])
        still = []
        for i, start, stop in zip(running, bounds[:-1], bounds[1:], strict=True):
            observations[i], reward, terminated, truncated, _ = step_env(
                envs[i], actions[start:stop]
            )
            traces[i].rewards.append(reward)
            traces[i].record()
            if not (terminated or truncated):
                still.append(i)
        running = still
        step += 1
    return [trace.result() for trace in traces]


def _same(a: Any, b: Any) -> bool:
    """``a == b`` as one bool; False where the comparison is not one (arrays)."""
    if a is b:
        return True
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return False


def _one_batch(envs: list[EvalEnv], seeds: list[int]) -> bool:
    """Whether the episodes can be one :class:`BatchedWorld`: two to ``MAX_BATCH``
    single-robot :class:`SATGraphEnv` s of one config, padding and channels, int seeds."""
    if not 2 <= len(envs) <= MAX_BATCH:
        return False
    if any(type(env) is not SATGraphEnv for env in envs):
        return False
    if any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) for s in seeds):
        return False
    first = envs[0]
    layout = (first.max_nodes, first.max_edges, tuple(first.observation_channels))
    return all(
        _same(env.config, first.config)
        and (env.max_nodes, env.max_edges, tuple(env.observation_channels)) == layout
        for env in envs[1:]
    )


class _BatchRecorder:
    """:meth:`_Trace.record` for every running slot of a batched world at once.

    What a trace records of each slot at a step (its move and metres, the totals, the
    target entropy sum and the targets' mean distance) is computed for all slots in
    array operations and handed to each slot's trace (:meth:`_Trace.append`); the values
    are :meth:`_Trace.record`'s, summed in another order (to about 1e-15).
    """

    def __init__(self, world: BatchedWorld, traces: list[_Trace]) -> None:
        self.world, self.traces = world, traces
        graphs = [w.graph for w in world.worlds]
        self.positions = np.concatenate([g.positions for g in graphs])
        # Lattice steps on the lattice; on other graphs metres over the graph's spacing.
        self.places = np.concatenate(
            [g.cells if g.is_lattice else g.positions / g.spacing for g in graphs]
        ).astype(np.float64)
        self.uniform = np.array(
            [math.log2(g.num_nodes) if g.num_nodes > 1 else 0.0 for g in graphs]
        )
        self.here = world.segments.starts + world.robots
        m = world.max_targets
        self.upper = np.triu(np.ones((m, m), dtype=bool), 1)

    def record(self, slots: np.ndarray) -> None:
        world, starts = self.world, self.world.segments.starts
        here = starts + world.robots
        moved = here != self.here
        metres = np.linalg.norm(self.positions[here] - self.positions[self.here], axis=1)
        self.here = here
        present = world.present
        terms = np.where(world.known, world.belief_entropies.T, self.uniform[:, None])
        target_h = np.where(present, terms, 0.0).sum(axis=1)
        places = self.places[starts[:, None] + world.targets]  # (B, M, 2)
        gaps = places[:, :, None, :] - places[:, None, :, :]
        pairs = self.upper[None] & present[:, :, None] & present[:, None, :]
        dist = np.where(pairs, np.hypot(gaps[..., 0], gaps[..., 1]), 0.0)
        counts = pairs.sum(axis=(1, 2))
        distance = np.where(counts > 0, dist.sum(axis=(1, 2)) / np.maximum(counts, 1), 0.0)
        columns = (
            moved.tolist(),
            metres.tolist(),
            world.search_entropy_total.tolist(),
            world.track_entropy_total.tolist(),
            world.n_discovered.tolist(),
            target_h.tolist(),
            distance.tolist(),
        )
        for b in slots.tolist():
            self.traces[b].append(*(column[b] for column in columns))


def _episode_seed(seed: int) -> int:
    """The world seed of ``SATGraphEnv.reset(seed=seed)``: the env seeds its generator
    with ``seed`` and draws the episode's seed from it."""
    return int(seeding.np_random(int(seed))[0].integers(2**63 - 1))


def _run_on_batched_world(
    env: SATGraphEnv,
    act_batch: Callable[[dict[str, np.ndarray]], np.ndarray] | None,
    seeds: list[int],
    limit: int,
    act_world: Callable[[BatchedWorld], np.ndarray] | None = None,
) -> list[EpisodeResult]:
    """:func:`run_episodes_batched` on one :class:`BatchedWorld` of ``env``'s config and
    observation layout, slot b playing the episode of ``seeds[b]``.

    Each slot is recorded through its :class:`BatchedEpisodeView` by the same
    :class:`_Trace` as an env's episode. A slot that has finished (terminated, truncated
    or at ``limit`` steps) has its result taken at once and is left out of the decisions;
    the batch steps it with move 0 (a masked move stays in place), which no longer
    matters.
    """
    count = len(seeds)
    world = BatchedWorld(env.config, count)
    world.reset([_episode_seed(seed) for seed in seeds])
    builder = BatchObservationBuilder(
        env.max_nodes, env.max_edges, env.config.position_scale, env.observation_channels
    )
    builder.attach(world)
    traces = [_Trace(world.episode(b), seed) for b, seed in enumerate(seeds)]
    recorder = _BatchRecorder(world, traces)
    results: list[EpisodeResult | None] = [None] * count
    running = np.arange(count)
    moves = np.zeros(count, dtype=np.int64)
    for step in range(limit):
        if act_world is not None:
            # A planner of the world: every slot's move (the finished ones' unused).
            actions = np.asarray(act_world(world)).reshape(-1)[running]
        else:
            observation = builder.build(world)
            if len(running) < count:
                observation = {key: value[running] for key, value in observation.items()}
            actions = np.asarray(act_batch(observation)).reshape(-1)
        if actions.shape != (len(running),):
            raise ValueError(
                f"act_batch must give one action per observation, {len(running)}, got "
                f"shape {np.shape(actions)}"
            )
        if not np.issubdtype(actions.dtype, np.integer):
            if not np.all(np.equal(np.mod(actions, 1), 0)):
                raise ValueError(f"actions must be integers, got {actions.tolist()}")
        moves[:] = 0
        moves[running] = actions
        result = world.step(moves)
        done = result.terminated | result.truncated
        last = step + 1 == limit
        recorder.record(running)
        still = []
        for b in running.tolist():
            traces[b].rewards.append(float(result.rewards[b]))
            if done[b] or last:
                results[b] = traces[b].result()
            else:
                still.append(b)
        running = np.array(still, dtype=np.int64)
        if not still:
            break
    for b, trace in enumerate(traces):
        if results[b] is None:  # limit 0: the episodes end at their reset
            results[b] = trace.result()
    return results
