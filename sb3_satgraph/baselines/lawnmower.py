"""Boustrophedon (lawnmower) coverage of the free graph."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sb3_satgraph.baselines.base import Agent
from sb3_satgraph.envs.satgraph_env import SATGraphEnv


class LawnmowerAgent(Agent):
    """Sweep lanes one field of view apart, alternating direction, then start over.

    Lanes are the rows ``reach, reach + 2 reach + 1, ...`` with ``reach`` the sensor's
    range in lattice steps, so consecutive lanes' views just touch. The robot walks the
    free nodes of each lane in turn (west to east, then east to west), by shortest paths
    around obstacles; unreachable lane cells are skipped.
    """

    name = "lawnmower"

    def reset(self, env: SATGraphEnv, seed: int | None = None) -> None:
        super().reset(env, seed)
        graph = self.world.graph
        g = graph.grid_size
        reach = max(1, int(math.floor(self.world.config.sensor_range / graph.resolution)))
        lanes = list(range(min(reach, g - 1), g, 2 * reach + 1))
        if lanes[-1] < g - 1 - reach:
            lanes.append(g - 1)
        waypoints = []
        for i, row in enumerate(lanes):
            cols = range(g) if i % 2 == 0 else range(g - 1, -1, -1)
            waypoints += [
                graph.node_of_cell[row, c] for c in cols if graph.node_of_cell[row, c] >= 0
            ]
        if not waypoints:
            waypoints = [self.world.robot]
        self._waypoints = np.array(waypoints, dtype=np.int64)
        # Start with the lane waypoint nearest to where the robot is.
        hops = graph.hop_distances[self.world.robot, self._waypoints]
        self._next = int(np.argmin(hops))

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        for _ in range(len(self._waypoints)):
            goal = int(self._waypoints[self._next])
            if goal != self.world.robot:
                return self._step_towards(goal)
            self._next = (self._next + 1) % len(self._waypoints)
        return self._random_valid_move()
