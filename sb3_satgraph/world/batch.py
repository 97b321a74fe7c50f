"""B episodes of the world stepped together in array operations (MODEL.md 1-6).

:class:`BatchedWorld` holds B single-robot episodes of one :class:`WorldConfig`, each with
its own map, targets and seed. Their nodes lie end to end on one axis
(:class:`~sb3_satgraph.world.segments.Segments`): the search maps are one ``(N_total,)``
vector, target slot j of every episode one row of the ``(M_max, N_total)`` beliefs, and the
operators (mean adjacency, random-walk transition, fields of view) one block-diagonal
sparse matrix each. A step is then a handful of array operations for the whole batch,
through the same functions of :mod:`sb3_satgraph.world.model` as the single world.

Each slot keeps a :class:`~sb3_satgraph.world.world.SearchTrackWorld`: a reset is that
world's own reset (map, graph, fields of view, start, targets and first sensing come from
the single world's code), and the slot's target and detection streams are that world's, so
a seed gives the episode it gives :class:`SearchTrackWorld`. Node by node the batched
products sum in the single world's order; sums over an episode's nodes (totals, entropies,
normalisations) may round differently, within 1e-12 (tests/test_batch_world.py).

:meth:`BatchedWorld.episode` views one slot under the attribute names of a
``SearchTrackWorld`` (:class:`BatchedEpisodeView`), for code that reads single episodes.

Limits: one robot per episode (teams step one episode at a time); every slot has the same
config.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sb3_satgraph.world import model
from sb3_satgraph.world.config import WorldConfig
from sb3_satgraph.world.segments import Segments, block_diagonal
from sb3_satgraph.world.world import SearchTrackWorld

#: Largest batch: memory grows with B x M_max x N.
MAX_BATCH = 4096


@dataclass(frozen=True)
class BatchStepResult:
    """Outcome of one :meth:`BatchedWorld.step`, one entry per slot (``(B,)`` arrays)."""

    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    invalid_action: np.ndarray


class BatchedWorld:
    """B single-robot search-and-track episodes stepped in one array step.

    Parameters
    ----------
    config : WorldConfig
        The validated options, shared by every slot (``num_robots`` must be 1).
    num_episodes : int
        B, the number of slots, 1 .. :data:`MAX_BATCH`.

    Attributes
    ----------
    worlds : list of SearchTrackWorld
        One per slot: resets a slot and owns its random streams. Between resets its arrays
        are those of the slot's first sensing, not the current state (read this object's).
    segments : Segments
        Where each slot's nodes lie on the node axis.
    search_entropy : numpy.ndarray
        ``(N_total,)`` the search maps end to end.
    beliefs : numpy.ndarray
        ``(M_max, N_total)``; row j, slot b's segment: the belief of slot b's target j
        (zero for an undiscovered target or an empty slot).
    belief_entropies : numpy.ndarray
        ``(M_max, B)`` bits.
    known, present : numpy.ndarray
        ``(B, M_max)`` bool: discovered; slot holds a target (``j < num_targets[b]``).
    targets : numpy.ndarray
        ``(B, M_max)`` int64 node of each target in its episode's graph (0 where absent).
    robots : numpy.ndarray
        ``(B,)`` int64 robot node in its episode's graph.
    detected_at : numpy.ndarray
        ``(B, M_max)`` episode node where each target was detected at the last sensing,
        -1 if not.
    fov_nodes : list of numpy.ndarray
        Each slot's nodes seen at the last sensing (its own graph's numbering).
    t, num_targets : numpy.ndarray
        ``(B,)`` int64 steps taken and target count of each episode.
    search_entropy_total, track_entropy_total : numpy.ndarray
        ``(B,)`` float64 totals in bits.
    """

    def __init__(self, config: WorldConfig, num_episodes: int) -> None:
        if config.num_robots != 1:
            raise ValueError(
                f"num_robots={config.num_robots}: the batched world steps single-robot "
                "episodes; a team steps one episode at a time (SATGraphTeamEnv)"
            )
        if isinstance(num_episodes, bool) or not isinstance(num_episodes, (int, np.integer)):
            raise ValueError(f"num_episodes must be an int, got {num_episodes!r}")
        if not 1 <= num_episodes <= MAX_BATCH:
            raise ValueError(f"num_episodes must be in [1, {MAX_BATCH}], got {num_episodes}")
        self.config = config
        self.num_episodes = int(num_episodes)
        self.max_targets = config.max_targets
        self.worlds = [SearchTrackWorld(config) for _ in range(self.num_episodes)]
        self.segments: Segments | None = None

    # ----------------------------------------------------------------------------- reset
    def reset(
        self,
        seeds: Sequence[int | np.random.SeedSequence],
        slots: Sequence[int] | None = None,
    ) -> None:
        """Start new episodes in ``slots`` (all by default), slot ``slots[i]`` from
        ``seeds[i]``; the others go on where they are."""
        slots = list(range(self.num_episodes)) if slots is None else [int(s) for s in slots]
        if len(seeds) != len(slots):
            raise ValueError(
                f"reset needs one seed per slot: {len(slots)} slots, {len(seeds)} seeds"
            )
        if self.segments is None and len(slots) != self.num_episodes:
            raise ValueError("the first reset must start every slot (slots=None)")
        for slot, seed in zip(slots, seeds, strict=True):
            if not 0 <= slot < self.num_episodes:
                raise ValueError(f"slot {slot} is out of range [0, {self.num_episodes})")
            self.worlds[slot].reset(seed)
        self._assemble(set(slots))

    def _assemble(self, fresh: set[int]) -> None:
        """Lay the slots out end to end again: fresh slots from their worlds, the others
        from the current arrays (a fresh map may have another node count)."""
        b_count, m_max = self.num_episodes, self.max_targets
        old = self.segments
        old_search = old.split(self.search_entropy) if old is not None else None
        old_beliefs = old.split(self.beliefs) if old is not None else None
        old_views = self.fov_nodes if old is not None else None
        worlds = self.worlds
        self.segments = segments = Segments([w.graph.num_nodes for w in worlds])
        search, beliefs = [], []
        if old is None:
            self.known = np.zeros((b_count, m_max), dtype=bool)
            self.targets = np.zeros((b_count, m_max), dtype=np.int64)
            self.detected_at = np.full((b_count, m_max), -1, dtype=np.int64)
            self.robots = np.zeros(b_count, dtype=np.int64)
            self.t = np.zeros(b_count, dtype=np.int64)
            self.num_targets = np.zeros(b_count, dtype=np.int64)
            self.search_entropy_total = np.zeros(b_count)
            self.track_entropy_total = np.zeros(b_count)
            self.headings = [None] * b_count
        for b, world in enumerate(worlds):
            if b in fresh:
                search.append(world.search_entropy)
                rows = np.zeros((m_max, world.graph.num_nodes))
                rows[: world.num_targets] = world.beliefs
                beliefs.append(rows)
                m = world.num_targets
                self.known[b] = False
                self.known[b, :m] = world.known
                self.targets[b] = 0
                self.targets[b, :m] = world.targets
                self.detected_at[b] = -1
                self.detected_at[b, :m] = world.detected_at
                self.robots[b] = world.robot
                self.t[b] = world.t
                self.num_targets[b] = m
                self.search_entropy_total[b] = world.search_entropy_total
                self.headings[b] = world.target_headings
            else:
                search.append(old_search[b])
                beliefs.append(old_beliefs[b])
        self.search_entropy = np.concatenate(search)
        self.beliefs = np.ascontiguousarray(np.concatenate(beliefs, axis=1))
        self.present = np.arange(m_max)[None, :] < self.num_targets[:, None]
        graphs = [w.graph for w in worlds]
        self.mean_adjacency = block_diagonal([g.mean_adjacency for g in graphs])
        self.transition_t = block_diagonal([g.transition_t for g in graphs])
        self.fov = block_diagonal([w.fov_matrix for w in worlds])
        self.fov_float = self.fov.astype(np.float64)
        offsets = segments.starts[:, None]
        self.neighbors = np.concatenate(
            [np.where(g.neighbors >= 0, g.neighbors + offsets[b], -1) for b, g in enumerate(graphs)]
        )
        self._beliefs_changed()
        # Slots that go on keep their last view (in the new numbering).
        views = [
            (w.fov_nodes if b in fresh else old_views[b]) + segments.starts[b]
            for b, w in enumerate(worlds)
        ]
        self._view_nodes = np.concatenate(views)
        self._view_counts = np.array([len(v) for v in views], dtype=np.int64)
        self._gain_cache: dict[tuple[float, float], np.ndarray] = {}
        # The beliefs' information gains, kept column by column: only the (slot, target)
        # pairs whose belief changed since (stale) are computed again.
        self._information: np.ndarray | None = None
        self._stale = np.ones((b_count, m_max), dtype=bool)

    # ------------------------------------------------------------------------------ step
    def step(self, actions: Sequence[int] | np.ndarray) -> BatchStepResult:
        """Advance every slot one move, in the order of MODEL.md 2.

        Parameters
        ----------
        actions : array_like of int
            ``(B,)`` move slots in ``0 .. K-1``; a masked move leaves that robot in place.
        """
        cfg = self.config
        moves = np.asarray(actions, dtype=np.int64)
        if moves.shape != (self.num_episodes,):
            raise ValueError(
                f"actions must hold one move per slot, shape ({self.num_episodes},), "
                f"got shape {moves.shape}"
            )
        if ((moves < 0) | (moves >= cfg.num_slots)).any():
            raise ValueError(f"actions must be in [0, {cfg.num_slots}), got {moves.tolist()}")
        search_before = self.search_entropy_total
        track_before = self.track_entropy_total

        here = self.segments.starts + self.robots
        nxt = self.neighbors[here, moves]
        invalid = nxt < 0
        self.robots = np.where(invalid, here, nxt) - self.segments.starts

        ticking = (self.t + 1) % cfg.n_vel == 0
        if ticking.any():
            self._target_tick(ticking)
        self._sense()
        self.t = self.t + 1
        self.search_entropy_total = self.segments.sums(self.search_entropy)

        rewards = np.zeros(self.num_episodes)
        if cfg.has_search:
            rewards += cfg.w_search * (search_before - self.search_entropy_total)
        if cfg.has_track:
            rewards += cfg.w_track * (track_before - self.track_entropy_total)
        if cfg.has_track:
            terminated = np.zeros(self.num_episodes, dtype=bool)
        else:
            terminated = self.segments.maxima(self.search_entropy) < cfg.h_term
        truncated = ~terminated & (self.t >= cfg.max_steps)
        return BatchStepResult(rewards * cfg.reward_scale, terminated, truncated, invalid)

    def _target_tick(self, ticking: np.ndarray) -> None:
        """A target tick in the ticking slots: motion, diffusion, prediction (MODEL.md 3-5)."""
        cfg = self.config
        slots = np.flatnonzero(ticking)
        if cfg.target_motion == "random_walk":
            # Each slot draws from its own stream; the moves are one gather for all.
            draws = np.zeros(self.targets.shape, dtype=np.int64)
            counts = self.num_targets.tolist()
            for b in slots.tolist():
                world = self.worlds[b]
                draws[b, : counts[b]] = world._motion.walk_draws(world._target_rng, counts[b])
            starts = self.segments.starts[:, None]
            nxt = self.neighbors[starts + self.targets, np.maximum(draws - 1, 0)]
            moved = (draws > 0) & (nxt >= 0)
            self.targets = np.where(moved, nxt - starts, self.targets)
        else:
            for b in slots:
                world, m = self.worlds[b], self.num_targets[b]
                targets, self.headings[b] = world._motion.tick(
                    world._target_rng, self.targets[b, :m], self.headings[b], self.robots[b : b + 1]
                )
                self.targets[b, :m] = targets
        every = len(slots) == self.num_episodes
        node_ticks = None if every else self.segments.spread(ticking)
        if cfg.has_search:
            diffused = model.diffuse_search_map(
                self.search_entropy, self.mean_adjacency, cfg.diffusion_coef
            )
            self.search_entropy = (
                diffused if every else np.where(node_ticks, diffused, self.search_entropy)
            )
        if (self.known & ticking[:, None]).any():
            predicted = model.predict_beliefs(self.beliefs, self.transition_t)
            self.beliefs = predicted if every else np.where(node_ticks, predicted, self.beliefs)
            before = self.belief_entropies
            self._beliefs_changed()
            # The entropies are summed afresh for every slot, also where only the closed
            # form of a miss had updated them: a changed last bit makes the gains stale.
            self._stale |= (self.known & ticking[:, None]) | (self.belief_entropies != before).T

    def _beliefs_changed(self) -> None:
        self.belief_entropies = model.belief_entropy(self.beliefs, self.segments)
        self._entropies_changed()

    def _entropies_changed(self) -> None:
        self.track_entropy_total = self.belief_entropies.sum(axis=0)
        self._xi = None

    def _sense(self) -> None:
        """Every slot's sensing (MODEL.md 5): field of view, detections, map and beliefs."""
        cfg, segments = self.config, self.segments
        self._gain_cache = {}
        fov = self.fov
        here = segments.starts + self.robots
        first, last = fov.indptr[here], fov.indptr[here + 1]
        counts = last - first
        # The rows of the robots' views, end to end: each slot's view, in row order.
        ends = np.cumsum(counts)
        positions = np.arange(ends[-1]) + np.repeat(first - (ends - counts), counts)
        view_nodes = fov.indices[positions].astype(np.int64)
        in_view = np.zeros(segments.total, dtype=bool)
        in_view[view_nodes] = True
        global_targets = segments.starts[:, None] + self.targets
        covers = in_view[global_targets] & self.present
        if cfg.p_detect < 1.0:
            # One draw per target every step, as the single world draws (random((1, M))).
            for b, world in enumerate(self.worlds):
                m = self.num_targets[b]
                draws = world._detection_rng.random((1, m))
                covers[b, :m] &= draws[0] < cfg.p_detect
        self.detected_at = np.where(covers, self.targets, -1)
        self.search_entropy[view_nodes] = 0.0
        self._view_nodes, self._view_counts = view_nodes, counts
        self.known |= covers
        if self.known.any():
            detected = np.where(covers, global_targets, -1)
            # The batch owns its beliefs (no view of them is handed out): updated in place.
            changed, self.belief_entropies = model.update_segmented_beliefs(
                self.beliefs,
                self.known.T,
                view_nodes,
                detected.T,
                cfg.p_detect,
                segments,
                self.belief_entropies,
                counts,
            )
            if changed.any():
                self._stale |= changed.T
                self._entropies_changed()

    # ------------------------------------------------------------------------- queries
    @property
    def fov_nodes(self) -> list[np.ndarray]:
        """Each slot's nodes seen at the last sensing, sorted, in its graph's numbering."""
        local = self._view_nodes - np.repeat(self.segments.starts, self._view_counts)
        return np.split(local, np.cumsum(self._view_counts)[:-1])

    @property
    def n_discovered(self) -> np.ndarray:
        """``(B,)`` targets discovered so far in each slot."""
        return self.known.sum(axis=1)

    def action_masks(self) -> np.ndarray:
        """``(B, K)`` bool, true for each move slot with a neighbour."""
        return self.neighbors[self.segments.starts + self.robots] >= 0

    def viewpoint_gains(self, w_search: float = 1.0, w_track: float = 1.0) -> np.ndarray:
        """``(N_total,)`` :meth:`SearchTrackWorld.viewpoint_gains` of every slot, end to end."""
        key = (float(w_search), float(w_track))
        if key in self._gain_cache:
            return self._gain_cache[key].copy()
        cfg = self.config
        track = cfg.has_track and w_track and self.known.any()
        gain = model.viewpoint_gains(
            self.fov_float,
            self.search_entropy if cfg.has_search else None,
            self.beliefs if track else None,
            self.belief_entropies,
            cfg.p_detect,
            w_search,
            w_track,
            self.segments,
            self._information_gains() if track else None,
        )
        self._gain_cache[key] = gain
        return gain.copy()

    def _information_gains(self) -> np.ndarray:
        """``(N_total, M)`` :func:`~sb3_satgraph.world.model.information_gains` of every
        slot's beliefs now, the columns of unchanged beliefs kept from the last call."""
        self._information = model.information_gains(
            self.beliefs,
            self.fov_float,
            self.config.p_detect,
            self.belief_entropies,
            self.segments,
            self._information,
            self._stale,
        )
        self._stale[:] = False
        return self._information

    def target_xi(self) -> np.ndarray:
        """``(N_total,)`` :meth:`SearchTrackWorld.target_xi` of every slot, end to end."""
        if self._xi is None:
            self._xi = model.target_xi(self.beliefs, self.belief_entropies, self.segments)
        return self._xi

    def episode(self, slot: int) -> BatchedEpisodeView:
        """A read-only view of slot ``slot`` under the names of a
        :class:`~sb3_satgraph.world.world.SearchTrackWorld`
        (:class:`BatchedEpisodeView`)."""
        if isinstance(slot, bool) or not isinstance(slot, (int, np.integer)):
            raise ValueError(f"slot must be an int, got {slot!r}")
        if not 0 <= slot < self.num_episodes:
            raise ValueError(f"slot {slot} is out of range [0, {self.num_episodes})")
        return BatchedEpisodeView(self, int(slot))


def _read_only(array: np.ndarray) -> np.ndarray:
    """A view of ``array`` that cannot be written through (``array`` stays writeable)."""
    view = array.view()
    view.flags.writeable = False
    return view


class BatchedEpisodeView:
    """One slot of a :class:`BatchedWorld` under the attribute names of a single-robot
    :class:`~sb3_satgraph.world.world.SearchTrackWorld`.

    Code that reads an episode's state from a ``SearchTrackWorld`` (the evaluation
    harness's recorder, :mod:`sb3_satgraph.evaluation.metrics`) reads a slot of the batch
    through this view without knowing about the batch. Every attribute is looked up when
    it is read: the current state comes from the batch arrays (slot ``slot``'s row,
    column or node segment), what is fixed for the episode (graph, priors) from the
    slot's ``SearchTrackWorld``. After the slot is reset the view shows the new episode.

    Arrays are read-only views of the batch's arrays, not copies: the batch updates some
    of them in place as it steps (``known``, ``beliefs``, ``search_entropy``), so copy one
    to keep it. Scalars are Python ints and floats, as the single world's.

    Parameters
    ----------
    batch : BatchedWorld
        The batch, reset at least once.
    slot : int
        The slot, ``0 .. B-1``.

    Attributes
    ----------
    config : WorldConfig
        The batch's config.
    slot : int
        The slot viewed.
    """

    def __init__(self, batch: BatchedWorld, slot: int) -> None:
        if batch.segments is None:
            raise ValueError("reset the batched world before viewing a slot")
        self._batch, self.slot = batch, slot
        self.config = batch.config

    def _nodes(self) -> slice:
        segments = self._batch.segments
        first = int(segments.starts[self.slot])
        return slice(first, first + int(segments.sizes[self.slot]))

    @property
    def _world(self) -> SearchTrackWorld:
        return self._batch.worlds[self.slot]

    # ------------------------------------------------------- fixed during the episode
    @property
    def graph(self):
        """The episode's graph (:class:`~sb3_satgraph.world.graph.WorldGraph`)."""
        return self._world.graph

    @property
    def num_targets(self) -> int:
        """M, the episode's target count."""
        return int(self._batch.num_targets[self.slot])

    @property
    def initial_search_entropy(self) -> float:
        """Search map total in bits before the first sensing."""
        return self._world.initial_search_entropy

    @property
    def prior_known(self) -> np.ndarray:
        """``(M,)`` bool, the targets known before the first sensing."""
        return _read_only(self._world.prior_known)

    @property
    def prior_beliefs(self) -> np.ndarray:
        """``(M, N)`` beliefs before the first sensing."""
        return _read_only(self._world.prior_beliefs)

    @property
    def search_init(self) -> str:
        """The episode's search map initialisation (``sparse`` or ``dense``)."""
        return self._world.search_init

    @property
    def fov_matrix(self):
        """``(N, N)`` boolean CSR: row k marks the nodes seen from node k."""
        return self._world.fov_matrix

    # ------------------------------------------------------------------ current state
    @property
    def t(self) -> int:
        """Steps taken in this episode."""
        return int(self._batch.t[self.slot])

    @property
    def robots(self) -> np.ndarray:
        """``(1,)`` int64 node of the robot."""
        return _read_only(self._batch.robots[self.slot : self.slot + 1])

    @property
    def robot(self) -> int:
        """The robot's node."""
        return int(self._batch.robots[self.slot])

    @property
    def targets(self) -> np.ndarray:
        """``(M,)`` true nodes of the targets."""
        return _read_only(self._batch.targets[self.slot, : self.num_targets])

    @property
    def known(self) -> np.ndarray:
        """``(M,)`` bool, targets discovered so far."""
        return _read_only(self._batch.known[self.slot, : self.num_targets])

    @property
    def detected_at(self) -> np.ndarray:
        """``(M,)`` node where each target was detected at the last sensing, -1 if not."""
        return _read_only(self._batch.detected_at[self.slot, : self.num_targets])

    @property
    def search_entropy(self) -> np.ndarray:
        """``(N,)`` search map in bits."""
        return _read_only(self._batch.search_entropy[self._nodes()])

    @property
    def beliefs(self) -> np.ndarray:
        """``(M, N)`` beliefs; rows of undiscovered targets are zero."""
        return _read_only(self._batch.beliefs[: self.num_targets, self._nodes()])

    @property
    def belief_entropies(self) -> np.ndarray:
        """``(M,)`` entropy of each belief in bits (0 for undiscovered targets)."""
        return _read_only(self._batch.belief_entropies[: self.num_targets, self.slot])

    @property
    def fov_nodes(self) -> np.ndarray:
        """Nodes seen at the last sensing, sorted."""
        return self._batch.fov_nodes[self.slot]

    @property
    def search_entropy_total(self) -> float:
        """Search map total in bits."""
        return float(self._batch.search_entropy_total[self.slot])

    @property
    def track_entropy_total(self) -> float:
        """Sum of the belief entropies in bits."""
        return float(self._batch.track_entropy_total[self.slot])

    @property
    def n_discovered(self) -> int:
        """Targets discovered so far."""
        return int(self._batch.known[self.slot].sum())

    def action_mask(self, robot: int = 0) -> np.ndarray:
        """``(K,)`` bool, true for each move slot with a neighbour of the robot (``robot``
        must be 0: one robot)."""
        if robot != 0:
            raise ValueError(f"robot {robot}: a slot of the batched world has one robot")
        return self.graph.neighbors[self.robot] >= 0
