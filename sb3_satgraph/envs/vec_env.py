"""An SB3 ``VecEnv`` with one slot per robot: a shared policy trained on a whole team.

SB3 trains one policy on the samples of the slots of a ``VecEnv``. :class:`TeamVecEnv`
runs K team envs (:class:`~sb3_satgraph.envs.team.TeamJointEnv`, R robots each) and makes
every robot one slot, so that PPO's rollouts hold K x R per-robot trajectories and the
policy's parameters are shared by every robot (MODEL.md 11: information is shared,
decisions are not). Each slot sees its robot's own observation (the padded graph Dict,
with the team column), gets the team's reward and ends its episode when the team's does;
the team env is then reset for all its slots at once. The action masks travel in the
observation, so the graph policies mask without ``env_method``.

It takes what ``VecEnv`` classes take, a list of functions that build (wrapped) envs, so
SB3's ``make_vec_env`` and rl-zoo build it::

    from stable_baselines3.common.env_util import make_vec_env
    venv = make_vec_env("SATGraph-Team-v0", n_envs=4, seed=0, vec_env_cls=TeamVecEnv,
                        env_kwargs=dict(num_robots=2))
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)
from stable_baselines3.common.vec_env.patch_gym import _patch_env

from sb3_satgraph.envs.team import TeamJointEnv


class TeamVecEnv(VecEnv):
    """K team envs of R robots as K x R SB3 slots, robot by robot (slot ``k * R + i`` is
    robot i of env k).

    Parameters
    ----------
    env_fns : list of callable
        Each returns a new :class:`~sb3_satgraph.envs.team.TeamJointEnv`, possibly
        wrapped (SB3's ``Monitor``, which then logs one line per team episode); all with
        the same ``num_robots``.

    Notes
    -----
    Per slot, as SB3 expects of a ``VecEnv``: the observation of its robot; the team's
    reward; ``done`` when the team episode ends (``TimeLimit.truncated`` and
    ``terminal_observation`` in the info as ``DummyVecEnv`` sets them); the info of its
    robot, as :class:`~sb3_satgraph.envs.SATGraphTeamEnv` gives it (``robot`` and
    ``invalid_action`` its own), plus ``episode`` from a ``Monitor``: every robot's
    episode return is the team's.

    ``seed(s)`` seeds team env k with ``s + k`` (as ``DummyVecEnv`` seeds its env k);
    reset options are read from the first slot of each env. ``env_method`` calls a method
    once per team env; :data:`ROBOT_METHODS` return one row per robot, and each slot gets
    its robot's (``action_masks``, so sb3-contrib's ``MaskablePPO`` works too).
    """

    #: Env methods whose result has one row per robot: slot i gets row i.
    ROBOT_METHODS = ("action_masks",)

    def __init__(self, env_fns: list[Callable[[], gym.Env]]) -> None:
        if not env_fns:
            raise ValueError("env_fns must hold at least one function that builds a team env")
        self.envs = [_patch_env(fn()) for fn in env_fns]
        teams = [env.unwrapped for env in self.envs]
        for team in teams:
            if not isinstance(team, TeamJointEnv):
                raise ValueError(
                    "env_fns must build sb3_satgraph.envs.team.TeamJointEnv envs "
                    f"(gym.make('SATGraph-Team-v0', ...)), got {type(team).__name__}"
                )
        if len({id(team) for team in teams}) != len(teams):
            raise ValueError("env_fns must build a new env on every call, not return one twice")
        sizes = {team.num_robots for team in teams}
        if len(sizes) != 1:
            raise ValueError(f"every team env must have the same num_robots, got {sorted(sizes)}")
        self.num_robots = sizes.pop()
        self.num_teams = len(self.envs)
        space = teams[0].robot_observation_space
        super().__init__(
            self.num_teams * self.num_robots,
            space,
            gym.spaces.Discrete(teams[0].action_space.nvec[0]),
        )
        self.keys = list(space.spaces)
        self._buf_obs = {
            key: np.zeros((self.num_envs, *box.shape), dtype=box.dtype)
            for key, box in space.spaces.items()
        }
        self._buf_rews = np.zeros(self.num_envs, dtype=np.float32)
        self._buf_dones = np.zeros(self.num_envs, dtype=bool)
        self._buf_infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        self._actions = np.zeros((self.num_teams, self.num_robots), dtype=np.int64)

    # ------------------------------------------------------------------ stepping
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed team env k with ``seed + k`` at the next reset; returns each slot's."""
        if seed is None:
            # Drawn as SB3's VecEnv.seed draws it (the global numpy generator).
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))  # noqa: NPY002
        self._seeds = [seed + k for k in range(self.num_teams) for _ in range(self.num_robots)]
        return self._seeds

    def reset(self) -> VecEnvObs:
        for k, env in enumerate(self.envs):
            first = k * self.num_robots
            options = self._options[first]
            obs, info = env.reset(
                seed=self._seeds[first], **({"options": options} if options else {})
            )
            self._save(k, obs)
            self.reset_infos[first : first + self.num_robots] = self._robot_infos(info)
        # Seeds and options are used once, as in SB3's own VecEnvs.
        self._reset_seeds()
        self._reset_options()
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_teams, self.num_robots)

    def step_wait(self) -> VecEnvStepReturn:
        r = self.num_robots
        for k, env in enumerate(self.envs):
            obs, reward, terminated, truncated, info = env.step(self._actions[k])
            slots = slice(k * r, (k + 1) * r)
            done = bool(terminated or truncated)
            self._buf_rews[slots] = reward
            self._buf_dones[slots] = done
            infos = self._robot_infos(info)
            for i, slot_info in enumerate(infos):
                slot_info["TimeLimit.truncated"] = bool(truncated and not terminated)
                if done:
                    slot_info["terminal_observation"] = {key: obs[key][i] for key in self.keys}
            if done:
                obs, reset_info = env.reset()
                self.reset_infos[slots] = self._robot_infos(reset_info)
            self._buf_infos[slots] = infos
            self._save(k, obs)
        return self._obs(), self._buf_rews.copy(), self._buf_dones.copy(), list(self._buf_infos)

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _save(self, k: int, obs: dict[str, np.ndarray]) -> None:
        r = self.num_robots
        for key in self.keys:
            self._buf_obs[key][k * r : (k + 1) * r] = obs[key]

    def _obs(self) -> dict[str, np.ndarray]:
        return {key: buf.copy() for key, buf in self._buf_obs.items()}

    def _robot_infos(self, info: dict[str, Any]) -> list[dict[str, Any]]:
        """Each robot's info from the joint env's (robot 0's plus every robot's flags)."""
        invalid = info.get("invalid_actions")
        out = []
        for i in range(self.num_robots):
            robot = {key: value for key, value in info.items() if key != "invalid_actions"}
            robot = deepcopy(robot)  # no dict or array shared between slots
            if "robots" in robot:
                robot["robot"] = robot["robots"][i].copy()
            if invalid is not None:
                robot["invalid_action"] = bool(invalid[i])
            out.append(robot)
        return out

    # --------------------------------------------------------- env access
    def _slot_envs(self, indices: VecEnvIndices) -> list[tuple[int, int]]:
        """``(team env, robot)`` of each slot in ``indices``."""
        return [divmod(int(slot), self.num_robots) for slot in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of each slot's team env (see SB3's ``VecEnv``)."""
        return [self.envs[k].get_wrapper_attr(attr_name) for k, _ in self._slot_envs(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the attribute on the team envs of the slots (each env once)."""
        for k in dict.fromkeys(k for k, _ in self._slot_envs(indices)):
            setattr(self.envs[k], attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        """Call a method once per team env of the slots; one result per slot (its robot's
        row for :data:`ROBOT_METHODS`)."""
        slots = self._slot_envs(indices)
        results = {
            k: self.envs[k].get_wrapper_attr(method_name)(*method_args, **method_kwargs)
            for k in dict.fromkeys(k for k, _ in slots)
        }
        if method_name in self.ROBOT_METHODS:
            return [results[k][i] for k, i in slots]
        return [results[k] for k, _ in slots]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """Whether each slot's team env is wrapped with ``wrapper_class``."""
        from stable_baselines3.common import env_util

        return [
            env_util.is_wrapped(self.envs[k], wrapper_class) for k, _ in self._slot_envs(indices)
        ]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One frame per team env (every robot in it), not per slot."""
        return [env.render() for env in self.envs]
