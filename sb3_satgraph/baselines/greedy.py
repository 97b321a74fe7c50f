"""Global greedy planner: go where one look removes the most entropy per step of travel."""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_satgraph.baselines.base import Agent
from sb3_satgraph.world.futures import FutureBatch, FutureSimulator
from sb3_satgraph.world.graph import WorldGraph


def viewpoint_gains(world, w_search: float = 1.0, w_track: float = 1.0) -> np.ndarray:
    """``(N,)`` expected entropy one sensing from each node would remove, now.

    See :meth:`~sb3_satgraph.world.world.SearchTrackWorld.viewpoint_gains`.
    """
    return world.viewpoint_gains(w_search, w_track)


class GreedyAgent(Agent):
    """Shortest path towards the node maximising ``gain / hops`` (MODEL.md 9, 11).

    Re-planned every step from the current search map and beliefs, so the goal moves as
    the maps change. Ties (on goals and on equally short first moves) are broken with the
    agent's own generator.

    In a team, robots plan in robot order: robot i's gains are computed as if the fields
    of view of the goals of robots ``0 .. i-1`` had already been seen with nothing
    detected (the search map zeroed there, each discovered target's belief conditioned on
    a miss there, with the world model's own update), so a later robot does not head for
    what an earlier one is about to see.

    Parameters
    ----------
    search_weight, track_weight : float
        Weights of the gain's search and tracking terms (the env's reward weights by
        default); the harness agent ``greedy:search_weight=0.5``.
    claims : str
        In a team, what a robot leaves to the others: the goals of the robots before it
        (``"goals"``) or what every other robot sees from where it stands
        (``"positions"``, the harness agent ``greedy-positions``).
    """

    name = "greedy"

    def __init__(
        self, search_weight: float = 1.0, track_weight: float = 1.0, claims: str = "goals"
    ) -> None:
        if claims not in ("goals", "positions"):
            raise ValueError(f"claims must be 'goals' or 'positions', got {claims!r}")
        for label, weight in (("search_weight", search_weight), ("track_weight", track_weight)):
            if isinstance(weight, bool) or not (
                isinstance(weight, (int, float)) and 0.0 <= float(weight) < float("inf")
            ):
                raise ValueError(f"{label} must be a finite number >= 0, got {weight!r}")
        self.search_weight = float(search_weight)
        self.track_weight = float(track_weight)
        self.claims = claims

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        world = self.world
        if self.claims == "positions":
            # What every other robot sees from where it stands: a rule of what each
            # robot's own observation shows (where the others are), not of their plans.
            others = np.delete(np.asarray(world.robots), self.robot_index)
            goals = [int(node) for node in others]
        else:
            goals = [goal for goal in self._earlier_plans() if goal is not None]
        gains = self._gains(goals)
        hops = world.graph.hop_distances[world.robot].astype(np.float64)
        reachable = np.flatnonzero(hops > 0)
        if not len(reachable) or gains[reachable].max() <= 0:
            self._commit(None)
            return self._random_valid_move()
        goal = self._random_best(gains[reachable] / hops[reachable], reachable)
        self._commit(goal)
        return self._step_towards(goal)

    def batched_moves(self, seeds: list[int]) -> Any:
        """A planner of a batched world whose slot b plays the episode of ``seeds[b]``:
        ``planner(world)`` gives every slot the move this agent, reset with that seed,
        would make (:func:`batched_greedy_moves`, the same draws)."""
        rngs = [np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0]) for seed in seeds]

        def planner(world: Any) -> np.ndarray:
            return batched_greedy_moves(world, rngs, self.search_weight, self.track_weight)

        return planner

    def _gains(self, seen_goals: list[int]) -> np.ndarray:
        """The viewpoint gains now, or as if the views of ``seen_goals`` had been seen
        with nothing detected (in that order)."""
        return self.world.viewpoint_gains_after(seen_goals, self.search_weight, self.track_weight)


def greedy_scores(
    batch: FutureBatch,
    simulator: FutureSimulator,
    search_weight: float = 1.0,
    track_weight: float = 1.0,
) -> np.ndarray:
    """``(B, N)`` the greedy planner's score of every node as a goal, in every future:
    its viewpoint gain over its hop distance, ``-inf`` at the robot's node and where it
    cannot be reached (:class:`GreedyAgent`'s rule)."""
    cfg, graph = simulator.config, simulator.graph
    fov = simulator.fov_matrix
    b, m, n = batch.beliefs.shape
    gains = np.zeros((b, n))
    if cfg.has_search and search_weight:
        gains += search_weight * (fov @ batch.search_entropy.T).T
    if cfg.has_track and track_weight and batch.known.any():
        track = simulator.information_gains(batch)  # (N, B * M), kept between steps
        gains += track_weight * track.reshape(n, b, m).sum(axis=2).T
    hops = graph.hop_distances[batch.robots]  # (B, N)
    return np.where(hops > 0, gains / np.maximum(hops, 1), -np.inf)


def moves_towards(
    graph: WorldGraph, robots: np.ndarray, goals: np.ndarray, tie_draws: np.ndarray
) -> np.ndarray:
    """``(B,)`` first moves of shortest paths from ``robots`` to ``goals`` (a random valid
    move where the goal is the robot's node or out of reach), ties broken by
    ``tie_draws`` ``(B, K)``."""
    neighbors = graph.neighbors[robots]  # (B, K)
    valid = neighbors >= 0
    hops = graph.hop_distances
    to_goal = hops[np.maximum(neighbors, 0), goals[:, None]]
    closer = valid & (to_goal == hops[robots, goals][:, None] - 1)
    lost = ~closer.any(axis=1)
    closer[lost] = valid[lost]
    # The highest draw among the allowed moves: a uniform choice among them.
    return np.where(closer, tie_draws + 1.0, 0.0).argmax(axis=1)


def greedy_moves(
    batch: FutureBatch,
    simulator: FutureSimulator,
    tie_draws: np.ndarray,
    search_weight: float = 1.0,
    track_weight: float = 1.0,
) -> np.ndarray:
    """The greedy planner's move in every future of ``batch`` at once.

    The same rule as :class:`GreedyAgent` for one robot (the goal maximising
    ``gain / hops``, :func:`greedy_scores`, then a first move along a shortest path
    towards it) on arrays of futures, for planners that play greedy forward in
    simulation. Ties between goals go to the lowest node index; ties between first moves,
    and the random move when nothing is left to gain, are broken by ``tie_draws``.

    Parameters
    ----------
    batch : FutureBatch
        B futures.
    simulator : FutureSimulator
        Their dynamics (the graph, the field of view, the options).
    tie_draws : numpy.ndarray
        ``(B, K)`` uniforms in [0, 1) (K: the graph's move slots).
    search_weight, track_weight : float
        Weights of the two gains, as :class:`GreedyAgent`'s.

    Returns
    -------
    numpy.ndarray
        ``(B,)`` int64 moves.
    """
    score = greedy_scores(batch, simulator, search_weight, track_weight)
    goals = score.argmax(axis=1)
    # Nothing left to gain: a random valid move (the goal is then the robot's own node).
    goals = np.where(score.max(axis=1) > 0.0, goals, batch.robots)
    return moves_towards(simulator.graph, batch.robots, goals, tie_draws)


def _pick(mask: np.ndarray, rngs: list[np.random.Generator], slots: np.ndarray) -> np.ndarray:
    """For each slot b of ``slots``: the index of a uniformly random true entry of
    ``mask[b]``, drawn as :meth:`Agent._random_best` draws it (``rng.integers`` of the
    count, then that true entry in order)."""
    counts = mask.sum(axis=1).tolist()
    # No true entry (a one-node map has no valid move): slot 0, drawing nothing.
    draws = np.array(
        [
            rngs[b].integers(count) if count else 0
            for b, count in zip(slots.tolist(), counts, strict=True)
        ],
        dtype=np.int64,
    )
    ranks = np.cumsum(mask, axis=1) - 1
    return np.argmax(mask & (ranks == draws[:, None]), axis=1)


def batched_greedy_moves(
    world: Any,
    rngs: list[np.random.Generator],
    search_weight: float = 1.0,
    track_weight: float = 1.0,
) -> np.ndarray:
    """:class:`GreedyAgent`'s move in every slot of a batched world at once.

    The same rule and the same draws as a :class:`GreedyAgent` per slot whose generator
    is ``rngs[b]`` (its goal ``gain / hops`` with ties within 1e-9 drawn, then a random
    first step among the shortest paths' first steps, or a random valid move when nothing
    is left to gain): the gains come from the batched world's one segmented computation,
    the scores, ties and steps are array operations over the slots, and only the draws
    go slot by slot (each slot's generator draws what the agent's would).

    Parameters
    ----------
    world : BatchedWorld
        The slots (single-robot episodes).
    rngs : list of numpy.random.Generator
        One per slot: the tie-breaking streams (:meth:`Agent.reset`'s ``self.rng``).
    search_weight, track_weight : float
        The gains' weights, as :class:`GreedyAgent`'s.

    Returns
    -------
    numpy.ndarray
        ``(B,)`` int64 moves.
    """
    segments = world.segments
    b_count, width = len(segments), int(segments.sizes.max())
    graphs = [w.graph for w in world.worlds]
    robots = world.robots
    hops = np.full((b_count, width), -1.0)
    for b, graph in enumerate(graphs):
        hops[b, : graph.num_nodes] = graph.hop_distances[robots[b]]
    gains = np.zeros((b_count, width))
    columns = np.arange(segments.total) - np.repeat(segments.starts, segments.sizes)
    gains[segments.owner, columns] = world.viewpoint_gains(search_weight, track_weight)
    reachable = hops > 0
    best_gain = np.where(reachable, gains, -np.inf).max(axis=1)
    wanders = best_gain <= 0  # nothing reachable, or nothing left to gain there
    scores = np.where(reachable, gains / np.where(reachable, hops, 1.0), -np.inf)
    best = reachable & (scores >= scores.max(axis=1, keepdims=True) - 1e-9)
    valid = world.action_masks()
    moves = np.zeros(b_count, dtype=np.int64)
    planning = np.flatnonzero(~wanders)
    if len(planning):
        goals = _pick(best[planning], rngs, planning)
        to_goal = np.full((len(planning), width), -1.0)
        for row, b in enumerate(planning.tolist()):
            to_goal[row, : graphs[b].num_nodes] = graphs[b].hop_distances[goals[row]]
        neighbors = world.neighbors[segments.starts[planning] + robots[planning]]
        local = np.where(neighbors >= 0, neighbors - segments.starts[planning][:, None], 0)
        ahead = np.take_along_axis(to_goal, local, axis=1)
        here = hops[planning, goals]
        closer = valid[planning] & (ahead == (here - 1)[:, None])
        moves[planning] = _pick(closer, rngs, planning)
    lost = np.flatnonzero(wanders)
    if len(lost):
        moves[lost] = _pick(valid[lost], rngs, lost)
    return moves
