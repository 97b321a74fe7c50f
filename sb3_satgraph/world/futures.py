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
  ``m >= d``, with ``u`` the mean of the search map (the share of the map where an
  undiscovered target could still hide), as if each target had been discovered
  independently with probability ``1 - u``;
* each undiscovered target's node in proportion to the search map (uniform when the map
  is all zero).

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
        )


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
        u in [0, 1]: the chance that a target is still undiscovered (the search map's mean).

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


def expected_hidden_targets(
    config: WorldConfig, search_entropy: np.ndarray, discovered: int
) -> float:
    """The expected number of targets not yet discovered (0 unless the task is ``sat``),
    under :func:`num_targets_posterior`."""
    if not (config.has_search and config.has_track) or not len(search_entropy):
        return 0.0
    values, probs = num_targets_posterior(
        config.num_targets, discovered, float(search_entropy.mean())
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
    """
    n = len(search_entropy)
    rows = np.flatnonzero(known)
    d = len(rows)
    if config.has_search and config.has_track and hidden_targets:
        values, probs = num_targets_posterior(
            config.num_targets, d, float(search_entropy.mean()) if n else 0.0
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
        total = search_entropy.sum()
        prior = search_entropy / total if total > 0 else np.full(n, 1.0 / n)
        hidden_belief = np.tile(prior, (num, 1))
        hidden_left = np.ones(num)
    hidden = present & ~future_known
    if hidden.any():
        weights = search_entropy if search_entropy.sum() > 0 else np.ones(n)
        cdf = np.cumsum(weights)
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
            f, j = np.nonzero(covers)
            batch.beliefs[f, j] = 0.0
            batch.beliefs[f, j, batch.targets[f, j]] = 1.0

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
        entropies = model.belief_entropy(batch.beliefs)  # (B, M), 0 for unknown rows
        cost = model.target_entropy(entropies, batch.known, num_free, batch.present)
        if hidden_targets and batch.hidden_left is not None:
            cost = cost + hidden_targets * np.log2(num_free) * batch.hidden_left
        return cost
