"""Run one episode of one agent and keep what the metrics need."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sb3_satgraph.baselines.base import Agent
from sb3_satgraph.envs.satgraph_env import SATGraphEnv
from sb3_satgraph.evaluation import metrics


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

    @property
    def steps(self) -> int:
        return len(self.search_entropy) - 1

    @property
    def jbar(self) -> float:
        return metrics.normalized_entropy_sum(float(self.target_entropy[1:].sum()), self.j_max)

    def split(self) -> dict[str, int]:
        return metrics.threshold_split(self.candidates)


def _mean_pairwise_distance(cells: np.ndarray) -> float:
    if len(cells) < 2:
        return 0.0
    diff = cells[:, None, :] - cells[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    upper = np.triu_indices(len(cells), 1)
    return float(dist[upper].mean())


def run_episode(
    env: SATGraphEnv, agent: Agent, seed: int, max_steps: int | None = None
) -> EpisodeResult:
    """Play one episode from ``env.reset(seed=seed)`` and record it."""
    obs, info = env.reset(seed=seed)
    agent.reset(env, seed)
    world = env.world
    n = world.graph.num_nodes
    limit = env.config.max_steps if max_steps is None else max_steps
    search, track, found, target_h, rewards, distances = [], [], [], [], [0.0], []

    def record() -> None:
        search.append(world.search_entropy_total)
        track.append(world.track_entropy_total)
        found.append(world.n_discovered)
        target_h.append(metrics.target_entropy_sum(world.belief_entropies, world.known, n))
        distances.append(_mean_pairwise_distance(world.graph.cells[world.targets]))

    record()
    for _ in range(limit):
        obs, reward, terminated, truncated, info = env.step(agent.act(obs, info))
        rewards.append(reward)
        record()
        if terminated or truncated:
            break
    steps = len(search) - 1
    return EpisodeResult(
        seed=seed,
        num_targets=world.num_targets,
        num_free=n,
        initial_search_entropy=world.initial_search_entropy,
        search_entropy=np.array(search),
        track_entropy=np.array(track),
        n_discovered=np.array(found),
        target_entropy=np.array(target_h),
        reward=np.array(rewards),
        candidates=metrics.candidate_counts(world.beliefs, world.known),
        j_max=metrics.no_observation_entropy(
            world.prior_beliefs,
            world.prior_known,
            steps,
            env.config.n_vel,
            world.graph.transition_t,
        ),
        mean_target_distance=float(np.mean(distances)),
    )
