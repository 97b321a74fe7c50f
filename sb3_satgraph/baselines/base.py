"""The agent interface shared by the baselines and by wrappers of learned models."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_satgraph.world.graph import Action
from sb3_satgraph.world.knowledge import RobotKnowledge


class Agent(ABC):
    """Chooses the moves of the robot, or of every robot of a team, in a SATGraph env.

    Call :meth:`reset` after every ``env.reset`` (a
    :class:`~sb3_satgraph.envs.SATGraphEnv` or a
    :class:`~sb3_satgraph.envs.SATGraphTeamEnv`), then :meth:`act` with each observation
    of a single robot, or :meth:`act_team` with the observations of every robot of a team.
    Planners read what a robot knows through ``self.world``: a read-only
    :class:`~sb3_satgraph.world.knowledge.RobotKnowledge` of the robot being planned
    (:attr:`robot_index`), which has no true target positions to read and no arrays to
    write.

    A team is planned robot by robot, in robot order (MODEL.md 11): :meth:`act_team` calls
    :meth:`act` for robot 0, 1, ..., and a planner that records its choice with
    :meth:`_commit` finds the plans of robots ``0 .. i-1`` of the same step in
    :meth:`_earlier_plans` when it plans robot i. One robot is the case R = 1 of the same
    code, so a planner chooses exactly the same moves (same random draws) in a
    single-robot env and in a team of one.
    """

    #: Short name used in tables and plots.
    name: str = "agent"
    #: The robot being planned (an index in robot order); 0 outside :meth:`act_team`.
    robot_index: int = 0
    #: Whether the agent plans a team of robots (MODEL.md 11); one that does not refuses a
    #: team env in :meth:`reset`.
    plans_teams: bool = True

    @property
    def env_options(self) -> dict[str, Any]:
        """Env options this agent needs on top of a scenario's (a learned model's
        ``observation_channels``); the harness builds its envs with them."""
        return {}

    def reset(self, env: Any, seed: int | None = None) -> None:
        """Start an episode in ``env`` (already reset); ``seed`` drives tie-breaking."""
        self.env = env
        self.robot_index = 0
        self._plans: list[Any] = [None] * env.world.config.num_robots
        sequence = np.random.SeedSequence(seed)
        # A stream apart from the env's: the agent's coin flips never shift the episode's.
        self.rng = np.random.default_rng(sequence.spawn(1)[0])

    @property
    def num_robots(self) -> int:
        """Robots of the env's team (1 in a single-robot env)."""
        return self.env.world.config.num_robots

    @property
    def world(self) -> RobotKnowledge:
        """What robot :attr:`robot_index` knows of ``self.env``'s world (read-only; no true
        targets)."""
        world = self.env.world
        views = getattr(self, "_views", None)
        # One view per robot and world: it reads the world at access time, so it survives
        # steps and resets; new ones only when the agent moves to another env.
        if views is None or views[0] is not world:
            views = self._views = (world, {})
        knowledge = views[1].get(self.robot_index)
        if knowledge is None:
            knowledge = views[1][self.robot_index] = RobotKnowledge(world, self.robot_index)
        return knowledge

    @abstractmethod
    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        """The move of robot :attr:`robot_index` (the robot, in a single-robot env): an
        :class:`~sb3_satgraph.world.graph.Action` value."""

    def act_team(
        self, observations: Sequence[dict[str, np.ndarray]], infos: Sequence[dict[str, Any]]
    ) -> np.ndarray:
        """One move per robot of the team, planned in robot order.

        Parameters
        ----------
        observations, infos : sequence
            Each robot's observation and info, in robot order (``robot_0`` first).

        Returns
        -------
        numpy.ndarray
            ``(R,)`` int64 moves, in robot order.
        """
        r = self.num_robots
        if len(observations) != r or len(infos) != r:
            raise ValueError(
                f"observations and infos must hold one entry per robot ({r}), got "
                f"{len(observations)} and {len(infos)}"
            )
        actions = np.empty(r, dtype=np.int64)
        try:
            for i in range(r):
                self.robot_index = i
                actions[i] = self.act(observations[i], infos[i])
        finally:
            self.robot_index = 0
        return actions

    # ------------------------------------------------------------ team planning
    @property
    def plans(self) -> list[Any]:
        """The plan each robot committed when last planned, robot order (``None``: none):
        greedy's goal node, NBV's sequence of nodes."""
        return list(self._plans)

    def _commit(self, plan: Any) -> None:
        """Record the plan of robot :attr:`robot_index` for the robots planned after it."""
        self._plans[self.robot_index] = plan

    def _earlier_plans(self) -> list[Any]:
        """The plans committed by robots ``0 .. robot_index - 1`` in this step (``None``
        for a robot that committed none); empty for robot 0 and for a single robot."""
        return self._plans[: self.robot_index]

    # ----------------------------------------------------------------- helpers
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
    """Uniformly random valid moves (each robot of a team its own, in robot order)."""

    name = "random"

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        return self._random_valid_move()
