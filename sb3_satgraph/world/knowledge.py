"""A read-only view of what the robot knows about a :class:`SearchTrackWorld`.

Planners act on this view, not on the world itself: it has no ``targets`` (the true
positions), and every array it hands out is a read-only view, so by construction no
planner can peek at the ground truth or change the world it plans in.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from sb3_satgraph.world.config import WorldConfig
from sb3_satgraph.world.graph import WorldGraph

if TYPE_CHECKING:
    from sb3_satgraph.world.world import SearchTrackWorld


def _read_only(array: np.ndarray) -> np.ndarray:
    """A view of ``array`` that raises ``ValueError`` on writes (no copy)."""
    view = array.view()
    view.flags.writeable = False
    return view


class RobotKnowledge:
    """A robot's knowledge of ``world``: the map, its search map, beliefs and view.

    Every attribute is read from the world at access time, so one view follows the world
    through its steps and resets. Only what the robot's own sensing and model give is
    exposed; the true target positions (``world.targets``) are not. In a team (MODEL.md
    11) the maps are the team's fused ones; ``robot`` and ``action_mask`` are those of the
    robot ``index``.

    Parameters
    ----------
    world : SearchTrackWorld
        The world to expose.
    index : int
        The robot whose view this is, in robot order (0: the robot of a single-robot world).
    """

    __slots__ = ("_world", "_index")

    def __init__(self, world: SearchTrackWorld, index: int = 0) -> None:
        if not 0 <= index < world.config.num_robots:
            raise ValueError(
                f"index must be a robot of the team, in [0, {world.config.num_robots}), "
                f"got {index!r}"
            )
        object.__setattr__(self, "_world", world)
        object.__setattr__(self, "_index", int(index))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"the robot's knowledge is read-only; cannot set {name!r}")

    def __repr__(self) -> str:
        return f"RobotKnowledge(t={self.t}, index={self._index}, robot={self.robot})"

    # ----------------------------------------------------------------- static facts
    @property
    def config(self) -> WorldConfig:
        """The world's options (a frozen dataclass)."""
        return self._world.config

    @property
    def graph(self) -> WorldGraph:
        """The world graph (a lattice, a user graph or a PRM; known to the robot in full)."""
        return self._world.graph

    # ------------------------------------------------------------------ robot state
    @property
    def t(self) -> int:
        """Steps taken in this episode."""
        return self._world.t

    @property
    def index(self) -> int:
        """This robot's place in robot order (0 for the robot of a single-robot world)."""
        return self._index

    @property
    def robot(self) -> int:
        """This robot's node."""
        return int(self._world.robots[self._index])

    @property
    def robots(self) -> np.ndarray:
        """``(R,)`` node of every robot of the team, in robot order (``robots[index] == robot``)."""
        return _read_only(self._world.robots)

    # --------------------------------------------------------------- what it knows
    @property
    def search_entropy(self) -> np.ndarray:
        """``(N,)`` search map: entropy of an undiscovered target being at each node."""
        return _read_only(self._world.search_entropy)

    @property
    def beliefs(self) -> np.ndarray:
        """``(M, N)`` belief of each target's position (zero rows: undiscovered)."""
        return _read_only(self._world.beliefs)

    @property
    def belief_entropies(self) -> np.ndarray:
        """``(M,)`` entropy of each belief."""
        return _read_only(self._world.belief_entropies)

    @property
    def known(self) -> np.ndarray:
        """``(M,)`` bool, true for each discovered target."""
        return _read_only(self._world.known)

    @property
    def n_discovered(self) -> int:
        """Targets discovered so far."""
        return self._world.n_discovered

    @property
    def detected_at(self) -> np.ndarray:
        """``(M,)`` the sensor's report of the last step: a target's node, or -1 (unseen)."""
        return _read_only(self._world.detected_at)

    # ------------------------------------------------------------- field of view
    @property
    def fov_nodes(self) -> np.ndarray:
        """Nodes in the current view (a team's: the union of its robots' views)."""
        return _read_only(self._world.fov_nodes)

    @property
    def fov_matrix(self) -> sp.csr_matrix:
        """``(N, N)`` boolean CSR: row k marks the nodes seen from node k (read-only arrays)."""
        fov = self._world.fov_matrix
        return sp.csr_matrix(
            (_read_only(fov.data), _read_only(fov.indices), _read_only(fov.indptr)),
            shape=fov.shape,
            copy=False,
        )

    @property
    def fov_dense(self) -> np.ndarray:
        """:attr:`fov_matrix` as a dense boolean array."""
        return _read_only(self._world.fov_dense)

    # -------------------------------------------------------------------- queries
    def action_mask(self) -> np.ndarray:
        """``(K,)`` bool, true for each move slot with a neighbour of this robot."""
        return _read_only(self._world.action_mask(self._index))

    def viewpoint_gains(self, w_search: float = 1.0, w_track: float = 1.0) -> np.ndarray:
        """``(N,)`` expected entropy one sensing from each node would remove, now.

        See :meth:`SearchTrackWorld.viewpoint_gains`; it reads only the robot's knowledge.
        """
        return _read_only(self._world.viewpoint_gains(w_search, w_track))

    def viewpoint_gains_after(
        self, seen: Sequence[int], w_search: float = 1.0, w_track: float = 1.0
    ) -> np.ndarray:
        """:meth:`viewpoint_gains` as if the views from ``seen`` had been sensed with
        nothing detected (:meth:`SearchTrackWorld.viewpoint_gains_after`)."""
        return _read_only(self._world.viewpoint_gains_after(seen, w_search, w_track))

    def target_xi(self) -> np.ndarray:
        """``(N,)`` summed entropy of the beliefs with support at each node (eq. 4.2)."""
        return _read_only(self._world.target_xi())
