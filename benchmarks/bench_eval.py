"""Episodes per second of a learned agent in the harness: one by one vs lockstep batches.

Run: ``make bench`` or ``python benchmarks/bench_eval.py [--episodes 50 --steps 200]``.
Plays the same episodes (15x15 cluttered sat, 10 targets, the shipped ``hetero:sat``)
both ways on one torch thread, checks they agree, and prints the time of each.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.evaluation.agents import make_agent
from sb3_satgraph.evaluation.recorder import run_episode, run_episodes_batched


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(1)  # as the harness's workers
    options = dict(task="sat", grid_size=15, obstacles="cluttered", num_targets=10)
    agent = make_agent("hetero:sat")
    options.update(agent.env_options)  # the model's observation channels
    seeds = list(range(args.episodes))

    env = SATGraphEnv(**options)
    start = time.perf_counter()
    single = [run_episode(env, agent, seed, max_steps=args.steps) for seed in seeds]
    one_by_one = time.perf_counter() - start

    envs = [SATGraphEnv(**options) for _ in seeds]
    start = time.perf_counter()
    batched = run_episodes_batched(envs, agent.act_batch, seeds, max_steps=args.steps)
    lockstep = time.perf_counter() - start

    same = all(
        np.array_equal(a.target_entropy, b.target_entropy)
        for a, b in zip(single, batched, strict=True)
    )
    decisions = args.episodes * args.steps
    print(f"hetero:sat, {args.episodes} episodes x {args.steps} steps, 15x15 cluttered, 10 targets")
    print(f"  one by one: {one_by_one:6.1f} s  ({decisions / one_by_one:,.0f} decisions/s)")
    print(f"  lockstep:   {lockstep:6.1f} s  ({decisions / lockstep:,.0f} decisions/s)")
    print(f"  speed-up x{one_by_one / lockstep:.1f}; identical episodes: {same}")


if __name__ == "__main__":
    main()
