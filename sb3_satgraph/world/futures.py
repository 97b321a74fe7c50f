"""Many possible futures of one episode, simulated together as arrays.

A planner that looks ahead cannot read the true targets: it draws *futures* from what the
robot knows (:func:`sample_futures`) and plays them forward (:class:`FutureSimulator`).
A future holds its own true targets (drawn from the beliefs and the search map), its own
search map, beliefs and robot; B futures are stacked along a leading axis and stepped with
the world model's functions (:mod:`sb3_satgraph.world.model`), so the maths is the one of
MODEL.md 2-6, with no observation built and no Python loop over futures.

What a future draws (MODEL.md 3-5):

* each discovered target's node from its belief;
* the number of targets M from the ``num_targets`` prior, conditioned on the ``d``
  discovered so far: ``P(M = m) ~ prior(m) C(m, d) (1 - u)^d u^(m - d)`` for
  ``m >= d``, with ``u`` the chance that a target is still undiscovered, as if each
  target had been discovered independently with probability ``1 - u``;
* each undiscovered target's node.

u and the undiscovered nodes come from the search map (u its mean, the nodes in
proportion to it, uniform when it is all zero), or, given an
:class:`UndiscoveredPosterior` that the planner keeps through the episode, from that
exact posterior of a target never detected.

One robot only: a team's futures would need every robot's plan (MODEL.md 11).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import special

from sb3_satgraph.world import model
from sb3_satgraph.world.config import WorldConfig
from sb3_satgraph.world.graph import WorldGraph


@dataclass
class FutureBatch:
    """The state of B futures, stacked along the first axis (arrays are owned, mutable).

    Attributes
    ----------
    robots : numpy.ndarray
        ``(B,)`` int64 robot node of each future.
    search_entropy : numpy.ndarray
        ``(B, N)`` search maps.
    beliefs : numpy.ndarray
        ``(B, M, N)`` beliefs; rows of targets not discovered (or not present) are zero.
    known : numpy.ndarray
        ``(B, M)`` bool, discovered targets.
    targets : numpy.ndarray
        ``(B, M)`` int64 true nodes of the future's targets (0 where ``present`` is false).
    present : numpy.ndarray
        ``(B, M)`` bool, slots holding a target in that future (M is the most a future has).
    t : int
        Steps taken in the episode (the same for every future).
    hidden_belief : numpy.ndarray or None
        ``(B, N)`` where a target not yet discovered would be, if the futures count such
        targets in expectation instead of drawing them (``None`` otherwise): predicted and
        conditioned on every miss like a discovered target's belief (MODEL.md 5).
    hidden_left : numpy.ndarray or None
        ``(B,)`` the probability that such a target is still undiscovered.
    terms : BeliefTerms or None
        What :class:`FutureSimulator` computed from the beliefs and keeps between steps
        (``None``: nothing yet). Valid only while the beliefs change through
        :meth:`FutureSimulator.step` alone.
    """

    robots: np.ndarray
    search_entropy: np.ndarray
    beliefs: np.ndarray
    known: np.ndarray
    targets: np.ndarray
    present: np.ndarray
    t: int
    hidden_belief: np.ndarray | None = None
    hidden_left: np.ndarray | None = None
    terms: BeliefTerms | None = None

    @property
    def size(self) -> int:
        """B, the number of futures."""
        return len(self.robots)

    def take(self, rows: np.ndarray) -> FutureBatch:
        """The futures ``rows`` (copies), e.g. to plan only those that need it."""

        def pick(array: np.ndarray | None) -> np.ndarray | None:
            return None if array is None else array[rows]

        return FutureBatch(
            pick(self.robots),
            pick(self.search_entropy),
            pick(self.beliefs),
            pick(self.known),
            pick(self.targets),
            pick(self.present),
            self.t,
            pick(self.hidden_belief),
            pick(self.hidden_left),
            None if self.terms is None else self.terms.take(rows),
        )

    def repeat(self, times: int) -> FutureBatch:
        """``times`` copies of the whole batch, one after the other (copy ``c`` of future
        ``k`` is row ``c * B + k``), so each copy can try another first move on the same
        futures (common random numbers)."""

        def tile(array: np.ndarray) -> np.ndarray:
            return np.tile(array, (times,) + (1,) * (array.ndim - 1))

        return FutureBatch(
            tile(self.robots),
            tile(self.search_entropy),
            tile(self.beliefs),
            tile(self.known),
            tile(self.targets),
            tile(self.present),
            self.t,
            None if self.hidden_belief is None else tile(self.hidden_belief),
            None if self.hidden_left is None else tile(self.hidden_left),
            None if self.terms is None else self.terms.repeat(times),
        )


@dataclass
class BeliefTerms:
    """The futures' belief entropies and information gains, kept between steps.

    Between two target ticks (``n_vel`` steps, 8 by default) a belief changes only when
    the robot's view holds some of its mass, so most of a future's beliefs are the same
    from one step to the next; :class:`FutureSimulator` computes these terms again only
    for the beliefs marked ``stale``. Each belief's numbers depend on that belief alone,
    so they are those of a fresh computation, bit for bit.

    Attributes
    ----------
    entropies : numpy.ndarray
        ``(B, M)`` entropy (bits) of every belief, 0 for the rows of undiscovered targets.
    gains : numpy.ndarray or None
        ``(N, B * M)`` the entropy one sensing from each viewpoint removes from each
        belief (:func:`~sb3_satgraph.world.model.information_gains`; column ``b * M + m``
        is future b's belief m, zero for undiscovered targets); ``None`` until asked for.
    stale_entropies, stale_gains : numpy.ndarray
        ``(B, M)`` bool, the beliefs changed since their entropy (gains) were computed.
    """

    entropies: np.ndarray
    gains: np.ndarray | None
    stale_entropies: np.ndarray
    stale_gains: np.ndarray

    @classmethod
    def empty(cls, size: int, slots: int) -> BeliefTerms:
        """Terms for ``size`` futures of ``slots`` targets, every belief stale."""
        return cls(
            np.zeros((size, slots)),
            None,
            np.ones((size, slots), dtype=bool),
            np.ones((size, slots), dtype=bool),
        )

    def mark(self, futures: np.ndarray | slice, slots: np.ndarray | slice) -> None:
        """The beliefs ``[futures, slots]`` have changed."""
        self.stale_entropies[futures, slots] = True
        self.stale_gains[futures, slots] = True

    def take(self, rows: np.ndarray) -> BeliefTerms:
        """The terms of the futures ``rows`` (copies), as :meth:`FutureBatch.take`."""
        gains = None
        if self.gains is not None:
            n, slots = len(self.gains), self.entropies.shape[1]
            gains = self.gains.reshape(n, -1, slots)[:, rows].reshape(n, -1)
        return BeliefTerms(
            self.entropies[rows], gains, self.stale_entropies[rows], self.stale_gains[rows]
        )

    def repeat(self, times: int) -> BeliefTerms:
        """``times`` copies one after the other, as :meth:`FutureBatch.repeat`."""

        def tile(array: np.ndarray) -> np.ndarray:
            return np.tile(array, (times, 1))

        gains = None if self.gains is None else np.tile(self.gains, (1, times))
        return BeliefTerms(
            tile(self.entropies), gains, tile(self.stale_entropies), tile(self.stale_gains)
        )


class UndiscoveredPosterior:
    """Where a target not yet discovered is, and the chance that one still is undiscovered.

    The exact posterior of one target that has never been detected (MODEL.md 3 and 5): its
    node uniform over the free nodes at reset, predicted ``B <- B T`` on every target tick
    and conditioned on every miss of the robots' fields of view, as a discovered target's
    belief is; ``still_hidden`` is the product of ``1 - P(detected now | not before)``
    over the steps, the chance that a given target has not been discovered. Targets are
    independent, so every undiscovered target has this belief. Unlike the search map
    (an entropy map whose diffusion and clip are not the targets' random walk, and which
    ``search_init="sparse"`` starts away from the uniform prior), it is a probability.

    A planner keeps one per episode: :meth:`start` after ``reset`` (whose sensing it
    applies), then :meth:`advance` once after every step, with the robots' new nodes.

    Parameters
    ----------
    config : WorldConfig
        The world's options (``n_vel``, ``p_detect``).
    graph : WorldGraph
        The episode's graph (its random walk).
    fov_dense : numpy.ndarray
        ``(N, N)`` bool fields of view, row k seen from node k.
    """

    def __init__(self, config: WorldConfig, graph: WorldGraph, fov_dense: np.ndarray) -> None:
        self.config, self.graph, self.fov_dense = config, graph, fov_dense
        self.belief = np.full(graph.num_nodes, 1.0 / max(graph.num_nodes, 1))
        self.still_hidden = 1.0
        self.t = 0

    def start(self, robots: np.ndarray) -> None:
        """The posterior after ``reset``: uniform, then the start's sensing (t = 0)."""
        n = self.graph.num_nodes
        self.belief = np.full(n, 1.0 / max(n, 1))
        self.still_hidden = 1.0
        self.t = 0
        self._sense(robots)

    def advance(self, robots: np.ndarray) -> None:
        """One step of the episode, the robots now at ``robots``: the target tick's
        prediction if step ``t`` is one, then the miss of their fields of view."""
        if (self.t + 1) % self.config.n_vel == 0:
            self.belief = model.predict_beliefs(self.belief[None, :], self.graph.transition_t)[0]
        self._sense(robots)
        self.t += 1

    def _sense(self, robots: np.ndarray) -> None:
        in_view = self.fov_dense[np.asarray(robots, dtype=np.int64)].any(axis=0)
        belief, found = model.miss_update(
            self.belief[None, :], in_view[None, :], self.config.p_detect
        )
        self.belief = belief[0]
        self.still_hidden *= 1.0 - float(found[0])


def num_targets_posterior(
    prior_range: tuple[int, int], discovered: int, hidden_share: float
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior of the number of targets given ``discovered`` found so far.

    Parameters
    ----------
    prior_range : (int, int)
        The uniform prior's bounds ``(low, high)`` (``num_targets``).
    discovered : int
        Targets discovered so far, d.
    hidden_share : float
        u in [0, 1]: the chance that a target is still undiscovered.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        The values m (from ``max(low, d)`` to ``max(high, d)``) and their probabilities.
    """
    low, high = int(prior_range[0]), int(prior_range[1])
    values = np.arange(max(low, discovered), max(high, discovered) + 1)
    u = min(max(float(hidden_share), 0.0), 1.0)
    hidden = values - discovered
    # log C(m, d) + d log(1 - u) + (m - d) log u, with 0 log 0 = 0 (u = 0: nothing hides).
    log_weight = special.gammaln(values + 1.0) - special.gammaln(hidden + 1.0)
    log_weight += special.xlogy(hidden, u) + special.xlogy(discovered, 1.0 - u)
    if not np.isfinite(log_weight).any():
        log_weight = np.where(hidden == 0, 0.0, -np.inf)
    weight = np.exp(log_weight - log_weight.max())
    return values, weight / weight.sum()


def _hidden_share(search_entropy: np.ndarray, undiscovered: UndiscoveredPosterior | None) -> float:
    """u of :func:`num_targets_posterior`: the posterior's ``still_hidden``, or without
    one the search map's mean."""
    if undiscovered is not None:
        return undiscovered.still_hidden
    return float(search_entropy.mean()) if len(search_entropy) else 0.0


def _hidden_weights(
    search_entropy: np.ndarray, undiscovered: UndiscoveredPosterior | None
) -> np.ndarray:
    """Where an undiscovered target is, up to a factor: the posterior's belief, or the
    search map (uniform when it is all zero)."""
    weights = search_entropy if undiscovered is None else undiscovered.belief
    return weights if weights.sum() > 0 else np.ones(len(weights))


def expected_hidden_targets(
    config: WorldConfig,
    search_entropy: np.ndarray,
    discovered: int,
    undiscovered: UndiscoveredPosterior | None = None,
) -> float:
    """The expected number of targets not yet discovered (0 unless the task is ``sat``),
    under :func:`num_targets_posterior`, u from ``undiscovered`` if given (else the
    search map's mean)."""
    if not (config.has_search and config.has_track) or not len(search_entropy):
        return 0.0
    values, probs = num_targets_posterior(
        config.num_targets, discovered, _hidden_share(search_entropy, undiscovered)
    )
    return float(((values - discovered) * probs).sum())


def sample_futures(
    config: WorldConfig,
    t: int,
    robot: int,
    search_entropy: np.ndarray,
    beliefs: np.ndarray,
    known: np.ndarray,
    num: int,
    rng: np.random.Generator,
    hidden_targets: bool = True,
    undiscovered: UndiscoveredPosterior | None = None,
) -> FutureBatch:
    """Draw ``num`` futures from what the robot knows (see the module's text).

    Parameters
    ----------
    config : WorldConfig
        The world's options (the ``num_targets`` prior, the task).
    t : int
        Steps taken so far.
    robot : int
        The robot's node.
    search_entropy : numpy.ndarray
        ``(N,)`` search map.
    beliefs, known : numpy.ndarray
        ``(M, N)`` beliefs and ``(M,)`` discovered flags of the robot's targets.
    num : int
        B, the number of futures.
    rng : numpy.random.Generator
        The planner's generator (never the world's streams).
    hidden_targets : bool
        Draw the targets not yet discovered (``sat``); without them a future holds only
        the discovered targets, for planners that count the undiscovered ones in
        expectation (:func:`expected_hidden_targets`).
    undiscovered : UndiscoveredPosterior, optional
        The exact posterior of an undiscovered target: their number and nodes are drawn
        from it instead of from the search map.
    """
    n = len(search_entropy)
    rows = np.flatnonzero(known)
    d = len(rows)
    if config.has_search and config.has_track and hidden_targets:
        values, probs = num_targets_posterior(
            config.num_targets, d, _hidden_share(search_entropy, undiscovered)
        )
        counts = rng.choice(values, size=num, p=probs)
    else:
        # Track: every target is known at reset; search: targets do not enter the
        # reward; or the undiscovered ones are left out.
        counts = np.full(num, d if config.has_track else 0)
    slots = max(int(counts.max()), d, 1)

    targets = np.zeros((num, slots), dtype=np.int64)
    present = np.arange(slots)[None, :] < counts[:, None]
    future_beliefs = np.zeros((num, slots, n))
    future_known = np.zeros((num, slots), dtype=bool)
    if d:
        known_beliefs = beliefs[rows]
        future_beliefs[:, :d] = known_beliefs[None]
        future_known[:, :d] = True
        # Inverse-CDF draws: one uniform per future and target.
        cdf = np.cumsum(known_beliefs, axis=1)
        draws = rng.random((num, d)) * cdf[:, -1][None, :]
        for j in range(d):
            targets[:, j] = np.searchsorted(cdf[j], draws[:, j], side="right")
        np.minimum(targets[:, :d], n - 1, out=targets[:, :d])
    hidden_belief = hidden_left = None
    if not hidden_targets and config.has_search and config.has_track:
        weights = _hidden_weights(search_entropy, undiscovered)
        hidden_belief = np.tile(weights / weights.sum(), (num, 1))
        hidden_left = np.ones(num)
    hidden = present & ~future_known
    if hidden.any():
        cdf = np.cumsum(_hidden_weights(search_entropy, undiscovered))
        draws = rng.random(int(hidden.sum())) * cdf[-1]
        targets[hidden] = np.minimum(np.searchsorted(cdf, draws, side="right"), n - 1)
    return FutureBatch(
        robots=np.full(num, robot, dtype=np.int64),
        search_entropy=np.tile(search_entropy, (num, 1)),
        beliefs=future_beliefs,
        known=future_known,
        targets=targets,
        present=present,
        t=int(t),
        hidden_belief=hidden_belief,
        hidden_left=hidden_left,
    )


class FutureSimulator:
    """Steps a :class:`FutureBatch` with the world's dynamics (MODEL.md 2-5).

    Parameters
    ----------
    config : WorldConfig
        The world's options.
    graph : WorldGraph
        The episode's graph (any world graph: its move slots and random walk).
    fov_dense : numpy.ndarray
        ``(N, N)`` bool, row k marks the nodes seen from node k (the world's field of view).

    Attributes
    ----------
    fov_matrix : scipy.sparse.csr_matrix
        The field of view as float64 CSR, for viewpoint gains.
    """

    def __init__(self, config: WorldConfig, graph: WorldGraph, fov_dense: np.ndarray) -> None:
        self.config = config
        self.graph = graph
        self.fov_dense = fov_dense
        self.fov_matrix = sp.csr_matrix(fov_dense, dtype=np.float64)

    def step(
        self,
        batch: FutureBatch,
        moves: np.ndarray,
        walk_draws: np.ndarray | None,
        detect_draws: np.ndarray | None = None,
    ) -> None:
        """One step of every future, in place: move, target tick, sense.

        Parameters
        ----------
        batch : FutureBatch
            The futures.
        moves : numpy.ndarray
            ``(B,)`` move slots; a masked move leaves the robot in place.
        walk_draws : numpy.ndarray or None
            ``(B, M)`` random-walk draws in ``0..d`` (0 = stay, ``i`` = slot ``i - 1``; d =
            ``graph.walk_degree``, 4 on the lattice) used if this step is a target tick;
            the caller draws them so that several first moves can share them.
        detect_draws : numpy.ndarray, optional
            ``(B, M)`` uniforms for ``p_detect < 1``.
        """
        cfg, graph = self.config, self.graph
        batch.robots = graph.move(batch.robots, moves)
        if (batch.t + 1) % cfg.n_vel == 0:
            moving = batch.present & (walk_draws > 0)
            batch.targets = np.where(
                moving, graph.move(batch.targets, np.maximum(walk_draws - 1, 0)), batch.targets
            )
            if cfg.has_search:
                # diffuse_search_map works on columns: (N, B) is B maps side by side.
                batch.search_entropy = model.diffuse_search_map(
                    batch.search_entropy.T, graph.mean_adjacency, cfg.diffusion_coef
                ).T
            if batch.hidden_belief is not None:
                batch.hidden_belief = model.predict_beliefs(batch.hidden_belief, graph.transition_t)
            if batch.known.any():
                b, m, n = batch.beliefs.shape
                batch.beliefs = model.predict_beliefs(
                    batch.beliefs.reshape(b * m, n), graph.transition_t
                ).reshape(b, m, n)
                if batch.terms is not None:
                    batch.terms.mark(slice(None), slice(None))
        self._sense(batch, detect_draws)
        batch.t += 1

    def _sense(self, batch: FutureBatch, detect_draws: np.ndarray | None) -> None:
        in_view = self.fov_dense[batch.robots]  # (B, N)
        batch.search_entropy[in_view] = 0.0
        covers = np.take_along_axis(in_view, batch.targets, axis=1) & batch.present
        if self.config.p_detect < 1.0:
            covers &= detect_draws < self.config.p_detect
        batch.known |= covers
        if batch.hidden_belief is not None:
            batch.hidden_belief, found = model.miss_update(
                batch.hidden_belief, in_view, self.config.p_detect
            )
            batch.hidden_left *= 1.0 - found
        if batch.known.any():
            # As update_beliefs: negative information for the known targets not detected
            # with mass in view (the only rows it changes), then a detected target's
            # belief is one-hot at its node.
            mass = np.einsum("bmn,bn->bm", batch.beliefs, in_view)
            f, j = np.nonzero(batch.known & ~covers & (mass > 0.0))
            if len(f):
                batch.beliefs[f, j] = model.miss_update(
                    batch.beliefs[f, j], in_view[f], self.config.p_detect
                )[0]
                if batch.terms is not None:
                    batch.terms.mark(f, j)
            f, j = np.nonzero(covers)
            batch.beliefs[f, j] = 0.0
            batch.beliefs[f, j, batch.targets[f, j]] = 1.0
            if batch.terms is not None:
                batch.terms.mark(f, j)

    def belief_entropies(self, batch: FutureBatch) -> np.ndarray:
        """``(B, M)`` the entropy (bits) of every belief, 0 for undiscovered targets
        (:func:`~sb3_satgraph.world.model.belief_entropy`), computed again only for the
        beliefs changed since the last call (:class:`BeliefTerms`)."""
        if batch.terms is None:
            batch.terms = BeliefTerms.empty(*batch.known.shape)
        terms = batch.terms
        f, j = np.nonzero(terms.stale_entropies)
        if len(f):
            terms.entropies[f, j] = model.belief_entropy(batch.beliefs[f, j])
            terms.stale_entropies[f, j] = False
        return terms.entropies

    def information_gains(
        self, batch: FutureBatch, futures: np.ndarray | None = None
    ) -> np.ndarray:
        """``(N, B * M)`` the entropy one sensing from each viewpoint removes from each
        discovered target's belief (:func:`~sb3_satgraph.world.model.information_gains`;
        column ``b * M + m`` is future b's belief m, zero for undiscovered targets),
        computed again only for the beliefs changed since the last call.

        With ``futures`` (indices), only those futures' columns are brought up to date
        (the others may be stale): before :meth:`FutureBatch.take` of them, so that the
        copies start up to date and the work is not lost with them."""
        entropies = self.belief_entropies(batch)
        terms = batch.terms
        b, m, n = batch.beliefs.shape
        if terms.gains is None:
            terms.gains = np.zeros((n, b * m))
        stale = terms.stale_gains & batch.known
        if futures is not None:
            wanted = np.zeros(b, dtype=bool)
            wanted[futures] = True
            stale &= wanted[:, None]
        f, j = np.nonzero(stale)
        if len(f):
            terms.gains[:, f * m + j] = model.information_gains(
                batch.beliefs[f, j], self.fov_matrix, self.config.p_detect, entropies[f, j]
            )
            terms.stale_gains[f, j] = False
        return terms.gains

    def cost(self, batch: FutureBatch, hidden_targets: float = 0.0) -> np.ndarray:
        """``(B,)`` what this step costs each future, the per-step summand of the task's
        metric: the target entropy of J (MODEL.md 10, an undiscovered target at
        ``log2 N``) for ``track`` and ``sat``, the search map's total for ``search``.

        ``hidden_targets`` is the expected number of targets not yet discovered that the
        futures do not draw (``hidden_belief``): each adds ``log2 N`` times the
        probability that it is still undiscovered."""
        if not self.config.has_track:
            return batch.search_entropy.sum(axis=1)
        num_free = self.graph.num_nodes
        entropies = self.belief_entropies(batch)  # (B, M), 0 for unknown rows
        cost = model.target_entropy(entropies, batch.known, num_free, batch.present)
        if hidden_targets and batch.hidden_left is not None:
            cost = cost + hidden_targets * np.log2(num_free) * batch.hidden_left
        return cost
