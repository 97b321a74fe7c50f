"""An SB3 ``VecEnv`` on the batched world: B episodes in one array step.

:class:`SATGraphVecEnv` is what ``DummyVecEnv`` of B :class:`~sb3_satgraph.envs.SATGraphEnv`
would be, the same episodes for the same seeds, observations, rewards, dones and infos,
without a Python loop over the envs: one :class:`~sb3_satgraph.world.batch.BatchedWorld`
step and one :class:`~sb3_satgraph.envs.observation.BatchObservationBuilder` pass per
``step``. Finished slots reset themselves (SB3's auto-reset: ``terminal_observation`` and
``TimeLimit.truncated`` in their info). Episode statistics (``info["episode"]``) come
from SB3's ``VecMonitor`` around it, as :func:`make_batched_vec_env` builds it.

Example::

    from stable_baselines3 import PPO
    from sb3_satgraph.envs import SATGraphVecEnv

    venv = SATGraphVecEnv(8, env_id="SATGraph-SAT-v0", observation_channels="belief_mass")
    venv.seed(0)
    model = PPO("SATGraphPolicy", venv, n_steps=256)
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env import VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from sb3_satgraph.envs.observation import BatchObservationBuilder
from sb3_satgraph.envs.satgraph_env import SATGraphEnv
from sb3_satgraph.world.batch import MAX_BATCH, BatchedWorld


def _registered_options(env_id: str | None) -> dict[str, Any]:
    if env_id is None:
        return {}
    spec = gym.registry.get(env_id)
    if spec is None or spec.entry_point != "sb3_satgraph.envs.satgraph_env:SATGraphEnv":
        raise ValueError(
            f"env_id must be a registered single-robot SATGraph id (SATGraph-v0, "
            f"SATGraph-SAT-v0, ...), got {env_id!r}"
        )
    return dict(spec.kwargs)


class SATGraphVecEnv(VecEnv):
    """``num_envs`` SATGraph episodes stepped together (the batched world).

    Parameters
    ----------
    num_envs : int
        B, the number of slots (1 .. :data:`~sb3_satgraph.world.batch.MAX_BATCH`).
    env_id : str, optional
        A registered single-robot id whose options are the defaults
        (``"SATGraph-SAT-v0"``: 1-6 targets, 800 steps).
    **env_options
        Every option of :class:`~sb3_satgraph.envs.SATGraphEnv` (world options,
        ``max_nodes``, ``max_edges``, ``observation_channels``) except rendering; they
        override ``env_id``'s.

    Notes
    -----
    Seeding is ``DummyVecEnv``'s: ``seed(s)`` makes slot k's next reset ``reset(seed=s + k)``
    of its own generator, and each episode's seed is drawn from that generator as
    :meth:`SATGraphEnv.reset` draws it, so slot k plays the episodes of env k of a
    ``DummyVecEnv`` seeded alike. ``env_method("action_masks")`` gives each slot's mask
    (sb3-contrib's MaskablePPO). One robot per slot; no rendering (render one episode with
    :class:`SATGraphEnv`).
    """

    def __init__(self, num_envs: int, env_id: str | None = None, **env_options: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise ValueError(f"num_envs must be an int, got {num_envs!r}")
        if not 1 <= num_envs <= MAX_BATCH:
            raise ValueError(f"num_envs must be in [1, {MAX_BATCH}], got {num_envs}")
        if env_options.pop("render_mode", None) is not None:
            raise ValueError(
                "render_mode: SATGraphVecEnv does not render; render an episode with SATGraphEnv"
            )
        env_options.pop("render_cell_pixels", None)
        options = {**_registered_options(env_id), **env_options}
        # One env checks the options and gives the spaces: the slots share them.
        self.prototype = SATGraphEnv(**options)
        self.env_id = env_id
        self.env_options = options
        self.config = self.prototype.config
        # One slot is the single env itself: an array step buys nothing for one episode.
        self.world = BatchedWorld(self.config, num_envs) if num_envs > 1 else None
        self._builder = BatchObservationBuilder(
            self.prototype.max_nodes,
            self.prototype.max_edges,
            self.config.position_scale,
            self.prototype.observation_channels,
        )
        self._generators: list[np.random.Generator | None] = [None] * num_envs
        self._actions: np.ndarray | None = None
        self._started = False
        super().__init__(num_envs, self.prototype.observation_space, self.prototype.action_space)

    @classmethod
    def from_env_fns(cls, env_fns: Sequence[Callable[[], gym.Env]]) -> SATGraphVecEnv:
        """Build from the env functions SB3's ``make_vec_env`` and rl-zoo pass a
        ``vec_env_cls``: the first is built once for its options (wrappers, such as
        ``Monitor``, are not stepped: wrap the VecEnv in ``VecMonitor`` instead)."""
        env = env_fns[0]()
        inner, spec = env.unwrapped, env.spec
        env.close()
        if not isinstance(inner, SATGraphEnv) or spec is None:
            raise ValueError(
                "SATGraphVecEnv steps SATGraphEnv episodes made with gym.make; the env "
                f"functions build {type(inner).__name__}"
            )
        return cls(len(env_fns), **dict(spec.kwargs))

    # ----------------------------------------------------------------------- VecEnv API
    def reset(self) -> VecEnvObs:
        if self.world is None:
            observation, self.reset_infos[0] = self.prototype.reset(seed=self._seeds[0])
            self._started = True
            self._reset_seeds()
            self._reset_options()
            return {key: value[None] for key, value in observation.items()}
        seeds = [self._episode_seed(b) for b in range(self.num_envs)]
        self.world.reset(seeds)
        self._builder.attach(self.world)
        self._started = True
        self._reset_seeds()
        self._reset_options()
        infos = self._infos(np.zeros(self.num_envs, dtype=bool), after_step=False)
        self.reset_infos = infos
        return self._builder.build(self.world)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self.world is None and self._actions is not None and self._actions.size == 1:
            # One slot: the env checks its action (check_action) as it checks a user's.
            return self._single_step(self._actions.reshape(-1)[0])
        actions = self._actions.reshape(-1) if self._actions is not None else None
        if actions is None or actions.shape != (self.num_envs,):
            raise ValueError(
                f"step takes one action per env, shape ({self.num_envs},), got "
                f"{None if self._actions is None else self._actions.shape}"
            )
        if not np.issubdtype(actions.dtype, np.integer):
            if not np.all(np.equal(np.mod(actions, 1), 0)):
                raise ValueError(f"actions must be integers, got {actions.tolist()}")
            actions = actions.astype(np.int64)
        result = self.world.step(actions)
        observation = self._builder.build(self.world)
        infos = self._infos(result.invalid_action)
        dones = result.terminated | result.truncated
        finished = np.flatnonzero(dones)
        if len(finished):
            for b in finished:
                infos[b]["TimeLimit.truncated"] = bool(result.truncated[b])
                infos[b]["terminal_observation"] = {
                    key: value[b].copy() for key, value in observation.items()
                }
            self.world.reset([self._episode_seed(b) for b in finished], finished)
            self._builder.attach(self.world)
            observation = self._builder.build(self.world)
            fresh = self._infos(np.zeros(self.num_envs, dtype=bool), after_step=False)
            for b in finished:
                self.reset_infos[b] = fresh[b]
        return observation, result.rewards.astype(np.float32), dones, infos

    def _single_step(self, action: Any) -> VecEnvStepReturn:
        observation, reward, terminated, truncated, info = self.prototype.step(action)
        done = terminated or truncated
        info["TimeLimit.truncated"] = truncated and not terminated
        if done:
            info["terminal_observation"] = observation
            observation, self.reset_infos[0] = self.prototype.reset()
        return (
            {key: value[None] for key, value in observation.items()},
            np.array((reward,), dtype=np.float32),
            np.array((done,)),
            [info],
        )

    def close(self) -> None:
        self.prototype.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name == "render_mode":
            value = None
        else:
            value = getattr(self.prototype, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(
            f"SATGraphVecEnv cannot set {attr_name!r}: its slots share one config; build "
            "a new SATGraphVecEnv with the option"
        )

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        slots = list(self._get_indices(indices))
        if method_name == "action_masks":
            masks = self.action_masks()
            return [masks[b] for b in slots]
        raise AttributeError(
            f"SATGraphVecEnv has no per-slot method {method_name!r} (it offers action_masks)"
        )

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def action_masks(self) -> np.ndarray:
        """``(B, K)`` bool masks of the valid moves of every slot."""
        if self.world is None:
            return self.prototype.action_masks()[None]
        return self.world.action_masks()

    def get_images(self) -> Sequence[np.ndarray | None]:
        raise NotImplementedError("SATGraphVecEnv does not render; render with SATGraphEnv")

    # -------------------------------------------------------------------- internals
    def _episode_seed(self, slot: int) -> int:
        seed = self._seeds[slot]
        if seed is not None or self._generators[slot] is None:
            self._generators[slot] = seeding.np_random(seed)[0]
        return int(self._generators[slot].integers(2**63 - 1))

    def _infos(self, invalid: np.ndarray, after_step: bool = True) -> list[dict[str, Any]]:
        """Each slot's ``info``, as :func:`~sb3_satgraph.envs.satgraph_env.world_info`;
        ``after_step`` adds SB3's ``"TimeLimit.truncated": False`` (a finished slot's is
        set by the caller)."""
        world, cfg = self.world, self.config
        starts = world.segments.starts
        coordinates = self._builder.coordinates
        padding = -1 if cfg.is_lattice else 0
        targets = np.where(
            world.present[:, :, None], coordinates[starts[:, None] + world.targets], padding
        )
        robots = coordinates[starts + world.robots]
        columns = zip(
            world.search_entropy_total.tolist(),
            world.track_entropy_total.tolist(),
            world.n_discovered.tolist(),
            world.num_targets.tolist(),
            robots,
            targets,
            invalid.tolist(),
            world.t.tolist(),
            strict=True,
        )
        truncated = {"TimeLimit.truncated": False} if after_step else {}
        infos = [
            {
                "search_entropy": search,
                "track_entropy": track,
                "n_discovered": discovered,
                "num_targets": count,
                "robot": robot,
                "targets": slot_targets,
                "invalid_action": flag,
                "step": step,
                **truncated,
            }
            for search, track, discovered, count, robot, slot_targets, flag, step in columns
        ]
        if not cfg.is_lattice:
            nodes = np.where(world.present, world.targets, -1)
            for b, info in enumerate(infos):
                info["robot_node"] = int(world.robots[b])
                info["target_nodes"] = nodes[b]
        return infos

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return indices


def make_batched_vec_env(
    num_envs: int,
    env_id: str | None = None,
    seed: int | None = None,
    info_keywords: tuple[str, ...] = (),
    monitor_file: str | None = None,
    **env_options: Any,
) -> VecMonitor:
    """A seeded :class:`SATGraphVecEnv` inside SB3's ``VecMonitor`` (episode returns,
    lengths and ``info_keywords`` in ``info["episode"]``, and in ``monitor_file``)."""
    venv = SATGraphVecEnv(num_envs, env_id=env_id, **env_options)
    if seed is not None:
        venv.seed(seed)
    return VecMonitor(venv, filename=monitor_file, info_keywords=info_keywords)


__all__ = ["SATGraphVecEnv", "make_batched_vec_env"]
