"""Wrappers around :class:`~sb3_satgraph.envs.SATGraphEnv`."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from sb3_satgraph.envs.observation import observation_space, repad_observation


class RepadObservation(gym.ObservationWrapper):
    """Serve the env's graph observation with another padding.

    A model trained on 15x15 maps (``max_nodes=226, max_edges=840``) acts on an 11x11 map
    through SB3's ``predict`` and ``evaluate_policy`` with
    ``RepadObservation(env, 226, 840)``. For a graph larger than the model's padding, use
    the policy's ``predict_graph`` instead, which takes any padding.

    Parameters
    ----------
    env : gymnasium.Env
        A SATGraph env.
    max_nodes, max_edges : int
        The padding to serve.
    """

    def __init__(self, env: gym.Env, max_nodes: int, max_edges: int) -> None:
        super().__init__(env)
        inner = env.unwrapped
        if inner.config.max_free_nodes + 1 > max_nodes:
            raise ValueError(
                f"max_nodes={max_nodes} cannot hold this env's maps (up to "
                f"{inner.config.max_free_nodes + 1} nodes)"
            )
        if inner.max_edges > max_edges and inner.config.user_map is None:
            raise ValueError(
                f"max_edges={max_edges} cannot hold this env's maps (up to {inner.max_edges})"
            )
        self.max_nodes, self.max_edges = max_nodes, max_edges
        self.observation_space = observation_space(
            max_nodes, max_edges, inner.observation_channels, num_slots=inner.config.num_slots
        )

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return repad_observation(observation, self.max_nodes, self.max_edges)

    def action_masks(self) -> np.ndarray:
        return self.env.unwrapped.action_masks()
