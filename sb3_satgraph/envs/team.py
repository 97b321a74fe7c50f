"""A team of robots searching and tracking together: a PettingZoo ``ParallelEnv``.

:class:`SATGraphTeamEnv` exposes a :class:`~sb3_satgraph.world.SearchTrackWorld` with
``num_robots`` = R robots (MODEL.md 11): every robot moves at once, the team senses with the
union of its fields of view and shares one search map and one set of beliefs, and every
robot receives the team's reward. Each robot ``robot_i`` observes the graph from its own
node (the Dict of :mod:`sb3_satgraph.envs.observation`, with the team column when R > 1)
and chooses its own move.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sb3_satgraph.envs.observation import ObservationBuilder, has_team_column, observation_space
from sb3_satgraph.envs.satgraph_env import (
    check_action,
    node_coordinates,
    resolve_env_options,
    world_info,
)
from sb3_satgraph.world.graph import Action
from sb3_satgraph.world.world import SearchTrackWorld


class MoveSpace(spaces.Discrete):
    """``Discrete(K)`` whose ``sample(mask=...)`` also takes the observation's ``action_mask``.

    Every observation value is float32 (SB3 sees only ``Box`` es), but Gymnasium's
    ``Discrete.sample`` wants an int8 mask; PettingZoo's API test samples with the mask of
    the observation. A mask of any dtype is read as "valid where > 0.5".
    """

    def __init__(self, num_slots: int = len(Action)) -> None:
        super().__init__(num_slots)

    def sample(self, mask: np.ndarray | None = None, probability: np.ndarray | None = None):
        if mask is not None:
            mask = (np.asarray(mask) > 0.5).astype(np.int8)
        return super().sample(mask=mask, probability=probability)


class SATGraphTeamEnv(ParallelEnv):
    """A team of ``num_robots`` robots searching for and tracking targets (MODEL.md 11).

    Takes every keyword option of :class:`~sb3_satgraph.envs.SATGraphEnv` (world options
    such as ``task``, ``grid_size``, ``num_targets``; ``max_nodes``, ``max_edges``,
    ``observation_channels``, ``render_cell_pixels``), plus ``num_robots``.

    Parameters
    ----------
    num_robots : int
        Robots of the team R, in [1, 64] (a world option); 1 by default. With R = 1 the
        env is :class:`~sb3_satgraph.envs.SATGraphEnv` bit for bit (same seed and actions:
        same observations, rewards and infos).
    render_mode : str or None
        ``"rgb_array"``: every robot, its recent trail and the team's field of view.
    max_nodes, max_edges, render_cell_pixels, observation_channels, **world_options
        As for :class:`~sb3_satgraph.envs.SATGraphEnv`.
    team_aware_channels : bool
        Each robot's ``view_gain`` / ``reach_gain`` channels count the views from the
        other robots' nodes as seen (:class:`~sb3_satgraph.envs.observation.
        ObservationBuilder`); default: the team's gains, the same for every robot.

    Notes
    -----
    Agents ``robot_0`` .. ``robot_{R-1}``, in robot order. Observation of ``robot_i``: the
    padded graph Dict of MODEL.md 7 seen from robot i (``is_robot``, ``dx``, ``dy``,
    ``robot``, ``neighbors``, ``action_mask`` are its own); when R > 1, ``x`` has one more
    column after the thesis's six, the number of *other* robots on each node. Action: a
    ``Discrete(K)`` move slot per robot (a direction on the lattice, K = 4; MODEL.md 12 on
    other graphs); a masked one leaves that robot in place. Every
    robot gets the team's reward; terminations and truncations are those of the
    single-robot env, the same for every agent, and all agents leave ``agents`` together.

    Info of ``robot_i``: the single-robot env's keys, with ``robot`` and ``invalid_action``
    (and ``robot_node`` off the lattice) robot i's own, plus ``robots``: ``(R, 2)``
    coordinates of every robot in robot order (int64 lattice cells on the lattice, float64
    positions in metres on other graphs, as ``robot``).

    The episode is fixed by the seed passed to ``reset`` (a seed for the env's own numpy
    generator, which draws each episode's seed, as in SATGraphEnv).
    """

    metadata = {
        "name": "satgraph_team_v0",
        "render_modes": ["rgb_array"],
        "render_fps": 8,
        "is_parallelizable": True,
    }
    #: Positions of each robot drawn as its trail in rendered frames.
    TRAIL_LENGTH = 40

    def __init__(
        self,
        *,
        max_nodes: int | None = None,
        max_edges: int | None = None,
        render_mode: str | None = None,
        render_cell_pixels: int = 24,
        observation_channels: Any = (),
        team_aware_channels: bool = False,
        **world_options: Any,
    ) -> None:
        if not isinstance(team_aware_channels, (bool, np.bool_)):
            raise ValueError(
                f"team_aware_channels must be True or False, got {team_aware_channels!r}"
            )
        options = resolve_env_options(
            world_options,
            max_nodes=max_nodes,
            max_edges=max_edges,
            render_mode=render_mode,
            render_modes=self.metadata["render_modes"],
            render_cell_pixels=render_cell_pixels,
            observation_channels=observation_channels,
            team=True,
        )
        self.config = options.config
        self.render_mode = render_mode
        self.max_nodes, self.max_edges = options.max_nodes, options.max_edges
        self.observation_channels = options.observation_channels
        self.num_robots = self.config.num_robots
        self.possible_agents = [f"robot_{i}" for i in range(self.num_robots)]
        self.agents: list[str] = []
        self.world = SearchTrackWorld(self.config)
        team_column = has_team_column(self.config)
        self._builder = ObservationBuilder(
            self.max_nodes,
            self.max_edges,
            self.config.position_scale,
            self.observation_channels,
            team_column,
            team_aware_channels=bool(team_aware_channels),
        )
        # One observation space object for all agents (its padded bounds can be large);
        # one action space per agent, so that each can be seeded on its own.
        space = observation_space(
            self.max_nodes,
            self.max_edges,
            self.observation_channels,
            team_column,
            num_slots=self.config.num_slots,
        )
        self.observation_spaces = dict.fromkeys(self.possible_agents, space)
        self.action_spaces = {
            agent: MoveSpace(self.config.num_slots) for agent in self.possible_agents
        }
        self._cell_pixels = options.render_cell_pixels
        self._renderer = None
        self._np_random: np.random.Generator | None = None
        self._started = False

    # ---------------------------------------------------------------- PettingZoo API
    def observation_space(self, agent: str) -> spaces.Dict:
        """The padded graph observation space of ``agent`` (the same object every call)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(K)`` of ``agent`` (the same object every call; K = 4 on the lattice)."""
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        """Start an episode; the same ``seed`` gives the same map, starts and targets.

        ``options`` is accepted for the API and not used.
        """
        if seed is not None or self._np_random is None:
            self._np_random = np.random.default_rng(seed)
        # One episode seed from the env's generator, drawn as SATGraphEnv draws it (so
        # R = 1 replays it): the world spawns its streams from it.
        episode_seed = int(self._np_random.integers(2**63 - 1))
        self.world.reset(episode_seed)
        self._builder.attach(self.world)
        self._started = True
        self.agents = list(self.possible_agents)
        self._invalid = [False] * self.num_robots
        self._trails = [[int(node)] for node in self.world.robots]
        return self._observations(), self._infos()

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Move every robot one edge at once (MODEL.md 11).

        Parameters
        ----------
        actions : dict
            One move slot 0..K-1 per live agent (a direction 0..3 on the lattice).
        """
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise RuntimeError("the episode is over: call reset() before step()")
        missing = [agent for agent in self.agents if agent not in actions]
        unknown = sorted(set(actions) - set(self.agents))
        if missing or unknown:
            raise ValueError(
                f"actions must hold one action for each of {self.agents}; "
                f"missing {missing}, unknown {unknown}"
            )
        moves = [check_action(actions[agent], self.config.num_slots) for agent in self.agents]
        result = self.world.step(moves)
        self._invalid = list(result.invalid_actions)
        for trail, node in zip(self._trails, self.world.robots, strict=True):
            trail.append(int(node))
            del trail[: -self.TRAIL_LENGTH]
        agents = self.agents
        observations = self._observations()
        rewards = dict.fromkeys(agents, result.reward)
        terminations = dict.fromkeys(agents, result.terminated)
        truncations = dict.fromkeys(agents, result.truncated)
        infos = self._infos()
        if result.terminated or result.truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def render(self) -> np.ndarray | None:
        """An RGB frame of every robot and the team's field of view (``rgb_array``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from sb3_satgraph.envs.rendering import Renderer

            self._renderer = Renderer(self._cell_pixels)
        return self._renderer.render(self.world, self._trails)

    def close(self) -> None:
        """Nothing to release (no window)."""

    # -------------------------------------------------------------------- internals
    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        return dict(zip(self.possible_agents, self._builder.build_all(self.world), strict=True))

    def _infos(self) -> dict[str, dict[str, Any]]:
        robots = node_coordinates(self.world, self.world.robots)
        return {
            agent: {**world_info(self.world, self._invalid[i], robot=i), "robots": robots.copy()}
            for i, agent in enumerate(self.possible_agents)
        }


def stacked_space(space: spaces.Dict, count: int) -> spaces.Dict:
    """``space`` (a Dict of ``Box`` es) with a leading axis of ``count`` on every key."""
    return spaces.Dict(
        {
            key: spaces.Box(
                np.broadcast_to(box.low, (count, *box.shape)).copy(),
                np.broadcast_to(box.high, (count, *box.shape)).copy(),
                dtype=box.dtype,
            )
            for key, box in space.spaces.items()
        }
    )


class TeamJointEnv(gym.Env):
    """The whole team as one Gymnasium env: the form rl-zoo and SB3's ``make_vec_env`` build.

    ``gym.make("SATGraph-Team-v0", num_robots=R, ...)`` returns it. It is what
    :class:`~sb3_satgraph.envs.vec_env.TeamVecEnv` splits into one SB3 slot per robot,
    so that one shared policy is trained on every robot's observations (parameter
    sharing); a policy is never fed the joint observation itself.

    Takes every option of :class:`SATGraphTeamEnv` (``num_robots`` included) and wraps
    one (``self.team``).

    Notes
    -----
    Observation: every robot's observation of :class:`SATGraphTeamEnv` stacked on a
    leading robot axis (``x`` is ``(R, max_nodes, features)``), robot order. Action: a
    ``MultiDiscrete([K] * R)`` joint move. Reward: the team's. Info: robot 0's info of the
    team env (``robots`` holds every robot's cell) plus ``invalid_actions``, the ``(R,)``
    flags of every robot. ``action_masks()`` is ``(R, K)``. Seeding as for the team env.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": SATGraphTeamEnv.metadata["render_fps"]}

    def __init__(self, **options: Any) -> None:
        self.team = SATGraphTeamEnv(**options)
        self.render_mode = self.team.render_mode
        self.num_robots = self.team.num_robots
        #: One robot's observation space (the space of a :class:`TeamVecEnv` slot).
        self.robot_observation_space = self.team.observation_space(self.team.possible_agents[0])
        self.observation_space = stacked_space(self.robot_observation_space, self.num_robots)
        self.action_space = spaces.MultiDiscrete([self.team.config.num_slots] * self.num_robots)

    @property
    def config(self):
        """The world's options (:class:`~sb3_satgraph.world.WorldConfig`)."""
        return self.team.config

    @property
    def world(self) -> SearchTrackWorld:
        """The team's world."""
        return self.team.world

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode; the same ``seed`` gives the team env's episode of that seed."""
        super().reset(seed=seed)
        observations, infos = self.team.reset(seed=seed, options=options)
        return self._joint(observations), self._info(infos)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """Move every robot: ``action`` holds one direction per robot, in robot order."""
        moves = np.asarray(action).reshape(-1)
        if len(moves) != self.num_robots:
            raise ValueError(
                f"action must hold one direction per robot ({self.num_robots}), got {action!r}"
            )
        agents = self.team.possible_agents
        observations, rewards, terminations, truncations, infos = self.team.step(
            dict(zip(agents, moves.tolist(), strict=True))
        )
        first = agents[0]
        return (
            self._joint(observations),
            rewards[first],
            terminations[first],
            truncations[first],
            self._info(infos),
        )

    def action_masks(self) -> np.ndarray:
        """``(R, K)`` bool: the valid moves of every robot, robot order."""
        return np.stack([self.world.action_mask(i) for i in range(self.num_robots)])

    def render(self) -> np.ndarray | None:
        """An RGB frame of the team (:meth:`SATGraphTeamEnv.render`)."""
        return self.team.render()

    def _joint(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        per_robot = [observations[agent] for agent in self.team.possible_agents]
        return {key: np.stack([obs[key] for obs in per_robot]) for key in per_robot[0]}

    def _info(self, infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        agents = self.team.possible_agents
        invalid = np.array([infos[agent]["invalid_action"] for agent in agents], dtype=bool)
        return {**infos[agents[0]], "invalid_actions": invalid}
