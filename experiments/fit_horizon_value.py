"""Fit the rollout planner's value at the horizon: what greedy's future costs from there.

The rollout planner (``baselines/rollout.py``) sums a future's cost over ``horizon``
steps and stops; what the state at the horizon will cost afterwards is left out, and a
discovery is worth at most ``horizon`` steps of an 800-step episode. This script measures
that cost-to-go on development episodes: it plays greedy on ``SATGraph-SAT-v0`` episodes
(base seed 5000, never the held-out 1000), and at every ``--every`` steps draws futures
from the robot's knowledge as the planner does, plays greedy in them for ``horizon``
steps, records the state's features there (:func:`~sb3_satgraph.baselines.rollout.
horizon_features`), then plays ``--tail`` steps more and records their discounted cost.
A least-squares fit of the cost per step of discount, ``y / S``, on the features gives the
weights of :class:`~sb3_satgraph.baselines.rollout.HorizonValue`, written as JSON (the
planner's ``value=PATH`` option).

Run: ``.venv/bin/python experiments/fit_horizon_value.py --episodes 24 --out
sb3_satgraph/baselines/values/sat-15.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.baselines import GreedyAgent, RolloutAgent
from sb3_satgraph.baselines.greedy import greedy_moves
from sb3_satgraph.baselines.rollout import HORIZON_FEATURES, discounted_steps, horizon_features


def _play_greedy(agent: RolloutAgent, futures, hidden: float, steps: int, discount: float):
    """Play greedy ``steps`` steps in ``futures`` (in place); their discounted costs."""
    sim, rng, cfg = agent._simulator, agent.rng, agent.world.config
    slots = futures.targets.shape[1]
    total, weight = np.zeros(futures.size), 1.0
    for _ in range(steps):
        walk = rng.integers(sim.graph.walk_degree + 1, size=(futures.size, slots))
        ties = rng.random((futures.size, sim.graph.num_slots))
        detect = rng.random((futures.size, slots)) if cfg.p_detect < 1.0 else None
        sim.step(futures, greedy_moves(futures, sim, ties), walk, detect)
        total += weight * sim.cost(futures, hidden)
        weight *= discount
    return total


def collect(episodes: int, every: int, samples: int, horizon: int, tail: int, discount: float):
    features, targets, sums = [], [], []
    env = SATGraphEnv(task="sat", num_targets=(1, 6), max_steps=800)
    for episode in tqdm(range(episodes), desc="episodes"):
        seed = 5000 + episode
        obs, info = env.reset(seed=seed)
        greedy = GreedyAgent()
        greedy.reset(env, seed)
        planner = RolloutAgent(samples=samples, horizon=horizon, discount=discount)
        planner.reset(env, seed + 1)
        max_steps = env.world.config.max_steps
        for t in range(max_steps):
            rest = max_steps - t - horizon
            if t % every == 0 and rest > 0:
                futures, hidden = planner._draw_futures()
                futures = futures.repeat(max(1, samples // futures.size))
                _play_greedy(planner, futures, hidden, horizon, discount)
                features.append(horizon_features(futures, planner._simulator, hidden))
                steps = min(tail, rest)
                targets.append(_play_greedy(planner, futures, hidden, steps, discount))
                sums.append(np.full(futures.size, discounted_steps(discount, steps)))
            obs, _, terminated, truncated, info = env.step(greedy.act(obs, info))
            if terminated or truncated:
                break
    return np.concatenate(features), np.concatenate(targets), np.concatenate(sums)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=24)
    parser.add_argument("--every", type=int, default=20)
    parser.add_argument("--samples", type=int, default=8)
    parser.add_argument("--horizon", type=int, default=40)
    parser.add_argument("--tail", type=int, default=200)
    parser.add_argument("--discount", type=float, default=0.98)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    x, y, s = collect(
        args.episodes, args.every, args.samples, args.horizon, args.tail, args.discount
    )
    design = np.column_stack([x, np.ones(len(x))])
    per_step = y / s
    weights, *_ = np.linalg.lstsq(design, per_step, rcond=None)
    fitted = design @ weights
    r2 = 1.0 - ((per_step - fitted) ** 2).sum() / ((per_step - per_step.mean()) ** 2).sum()
    # The frozen state's cost (tail=True) as a predictor, for comparison.
    frozen = (
        x[:, HORIZON_FEATURES.index("known_entropy")] + x[:, HORIZON_FEATURES.index("hidden_cost")]
    )
    r2_frozen = 1.0 - ((per_step - frozen) ** 2).sum() / ((per_step - per_step.mean()) ** 2).sum()
    print(f"{len(y)} horizon states; cost per step of discount: mean {per_step.mean():.2f} bits")
    print(f"R^2 of the fit {r2:.3f}; of the frozen state's cost (tail=True) {r2_frozen:.3f}")
    for name, weight in zip([*HORIZON_FEATURES, "constant"], weights, strict=True):
        print(f"  {name:<14} {weight:+.4f}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        record = {
            "features": list(HORIZON_FEATURES),
            "weights": [float(w) for w in weights[:-1]],
            "constant": float(weights[-1]),
            "discount": args.discount,
            "horizon": args.horizon,
            "tail": args.tail,
            "r2": float(r2),
            "states": int(len(y)),
            "fitted_on": f"SATGraph-SAT-v0 (15x15 cluttered, 1-6 targets, 800 steps), greedy, "
            f"{args.episodes} episodes from seed 5000, every {args.every} steps",
        }
        args.out.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
