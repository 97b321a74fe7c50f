"""Boustrophedon (lawnmower) coverage of the free graph, split among a team's robots."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sb3_satgraph.baselines.base import Agent


def sweep_lanes(grid_size: int, reach: int) -> list[int]:
    """The lattice rows the sweep walks: one field of view apart, views just touching.

    Parameters
    ----------
    grid_size : int
        Side of the lattice.
    reach : int
        The sensor's range in lattice steps (>= 1).
    """
    lanes = list(range(min(reach, grid_size - 1), grid_size, 2 * reach + 1))
    if lanes[-1] < grid_size - 1 - reach:
        lanes.append(grid_size - 1)
    return lanes


def split_lanes(lanes: list[int], num_robots: int) -> list[list[int]]:
    """The lanes of each robot: contiguous blocks in lane order, as even as they come.

    With more robots than lanes, robot i shares the block of robot ``i mod (number of
    lanes)`` (every robot sweeps something).
    """
    blocks = [list(map(int, block)) for block in np.array_split(lanes, min(num_robots, len(lanes)))]
    return [blocks[i % len(blocks)] for i in range(num_robots)]


class LawnmowerAgent(Agent):
    """Sweep lanes one field of view apart, alternating direction, then start over.

    Lanes are the rows ``reach, reach + 2 reach + 1, ...`` with ``reach`` the sensor's
    range in lattice steps, so consecutive lanes' views just touch. The robot walks the
    free nodes of each lane in turn (west to east, then east to west), by shortest paths
    around obstacles; unreachable lane cells are skipped. A team splits the lanes into
    contiguous blocks, one per robot in robot order (:func:`split_lanes`), and each robot
    sweeps its own block.

    Lanes need a lattice: on any other world graph (MODEL.md 12) :meth:`reset` raises a
    ``ValueError``.
    """

    name = "lawnmower"

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        graph = self.world.graph
        if not graph.is_lattice:
            raise ValueError(
                "agent 'lawnmower' sweeps the lanes of a square lattice; this env's graph is "
                "not one (graph=...): use greedy or nbv on other graphs"
            )
        g = graph.grid_size
        reach = max(1, int(math.floor(self.world.config.sensor_range / graph.resolution)))
        #: Each robot's lanes (rows of the lattice), in robot order.
        self.lanes = split_lanes(sweep_lanes(g, reach), self.num_robots)
        self._waypoints: list[np.ndarray] = []
        self._next: list[int] = []
        for i, lanes in enumerate(self.lanes):
            self.robot_index = i
            waypoints = []
            for k, row in enumerate(lanes):
                cols = range(g) if k % 2 == 0 else range(g - 1, -1, -1)
                waypoints += [
                    graph.node_of_cell[row, c] for c in cols if graph.node_of_cell[row, c] >= 0
                ]
            if not waypoints:
                waypoints = [self.world.robot]
            waypoints = np.array(waypoints, dtype=np.int64)
            # Start with the lane waypoint nearest to where the robot is.
            hops = graph.hop_distances[self.world.robot, waypoints]
            self._waypoints.append(waypoints)
            self._next.append(int(np.argmin(hops)))
        self.robot_index = 0

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        i = self.robot_index
        waypoints = self._waypoints[i]
        for _ in range(len(waypoints)):
            goal = int(waypoints[self._next[i]])
            if goal != self.world.robot:
                return self._step_towards(goal)
            self._next[i] = (self._next[i] + 1) % len(waypoints)
        return self._random_valid_move()
