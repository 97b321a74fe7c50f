"""A non-myopic planner: every move scored by futures played forward with a base planner.

The rollout algorithm (Bertsekas) over the robot's belief. For each valid move, the same
``samples`` futures, drawn from what the robot knows (:func:`~sb3_satgraph.world.futures.
sample_futures`: discovered targets from their beliefs; the undiscovered ones counted in
expectation, ``hidden``), are played ``horizon`` steps: the move first, then the base
planner (greedy, :func:`~sb3_satgraph.baselines.greedy.greedy_moves`) in every future at
once. Each step costs what the task's metric counts (the target entropy of J, an
undiscovered target at ``log2 N``; the search map's total in ``search``), discounted. The
move with the lowest expected cost is taken; the base planner's own move wins unless
another is better by more than ``margin`` standard errors of the paired difference.

``tail`` charges the state reached at the horizon for the rest of the episode as if it
stayed as it is. It is off by default: it values tracking the discovered targets over the
whole episode but finding new ones only within the horizon, and on development seeds it
made the planner search too little (docs/design.md, "The rollout planner").

It reads only :class:`~sb3_satgraph.world.knowledge.RobotKnowledge` (no true targets);
its draws come from the agent's own generator, so an episode is reproducible for a seed.
One robot only.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_satgraph.baselines.base import Agent
from sb3_satgraph.baselines.greedy import greedy_moves, greedy_scores, moves_towards
from sb3_satgraph.world.futures import (
    FutureBatch,
    FutureSimulator,
    UndiscoveredPosterior,
    expected_hidden_targets,
    sample_futures,
)

#: Bounds of the options: the cost of a decision grows with samples x moves x horizon.
MAX_SAMPLES = 1024
MAX_HORIZON = 10_000
#: How the targets not yet discovered enter a future's cost.
HIDDEN = ("expected", "sampled")
#: Where the undiscovered targets' number and nodes come from.
UNDISCOVERED = ("search_map", "posterior")
#: What :func:`horizon_features` measures of a future, in its columns' order.
HORIZON_FEATURES = ("known_entropy", "hidden_cost", "search_entropy", "known_targets")
#: The fitted values that ship (``value=NAME``): baselines/values/NAME.json.
VALUES_DIR = Path(__file__).resolve().parent / "values"
#: Which rules propose the candidate goals (``goals > 0``).
RULES = ("greedy", "mixed")
#: ``refine``: a lead under this many standard errors is close.
CLOSE = 2.0
#: ``refine``'s bound (each round costs one more set of futures).
MAX_REFINE = 16
#: ``rules="mixed"``: the other rules' (search weight, track weight, hop exponent); each
#: proposes its best goal, scored ``gain / hops ** exponent``.
MIXED_RULES = ((1.0, 1.0, 0.5), (1.0, 1.0, 0.0), (0.0, 1.0, 1.0), (1.0, 0.0, 1.0))


def discounted_steps(ratio: float | np.ndarray, steps: int) -> float | np.ndarray:
    """``sum_{k < steps} ratio ** k``, the weight of ``steps`` steps discounted by ``ratio``
    (a number or an array in [0, 1]; ``steps`` where the ratio is 1)."""
    ratio = np.asarray(ratio, dtype=np.float64)
    flat = ratio >= 1.0 - 1e-12
    total = np.where(flat, float(steps), (1.0 - ratio**steps) / np.where(flat, 0.5, 1.0 - ratio))
    return total if total.ndim else float(total)


def horizon_features(batch: FutureBatch, simulator: FutureSimulator, hidden: float) -> np.ndarray:
    """``(B, F)`` what a future's state holds that its coming cost depends on
    (:data:`HORIZON_FEATURES`): the discovered targets' belief entropy and the undiscovered
    ones' expected share of J (``hidden log2 N`` times the chance that one still hides),
    both bits, as :meth:`FutureSimulator.cost` counts them; the search map's total; the
    number of discovered targets."""
    entropies = simulator.belief_entropies(batch)
    known_entropy = np.where(batch.known, entropies, 0.0).sum(axis=1)
    hidden_cost = np.zeros(batch.size)
    if hidden and batch.hidden_left is not None:
        hidden_cost = hidden * np.log2(simulator.graph.num_nodes) * batch.hidden_left
    return np.column_stack(
        [known_entropy, hidden_cost, batch.search_entropy.sum(axis=1), batch.known.sum(axis=1)]
    )


@dataclass(frozen=True)
class HorizonValue:
    """A fitted value at the horizon: greedy's cost per step of discount from a future's
    state, ``weights . features + constant``, times the discounted number of steps left.

    Fitted by ``experiments/fit_horizon_value.py`` on development episodes of one set-up
    (the JSON says which), for one discount.
    """

    weights: tuple[float, ...]
    constant: float
    discount: float

    @classmethod
    def load(cls, name: str) -> HorizonValue:
        """The value ``name`` (a file of :data:`VALUES_DIR` without ``.json``, or a path)."""
        path = Path(name) if name.endswith(".json") else VALUES_DIR / f"{name}.json"
        if not path.is_file():
            shipped = sorted(p.stem for p in VALUES_DIR.glob("*.json"))
            raise ValueError(
                f"value must name a fitted value ({', '.join(shipped) or 'none ship'}) or a "
                f"JSON path, got {name!r}"
            )
        try:
            record = json.loads(path.read_text())
            features, weights = tuple(record["features"]), record["weights"]
            value = cls(
                tuple(float(w) for w in weights),
                float(record["constant"]),
                float(record["discount"]),
            )
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
            raise ValueError(
                f"value {name!r}: {path} is not a fitted value (JSON with features, weights, "
                f"constant and discount): {error}"
            ) from None
        if features != HORIZON_FEATURES or len(weights) != len(HORIZON_FEATURES):
            raise ValueError(f"value {name!r} was fitted on other features: {list(features)}")
        if not 0.0 < value.discount <= 1.0:
            raise ValueError(f"value {name!r} has discount {value.discount}, not in (0, 1]")
        return value

    def cost_to_go(self, features: np.ndarray, rest: int) -> np.ndarray:
        """``(B,)`` the discounted cost of the ``rest`` steps after the horizon, from its
        first step's discount 1."""
        per_step = features @ np.asarray(self.weights) + self.constant
        return np.maximum(per_step, 0.0) * discounted_steps(self.discount, rest)


class RolloutAgent(Agent):
    """Rollout over greedy on sampled futures of the robot's belief (one robot).

    Parameters
    ----------
    samples : int
        Futures per move (the same futures for every move: common random numbers).
    horizon : int
        Steps played in each future (cut at the episode's end).
    discount : float
        Per-step discount of the cost, in (0, 1].
    value : str or None
        A fitted value at the horizon (:class:`HorizonValue`, the name of one that ships
        or a JSON path): the state reached is charged greedy's expected cost for the rest
        of the episode. Its discount must be the planner's, and ``tail`` must be off.
    tail : bool or str
        Charge the state at the horizon for the remaining steps of the episode
        (discounted), as if it stayed as it is (``True``). ``"hidden"`` charges only the
        undiscovered targets (``hidden="expected"``), each future's chance that one is
        still undiscovered decaying after the horizon at the rate it decayed within it:
        a discovery is worth its whole rest of the episode, tracking only its horizon.
    margin : float
        Standard errors by which a move must beat the base planner's own move to be taken
        (0: any lower mean cost); with a single future (nothing random to draw) the costs
        are exact and the lowest wins.
    hidden : str
        The targets not yet discovered (``sat``): ``"expected"`` counts them without
        drawing them: their expected number (:func:`~sb3_satgraph.world.futures.
        expected_hidden_targets`) times ``log2 N`` times the chance that one is still
        undiscovered, from a belief that starts in proportion to the search map and is
        predicted and missed like a discovered target's; ``"sampled"`` draws them into
        each future.
    goals : int
        0 scores the valid moves (each followed by greedy). G > 0 scores the G best
        goals of the greedy rule instead: each future walks to the goal, then plays
        greedy; the robot takes a first step towards the best. Greedy's choice of goal
        by gain per hop is where it is myopic, and a goal commits a whole stretch of
        steps, where a single move is often undone by greedy's next choice.
    moves : bool
        With ``goals > 0``, also score every valid move followed by greedy (as
        ``goals=0`` does), beside the goals: a single step often serves tracking better
        than a goal's commitment.
    rules : str
        ``"greedy"``: the candidate goals are the greedy rule's best. ``"mixed"`` adds
        the best goal of each rule of :data:`MIXED_RULES` (farther goals of larger gain,
        the largest gain anywhere, tracking alone, searching alone), so the futures
        choose between plans that differ, not between neighbouring nodes.
    refine : int
        More futures only where the choice is close: while the best candidate's paired
        lead over the runner-up is under :data:`CLOSE` standard errors, draw another
        ``samples`` futures for every candidate (fresh draws, shared by the candidates),
        at most ``refine`` times. 0 (the default) decides on the first ``samples``.
    undiscovered : str
        What the futures take for the targets not yet discovered (``sat``): the search
        map (``"search_map"``: u its mean, the nodes in proportion to it) or the exact
        posterior of a target never detected, kept by the planner through the episode
        (``"posterior"``, :class:`~sb3_satgraph.world.futures.UndiscoveredPosterior`;
        the planner must then act at every step of the episode, as the harness and the
        labeller call it).
    """

    name = "rollout"
    plans_teams = False

    def __init__(
        self,
        samples: int = 4,
        horizon: int = 30,
        discount: float = 0.98,
        tail: bool = False,
        margin: float = 0.0,
        hidden: str = "expected",
        goals: int = 0,
        rules: str = "greedy",
        refine: int = 0,
        undiscovered: str = "search_map",
        moves: bool = False,
        value: str | None = None,
    ) -> None:
        self.value = value
        self._value = None
        if value is not None:
            if not isinstance(value, str):
                raise ValueError(f"value must be the name of a fitted value, got {value!r}")
            if tail is not False:
                raise ValueError(f"value and tail={tail!r} both charge the horizon: use one")
            self._value = HorizonValue.load(value)
            if abs(self._value.discount - float(discount)) > 1e-12:
                raise ValueError(
                    f"value {value!r} was fitted for discount={self._value.discount}, "
                    f"the planner has discount={discount}"
                )
        if not isinstance(moves, (bool, np.bool_)):
            raise ValueError(f"moves must be True or False, got {moves!r}")
        self.moves = bool(moves)
        if undiscovered not in UNDISCOVERED:
            raise ValueError(
                f"undiscovered must be one of {', '.join(UNDISCOVERED)}, got {undiscovered!r}"
            )
        self.undiscovered = undiscovered
        self._posterior: UndiscoveredPosterior | None = None
        if (
            isinstance(refine, bool)
            or not isinstance(refine, (int, np.integer))
            or not 0 <= refine <= MAX_REFINE
        ):
            raise ValueError(f"refine must be an int in [0, {MAX_REFINE}], got {refine!r}")
        self.refine = int(refine)
        if rules not in RULES:
            raise ValueError(f"rules must be one of {', '.join(RULES)}, got {rules!r}")
        self.rules = rules
        if isinstance(goals, bool) or not isinstance(goals, (int, np.integer)) or goals < 0:
            raise ValueError(f"goals must be an int >= 0 (0: score moves), got {goals!r}")
        self.goals = int(goals)
        if hidden not in HIDDEN:
            raise ValueError(f"hidden must be one of {', '.join(HIDDEN)}, got {hidden!r}")
        self.hidden = hidden
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)):
            raise ValueError(f"samples must be an int in [1, {MAX_SAMPLES}], got {samples!r}")
        if not 1 <= samples <= MAX_SAMPLES:
            raise ValueError(f"samples must be in [1, {MAX_SAMPLES}], got {samples}")
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)):
            raise ValueError(f"horizon must be an int in [1, {MAX_HORIZON}], got {horizon!r}")
        if not 1 <= horizon <= MAX_HORIZON:
            raise ValueError(f"horizon must be in [1, {MAX_HORIZON}], got {horizon}")
        if not (isinstance(discount, (int, float)) and 0.0 < float(discount) <= 1.0):
            raise ValueError(f"discount must be a number in (0, 1], got {discount!r}")
        if not (isinstance(margin, (int, float)) and 0.0 <= float(margin) < float("inf")):
            raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
        self.samples, self.horizon = int(samples), int(horizon)
        if tail not in (False, True, "hidden"):
            raise ValueError(f"tail must be True, False or 'hidden', got {tail!r}")
        self.discount, self.tail, self.margin = float(discount), tail, float(margin)
        self._simulator: FutureSimulator | None = None

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        if self.num_robots != 1:
            raise ValueError(
                f"agent 'rollout' plans one robot; this env has num_robots={self.num_robots}"
            )
        world = self.world
        if self._simulator is None or self._simulator.graph is not world.graph:
            self._simulator = FutureSimulator(world.config, world.graph, world.fov_dense)
        self._posterior = None
        if self.undiscovered == "posterior":
            self._posterior = UndiscoveredPosterior(world.config, world.graph, world.fov_dense)
            self._posterior.start(np.asarray(world.robots))

    def _follow_posterior(self) -> None:
        """Bring the undiscovered targets' posterior to the world's step."""
        posterior, world = self._posterior, self.world
        if posterior is None:
            return
        if world.t == posterior.t + 1:
            posterior.advance(np.asarray(world.robots))
        elif world.t != posterior.t:
            raise RuntimeError(
                f"rollout with undiscovered='posterior' must act at every step: its "
                f"posterior is at step {posterior.t}, the world at step {world.t}"
            )

    def move_costs(self) -> tuple[np.ndarray, np.ndarray, int]:
        """The candidates, their ``(candidates, samples)`` costs and the base planner's.

        Candidates are the valid moves (``goals=0``) or the ``goals`` best goals of the
        greedy rule (nodes). Lower is better; row i is candidate i's cost in each sampled
        future.
        """
        world, sim = self.world, self._simulator
        cfg = world.config
        futures, hidden = self._draw_futures()
        samples = futures.size
        slots = futures.targets.shape[1]
        remaining = max(cfg.max_steps - world.t, 1)
        steps = min(self.horizon, remaining)
        rng = self.rng
        # Every draw is made per future and shared by all candidates.
        # The random walk's d + 1 outcomes (5 on the lattice) and one tie draw per slot.
        walk = rng.integers(sim.graph.walk_degree + 1, size=(steps, samples, slots))
        ties = rng.random((steps, samples, sim.graph.num_slots))
        detect = rng.random((steps, samples, slots)) if cfg.p_detect < 1.0 else None
        self._first_ties = ties[0, 0]

        if self.goals:
            # The greedy rule's best goals, best first (ties: lowest node, as greedy's).
            score = greedy_scores(futures, sim)[0]
            order = np.argsort(-score, kind="stable")
            candidates = order[np.isfinite(score[order])][: self.goals]
            if self.rules == "mixed":
                candidates = self._mixed_candidates(futures, candidates)
            if not len(candidates):
                candidates = np.array([world.robot])
            base = int(candidates[0])
            if self.moves:
                # A move candidate is -(slot + 1), so that it cannot be taken for a node.
                slots = np.flatnonzero(world.action_mask())
                candidates = np.concatenate([candidates, -(slots + 1)])
        else:
            candidates = np.flatnonzero(world.action_mask())
            base = int(greedy_moves(futures, sim, ties[0])[0])
        copies = len(candidates)
        batch = futures.repeat(copies)
        goal_rows = np.repeat(candidates, samples)
        move_rows = goal_rows < 0
        heading = ~move_rows
        total = np.zeros(batch.size)
        weight = 1.0
        step_cost = np.zeros(batch.size)
        for i in range(steps):
            step_ties = np.tile(ties[i], (copies, 1))
            if self.goals:
                # Walk to the candidate goal, then play greedy.
                moves = moves_towards(sim.graph, batch.robots, np.maximum(goal_rows, 0), step_ties)
                # Move candidates (moves=True) take their move first, then play greedy.
                playing = ~heading
                if i == 0 and self.moves:
                    moves[move_rows] = -goal_rows[move_rows] - 1
                    playing &= ~move_rows
                arrived = np.flatnonzero(playing)
                if len(arrived):
                    if cfg.has_track:  # the gains kept in batch, not only in the copies
                        sim.information_gains(batch, arrived)
                    moves[arrived] = greedy_moves(batch.take(arrived), sim, step_ties[arrived])
            elif i == 0:
                moves = goal_rows.copy()
            else:
                moves = greedy_moves(batch, sim, step_ties)
            sim.step(
                batch,
                moves,
                np.tile(walk[i], (copies, 1)),
                None if detect is None else np.tile(detect[i], (copies, 1)),
            )
            heading &= batch.robots != goal_rows
            step_cost = sim.cost(batch, hidden)
            total += weight * step_cost
            weight *= self.discount
        if self._value is not None and remaining > steps:
            features = horizon_features(batch, sim, hidden)
            total += weight * self._value.cost_to_go(features, remaining - steps)
        elif self.tail == "hidden":
            total += self._hidden_tail(batch, hidden, weight, steps, remaining - steps)
        elif self.tail and remaining > steps:
            total += weight * discounted_steps(self.discount, remaining - steps) * step_cost
        return candidates, total.reshape(copies, samples), base

    def _hidden_tail(
        self, batch: FutureBatch, hidden: float, weight: float, steps: int, rest: int
    ) -> np.ndarray | float:
        """``tail="hidden"``: the undiscovered targets' discounted cost after the horizon.
        In a future whose chance of a target still hiding fell from 1 to ``l`` over the
        ``steps``, it falls on by the same factor per step, ``q = l ** (1 / steps)``:
        ``weight hidden log2 N l q sum_k (discount q)^k`` for k below ``rest``."""
        if rest <= 0 or not hidden or batch.hidden_left is None:
            return 0.0
        left = np.clip(batch.hidden_left, 0.0, 1.0)
        decay = left ** (1.0 / steps)
        series = discounted_steps(self.discount * decay, rest)
        return weight * hidden * np.log2(self._simulator.graph.num_nodes) * left * decay * series

    def _mixed_candidates(self, futures: FutureBatch, candidates: np.ndarray) -> np.ndarray:
        """``candidates`` and, after them, the best goal of each rule of
        :data:`MIXED_RULES` that is not among them already (in the first future: every
        future starts from the same maps and robot)."""
        sim = self._simulator
        first = futures.take(np.array([0]))
        hops = sim.graph.hop_distances[first.robots[0]].astype(np.float64)
        chosen = [int(c) for c in candidates]
        for search_weight, track_weight, exponent in MIXED_RULES:
            score = greedy_scores(first, sim, search_weight, track_weight)[0]
            reachable = np.isfinite(score) & (score > 0)
            if not reachable.any():
                continue
            # greedy_scores is gain / hops; this rule's is gain / hops ** exponent.
            score = np.where(
                reachable, np.where(reachable, score, 0.0) * hops ** (1.0 - exponent), -np.inf
            )
            best = int(np.argmax(score))
            if best not in chosen:
                chosen.append(best)
        return np.array(chosen, dtype=np.int64)

    def _draw_futures(self) -> tuple[FutureBatch, float]:
        """The futures every candidate meets, and the expected number of undiscovered
        targets that they count without drawing them (``hidden="expected"``)."""
        world = self.world
        cfg = world.config
        search = np.asarray(world.search_entropy)
        sampled = self.hidden == "sampled"
        hidden = 0.0
        if not sampled:
            hidden = expected_hidden_targets(cfg, search, world.n_discovered, self._posterior)
        # Nothing random to draw (no target in the futures, a perfect sensor): one future.
        random = world.n_discovered or (sampled and cfg.has_track) or cfg.p_detect < 1.0
        futures = sample_futures(
            cfg,
            world.t,
            world.robot,
            search,
            np.asarray(world.beliefs),
            np.asarray(world.known),
            self.samples if random else 1,
            self.rng,
            hidden_targets=sampled,
            undiscovered=self._posterior,
        )
        return futures, hidden

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        world = self.world
        self._follow_posterior()
        if world.action_mask().sum() <= 1:
            return self._random_valid_move()  # nothing to choose
        candidates, costs, base_choice = self.move_costs()
        for _ in range(self.refine):
            if not _close(costs):
                break
            more_candidates, more, _ = self.move_costs()
            if not np.array_equal(more_candidates, candidates):
                break  # the candidates come from the world alone; kept as a guard
            costs = np.concatenate([costs, more], axis=1)
        mean = costs.mean(axis=1)
        best = int(np.flatnonzero(mean <= mean.min() + 1e-9)[0])
        choice = int(candidates[best])
        base = np.flatnonzero(candidates == base_choice)
        if len(base) and best != base[0]:
            gain = costs[base[0]] - costs[best]  # paired over the same futures
            spread = gain.std(ddof=1) / np.sqrt(len(gain)) if len(gain) > 1 else 0.0
            if not gain.mean() > self.margin * spread + 1e-9:
                choice = base_choice
        if not self.goals:
            return choice
        if choice < 0:
            return -choice - 1
        # The first step towards the chosen goal, with the draw its futures made.
        robot = np.array([world.robot])
        return int(moves_towards(world.graph, robot, np.array([choice]), self._first_ties[None])[0])


class OracleRolloutAgent(RolloutAgent):
    """The rollout planner told where every target is now: a ceiling, not a planner.

    It reads the true world (``self.env.world``: every target's node, discovered or
    not), so its futures differ only in the targets' coming random walks and the
    sensor's draws. What it gains over :class:`RolloutAgent` is what better beliefs
    could give the rollout family at most: no planner of the robot's knowledge can
    know more than it. The harness agent ``oracle-rollout`` (same options; ``hidden``
    is ignored: every target is in every future). Never a teacher or a baseline of the
    results; docs/benchmarks.md, "How far a teacher can go".
    """

    name = "oracle-rollout"

    def _draw_futures(self) -> tuple[FutureBatch, float]:
        world, truth = self.world, self.env.world
        num = self.samples if (len(truth.targets) or world.config.p_detect < 1.0) else 1
        targets = np.asarray(truth.targets, dtype=np.int64)
        search = np.asarray(world.search_entropy)
        return (
            FutureBatch(
                robots=np.full(num, world.robot, dtype=np.int64),
                search_entropy=np.tile(search, (num, 1)),
                beliefs=np.tile(np.asarray(world.beliefs, dtype=np.float64), (num, 1, 1)),
                known=np.tile(np.asarray(world.known), (num, 1)),
                targets=np.tile(targets, (num, 1)),
                present=np.ones((num, len(targets)), dtype=bool),
                t=int(world.t),
            ),
            0.0,
        )


def _close(costs: np.ndarray) -> bool:
    """Whether the lowest mean cost leads the runner-up by under :data:`CLOSE` standard
    errors of their paired difference (``costs``: ``(candidates, samples)``). A lead
    that is the same in every future is certain, never close."""
    if costs.shape[0] < 2 or costs.shape[1] < 2:
        return False
    order = np.argsort(costs.mean(axis=1), kind="stable")
    lead = costs[order[1]] - costs[order[0]]
    spread = lead.std(ddof=1) / np.sqrt(len(lead))
    return bool(lead.mean() < CLOSE * spread)


def parse_options(text: str) -> dict[str, Any]:
    """``"samples=16:horizon=60"`` -> ``{"samples": 16, "horizon": 60}`` (values are
    Python literals: ints, floats, ``True``/``False``)."""
    import ast

    options: dict[str, Any] = {}
    for item in filter(None, text.split(":")):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"planner options are key=value separated by ':', got {item!r}")
        try:
            options[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise ValueError(f"option {key!r}: {value!r} is not a number or True/False") from None
    return options
