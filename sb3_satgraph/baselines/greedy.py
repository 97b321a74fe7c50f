"""Global greedy planner: go where one look removes the most entropy per step of travel."""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_satgraph.baselines.base import Agent


def viewpoint_gains(world, w_search: float = 1.0, w_track: float = 1.0) -> np.ndarray:
    """``(N,)`` expected entropy one sensing from each node would remove, now.

    See :meth:`~sb3_satgraph.world.world.SearchTrackWorld.viewpoint_gains`.
    """
    return world.viewpoint_gains(w_search, w_track)


class GreedyAgent(Agent):
    """Shortest path towards the node maximising ``gain / hops`` (MODEL.md 9).

    Re-planned every step from the current search map and beliefs, so the goal moves as
    the maps change. Ties (on goals and on equally short first moves) are broken with the
    agent's own generator.
    """

    name = "greedy"

    def __init__(self, search_weight: float = 1.0, track_weight: float = 1.0) -> None:
        self.search_weight = search_weight
        self.track_weight = track_weight

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        world = self.world
        gains = viewpoint_gains(world, self.search_weight, self.track_weight)
        hops = world.graph.hop_distances[world.robot].astype(np.float64)
        reachable = np.flatnonzero(hops > 0)
        if not len(reachable) or gains[reachable].max() <= 0:
            return self._random_valid_move()
        goal = self._random_best(gains[reachable] / hops[reachable], reachable)
        return self._step_towards(goal)
