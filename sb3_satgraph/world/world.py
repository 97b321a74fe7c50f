"""The search-and-track world: state and dynamics of one episode (MODEL.md 1-6, 11).

Independent of Gymnasium: :class:`SearchTrackWorld` is driven by ``reset(seed)`` and
``step(action)``; :mod:`sb3_satgraph.envs` wraps it into an environment. With
``num_robots > 1`` a team of robots moves at once and shares one search map and one set of
beliefs (MODEL.md 11).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sb3_satgraph.world import model
from sb3_satgraph.world.config import WorldConfig
from sb3_satgraph.world.graph import Action, LatticeGraph, OccupancyGrid, WorldGraph
from sb3_satgraph.world.maps import cluttered_map, empty_map
from sb3_satgraph.world.motion import TargetMotion
from sb3_satgraph.world.sensing import field_of_view
from sb3_satgraph.world.sources import prm_graph
from sb3_satgraph.world.sparse import csr_with_values

#: Independent random streams of one episode, each spawned from the episode seed. The
#: targets have their own stream (MODEL.md 3, common random numbers): whatever the robot
#: does, the same seed gives the same target trajectories.
_STREAMS = ("map", "scenario", "targets", "detection")


@dataclass(frozen=True)
class StepResult:
    """Outcome of one :meth:`SearchTrackWorld.step`.

    ``invalid_action`` is true when any robot's move was masked; ``invalid_actions`` holds
    the flag of each robot, in robot order.
    """

    reward: float
    terminated: bool
    truncated: bool
    invalid_action: bool
    invalid_actions: tuple[bool, ...] = ()


class SearchTrackWorld:
    """Robots searching for and tracking random-walking targets on a world graph.

    One robot by default (the thesis); ``config.num_robots`` robots form a team that moves
    at once, senses with the union of its fields of view and shares the maps (MODEL.md 11).

    Parameters
    ----------
    config : WorldConfig
        The validated options.

    Attributes
    ----------
    graph : WorldGraph
        This episode's graph (MODEL.md 12): a :class:`LatticeGraph` by default, a user
        graph, or a PRM (rebuilt on every reset for generated maps and PRMs).
    robots : numpy.ndarray
        ``(R,)`` int64 node of each robot, in robot order.
    robot : int
        The first robot's node, ``robots[0]`` (the robot, when R = 1); settable.
    targets : numpy.ndarray
        ``(M,)`` true nodes of the targets.
    known : numpy.ndarray
        ``(M,)`` bool, targets discovered so far.
    search_entropy : numpy.ndarray
        ``(N,)`` search map H in bits.
    beliefs : numpy.ndarray
        ``(M, N)`` beliefs; rows of undiscovered targets are zero.
    belief_entropies : numpy.ndarray
        ``(M,)`` entropy of each belief in bits (0 for undiscovered targets).
    fov_nodes : numpy.ndarray
        Nodes seen at the last sensing, sorted: the union of the robots' fields of view.
    detected_at : numpy.ndarray
        ``(M,)`` node where each target was detected at the last sensing, -1 if not.
    t : int
        Steps taken in this episode.
    """

    def __init__(self, config: WorldConfig) -> None:
        self.config = config
        self._user_graph: WorldGraph | None = None
        self._user_fov = None
        if config.user_graph is not None:
            self._user_graph = config.user_graph
        elif config.user_map is not None and config.is_lattice:
            self._user_graph = config.user_lattice()
        if self._user_graph is not None:
            self._user_fov = field_of_view(
                self._user_graph, config.sensor_range, config.line_of_sight
            )
        self.graph: WorldGraph | None = None

    # ----------------------------------------------------------------------------- reset
    def reset(self, seed: int | np.random.SeedSequence) -> None:
        """Start a new episode fully determined by ``seed``."""
        cfg = self.config
        sequence = (
            seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        )
        rngs = dict(
            zip(_STREAMS, (np.random.default_rng(s) for s in sequence.spawn(4)), strict=True)
        )
        self._target_rng = rngs["targets"]
        self._detection_rng = rngs["detection"]

        if self._user_graph is not None:
            self.graph, self._fov = self._user_graph, self._user_fov
        else:
            occupancy = cfg.map_occupancy
            if occupancy is None:
                if cfg.obstacles == "empty":
                    occupied = empty_map(cfg.grid_size)
                else:
                    occupied = cluttered_map(cfg.grid_size, cfg.obstacle_density, rngs["map"])
            if cfg.is_lattice:
                k = None if cfg.num_slots == len(Action) else cfg.num_slots
                self.graph = LatticeGraph(occupied, cfg.resolution, max_degree=k)
            else:
                if occupancy is None:
                    half = -0.5 * cfg.resolution
                    occupancy = OccupancyGrid(occupied, cfg.resolution, (half, half))
                self.graph = prm_graph(
                    occupancy,
                    cfg.prm_nodes,
                    cfg.prm_k,
                    cfg.prm_radius,
                    cfg.num_slots,
                    rngs["map"],
                    spacing=cfg.resolution,
                )
            self._fov = field_of_view(self.graph, cfg.sensor_range, cfg.line_of_sight)
        n = self.graph.num_nodes
        if n < cfg.num_robots:
            raise ValueError(
                f"num_robots={cfg.num_robots} needs as many distinct free start nodes, but "
                f"this map has only {n} free nodes"
            )

        scenario = rngs["scenario"]
        low, high = cfg.num_targets
        self.num_targets = int(scenario.integers(low, high + 1))
        first_robot = int(scenario.integers(n))
        self.search_init = cfg.search_init
        if cfg.search_init == "mixed":
            self.search_init = ("sparse", "dense")[int(scenario.integers(2))]
        if not cfg.has_search:
            # Every target is known: no undiscovered target can be anywhere.
            self.search_entropy = np.zeros(n)
        elif self.search_init == "dense":
            self.search_entropy = np.ones(n)
        else:
            self.search_entropy = (scenario.random(n) < cfg.sparse_density).astype(np.float64)
        self.robots = self._start_nodes(scenario, first_robot, n)

        m = self.num_targets
        self.targets = self._target_rng.integers(n, size=m).astype(np.int64)
        motion_rng = None
        if cfg.target_motion != "random_walk":
            # A child of the targets' stream: the random walk's own draws stay as they are.
            seeds = self._target_rng.bit_generator.seed_seq.spawn(1)[0]
            motion_rng = np.random.default_rng(seeds)
        self._motion = TargetMotion(
            cfg.target_motion,
            self.graph.neighbors,
            self.graph.positions,
            cfg.p_keep,
            cfg.evade_range,
            motion_rng,
            self.graph.walk_degree,
        )
        #: Persistent targets' headings (radians clockwise from north), else None.
        self.target_headings = self._motion.place(m)
        self.beliefs = np.zeros((m, n))
        self.known = np.zeros(m, dtype=bool)
        if not cfg.has_search:
            self.known[:] = True
            self.beliefs[np.arange(m), self.targets] = 1.0
        self.t = 0
        # Dense look-up "is node b seen from node k" for small maps; CSR rows otherwise.
        self._fov_dense = self._fov.toarray() if n <= 4096 else None
        self._fov_float = csr_with_values(self._fov, self._fov.data.astype(np.float64))
        self._beliefs_changed()
        #: What is known before the first sensing: the search map's total (reference of
        #: the entropy decrease rate) and the beliefs (the no-observation counterfactual).
        self.initial_search_entropy = float(self.search_entropy.sum())
        self.prior_known = self.known.copy()
        self.prior_beliefs = self.beliefs.copy()
        self._sense()
        self.search_entropy_total = float(self.search_entropy.sum())

    def _start_nodes(self, scenario: np.random.Generator, first: int, n: int) -> np.ndarray:
        """``(R,)`` distinct start nodes: ``first``, then the other robots' (MODEL.md 11).

        Robots 1 .. R-1 are drawn last from the scenario stream, after the search map, so
        that a seed gives the same map, targets, search map and first start whatever R is.
        Each draws uniform nodes until it hits one no earlier robot holds (rejection): the
        starts are uniform over ordered tuples of distinct nodes. R = 1 draws nothing.
        """
        robots = [first]
        while len(robots) < self.config.num_robots:
            node = int(scenario.integers(n))
            if node not in robots:
                robots.append(node)
        return np.array(robots, dtype=np.int64)

    @property
    def robot(self) -> int:
        """The first robot's node (the robot of a single-robot world)."""
        return int(self.robots[0])

    @robot.setter
    def robot(self, node: int) -> None:
        self.robots[0] = node

    # ------------------------------------------------------------------------------ step
    def step(self, action: int | Action | Sequence[int]) -> StepResult:
        """Advance one move of every robot, in the order of MODEL.md 2 and 11.

        Parameters
        ----------
        action : int or sequence of int
            A move slot in ``0 .. K-1`` (on the lattice an
            :class:`~sb3_satgraph.world.graph.Action`) for one robot, or one per robot in
            robot order (any R). A masked move leaves that robot in place.
        """
        cfg = self.config
        search_before = self.search_entropy_total
        track_before = self.track_entropy_total

        moves = self._moves(action)
        nxt = self.graph.neighbors[self.robots, moves]
        invalid = nxt < 0
        self.robots = np.where(invalid, self.robots, nxt)

        if (self.t + 1) % cfg.n_vel == 0:
            self._target_tick()
        self._sense()
        self.t += 1
        self.search_entropy_total = float(self.search_entropy.sum())

        reward = 0.0
        if cfg.has_search:
            reward += cfg.w_search * (search_before - self.search_entropy_total)
        if cfg.has_track:
            reward += cfg.w_track * (track_before - self.track_entropy_total)
        terminated = not cfg.has_track and bool(self.search_entropy.max() < cfg.h_term)
        truncated = not terminated and self.t >= cfg.max_steps
        flags = tuple(invalid.tolist())
        return StepResult(reward * cfg.reward_scale, terminated, truncated, any(flags), flags)

    def _moves(self, action: int | Action | Sequence[int]) -> np.ndarray:
        """``(R,)`` int64 directions from ``step``'s argument (shape checked, not values:
        the envs validate their actions)."""
        r = self.config.num_robots
        moves = np.asarray(action, dtype=np.int64)
        if moves.ndim == 0:
            if r != 1:
                raise ValueError(
                    f"num_robots={r}: step takes a sequence of {r} actions, one per robot, "
                    f"got the single action {action!r}"
                )
            return moves.reshape(1)
        if moves.shape != (r,):
            raise ValueError(
                f"num_robots={r}: step takes one action per robot, shape ({r},), got {action!r}"
            )
        return moves

    def _target_tick(self) -> None:
        self.targets, self.target_headings = self._motion.tick(
            self._target_rng, self.targets, self.target_headings, self.robots
        )
        if self.config.has_search:
            self.search_entropy = model.diffuse_search_map(
                self.search_entropy, self.graph.mean_adjacency, self.config.diffusion_coef
            )
        if self.known.any():
            self.beliefs = model.predict_beliefs(self.beliefs, self.graph.transition_t)
            self._beliefs_changed()

    def _beliefs_changed(self) -> None:
        # Entropies and xi are read every step but change only with the beliefs: cache them.
        self.belief_entropies = model.belief_entropy(self.beliefs)
        self.track_entropy_total = float(self.belief_entropies.sum())
        self._xi = None

    def _sense(self) -> None:
        self._gain_cache: dict[tuple[float, float], np.ndarray] = {}  # the state changes
        fov, robots = self._fov, self.robots
        views = [fov.indices[fov.indptr[k] : fov.indptr[k + 1]] for k in robots]
        # The team's view F is the union of the robots' (one robot: its own row, sorted).
        self.fov_nodes = views[0] if len(views) == 1 else np.unique(np.concatenate(views))
        # covers[i, j]: target j lies in robot i's view.
        if self._fov_dense is not None:
            covers = self._fov_dense[robots[:, None], self.targets[None, :]]
        else:
            covers = np.zeros((len(robots), self.num_targets), dtype=bool)
            in_view = np.zeros(self.graph.num_nodes, dtype=bool)
            for i, view in enumerate(views):
                in_view[view] = True
                covers[i] = in_view[self.targets]
                in_view[view] = False
        if self.config.p_detect < 1.0:
            # One draw per robot and target every step, whether in view or not, keeps the
            # stream aligned across agents (common random numbers for detection too). Row i
            # holds robot i's draws: the same numbers as R calls of random(M) in robot order.
            draws = self._detection_rng.random((len(robots), self.num_targets))
            covers &= draws < self.config.p_detect
        # Detected when at least one robot covering the target detects it.
        seen = covers.any(axis=0)
        self.detected_at = detected_at = np.where(seen, self.targets, -1)
        self.search_entropy[self.fov_nodes] = 0.0
        self.known |= seen
        if self.known.any():
            updated = model.update_beliefs(
                self.beliefs, self.known, self.fov_nodes, detected_at, self.config.p_detect
            )
            if updated is not self.beliefs:
                self.beliefs = updated
                self._beliefs_changed()

    # ------------------------------------------------------------------------- queries
    @property
    def n_discovered(self) -> int:
        """Targets discovered so far (all of them in ``track``)."""
        return int(self.known.sum())

    @property
    def fov_matrix(self):
        """``(N, N)`` boolean CSR: row k marks the nodes seen from node k."""
        return self._fov

    @property
    def fov_dense(self) -> np.ndarray:
        """:attr:`fov_matrix` as a dense boolean array (built on first use)."""
        if self._fov_dense is None:
            self._fov_dense = self._fov.toarray()
        return self._fov_dense

    def action_mask(self, robot: int = 0) -> np.ndarray:
        """``(K,)`` bool, true for each move slot with a neighbour of robot ``robot`` (an
        index in robot order; the first robot by default). On the lattice: the directions
        with a free neighbour."""
        return self.graph.neighbors[self.robots[robot]] >= 0

    def viewpoint_gains(self, w_search: float = 1.0, w_track: float = 1.0) -> np.ndarray:
        """``(N,)`` expected entropy (bits) one sensing from each node would remove, now.

        The same for every robot (it depends on the shared maps, not on where the robots
        are). Search: the search entropy in that node's view. Tracking: each discovered
        target's expected information gain
        (:func:`~sb3_satgraph.world.model.expected_entropy_after_sensing`). Weighted by
        ``w_search`` / ``w_track``; the greedy planner and the ``view_gain`` observation
        channel both read this.
        """
        # Read by both the observation (view_gain / reach_gain) and the greedy planner in
        # the same step: computed once per step and weights, returned as a copy.
        key = (float(w_search), float(w_track))
        if key in self._gain_cache:
            return self._gain_cache[key].copy()
        cfg = self.config
        known = np.flatnonzero(self.known)
        gain = model.viewpoint_gains(
            self._fov_float,
            self.search_entropy if cfg.has_search else None,
            self.beliefs[known] if cfg.has_track else None,
            self.belief_entropies[known],
            cfg.p_detect,
            w_search,
            w_track,
        )
        self._gain_cache[key] = gain
        return gain.copy()

    def viewpoint_gains_after(
        self, seen: Sequence[int], w_search: float = 1.0, w_track: float = 1.0
    ) -> np.ndarray:
        """``(N,)`` :meth:`viewpoint_gains` as if the views from the nodes ``seen`` had
        been sensed first, in that order, with nothing detected (the search map zeroed
        there, each discovered target's belief conditioned on a miss there, with the
        world model's own update). The world is not changed. Team greedy scores robot i
        with the goals of the robots before it; ``team_aware_channels`` with the other
        robots' nodes."""
        if not len(seen):
            return self.viewpoint_gains(w_search, w_track)
        cfg = self.config
        fov = self.fov_matrix
        search = self.search_entropy.copy()
        beliefs, known = self.beliefs, self.known
        nothing = np.full(len(known), -1, dtype=np.int64)
        for node in seen:
            view = fov.indices[fov.indptr[node] : fov.indptr[node + 1]]
            search[view] = 0.0
            if known.any():
                beliefs = model.update_beliefs(beliefs, known, view, nothing, cfg.p_detect)
        rows = np.flatnonzero(known)
        return model.viewpoint_gains(
            fov,
            search if cfg.has_search else None,
            beliefs[rows] if cfg.has_track else None,
            None,
            cfg.p_detect,
            w_search,
            w_track,
        )

    def target_xi(self) -> np.ndarray:
        """``xi_k = sum_j H(B_j) [p_jk > 0]`` over discovered targets (thesis eq. 4.2)."""
        if self._xi is None:
            self._xi = model.target_xi(self.beliefs, self.belief_entropies)
        return self._xi
