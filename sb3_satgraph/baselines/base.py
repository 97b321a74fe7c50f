"""The agent interface shared by the baselines and by wrappers of learned models."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from sb3_satgraph.envs.satgraph_env import SATGraphEnv
from sb3_satgraph.world.graph import Action
from sb3_satgraph.world.knowledge import RobotKnowledge


class Agent(ABC):
    """Chooses the robot's moves in a :class:`~sb3_satgraph.envs.SATGraphEnv`.

    Call :meth:`reset` after every ``env.reset`` and :meth:`act` with each observation.
    Planners read the robot's own knowledge through ``self.world`` (the search map, the
    beliefs, the graph and the field of view): a read-only
    :class:`~sb3_satgraph.world.knowledge.RobotKnowledge`, which has no true target
    positions to read and no arrays to write.
    """

    #: Short name used in tables and plots.
    name: str = "agent"

    @property
    def env_options(self) -> dict[str, Any]:
        """Env options this agent needs on top of a scenario's (a learned model's
        ``observation_channels``); the harness builds its envs with them."""
        return {}

    def reset(self, env: SATGraphEnv, seed: int | None = None) -> None:
        """Start an episode in ``env`` (already reset); ``seed`` drives tie-breaking."""
        self.env = env
        sequence = np.random.SeedSequence(seed)
        # A stream apart from the env's: the agent's coin flips never shift the episode's.
        self.rng = np.random.default_rng(sequence.spawn(1)[0])

    @property
    def world(self) -> RobotKnowledge:
        """What the robot knows of ``self.env``'s world (read-only; no true targets)."""
        world = self.env.world
        knowledge = getattr(self, "_knowledge", None)
        # One view per world: it reads the world at access time, so it survives steps
        # and resets; a new one only when the agent moves to another env.
        if knowledge is None or knowledge._world is not world:
            knowledge = self._knowledge = RobotKnowledge(world)
        return knowledge

    @abstractmethod
    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        """The direction to move: an :class:`~sb3_satgraph.world.graph.Action` value."""

    def _random_best(self, scores: np.ndarray, candidates: np.ndarray) -> int:
        """A uniformly random candidate among those with the highest score."""
        best = np.flatnonzero(scores >= scores.max() - 1e-9)
        return int(candidates[best[self.rng.integers(len(best))]])

    def _step_towards(self, goal: int) -> int:
        """First move of a shortest path to ``goal`` (ties broken at random)."""
        world = self.world
        here = world.robot
        if goal == here:
            return self._random_valid_move()
        hops = world.graph.hop_distances
        neighbors = world.graph.neighbors[here]
        valid = np.flatnonzero(neighbors >= 0)
        closer = valid[hops[neighbors[valid], goal] == hops[here, goal] - 1]
        return int(closer[self.rng.integers(len(closer))])

    def _random_valid_move(self) -> int:
        valid = np.flatnonzero(self.world.action_mask())
        if not len(valid):
            # A one-node map: every move is masked and leaves the robot in place.
            return int(Action.NORTH)
        return int(valid[self.rng.integers(len(valid))])


class RandomAgent(Agent):
    """Uniformly random valid moves."""

    name = "random"

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        return self._random_valid_move()
