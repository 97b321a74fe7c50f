"""Decision time of each baseline, and a full 50-episode 15x15 sat scenario.

Run: ``make bench`` or ``python benchmarks/bench_baselines.py [--episodes 50]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.baselines import BASELINES
from sb3_satgraph.evaluation import evaluate


def decision_ms(name: str, steps: int = 800, seed: int = 0) -> float:
    """Median ms per ``act`` over one 15x15 cluttered sat episode with 6 targets."""
    env = SATGraphEnv(task="sat", grid_size=15, num_targets=6, max_steps=steps)
    agent = BASELINES[name]()
    obs, info = env.reset(seed=seed)
    agent.reset(env, seed)
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        action = agent.act(obs, info)
        times.append(time.perf_counter() - start)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    for name in BASELINES:
        print(f"baseline {name:12s}: {decision_ms(name):6.2f} ms per decision (15x15, 6 targets)")
    agents = ["random", "lawnmower", "greedy", "nbv1", "nbv3"]
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        evaluate(
            "heldout-sat",
            agents=agents,
            episodes=args.episodes,
            out=out,
            workers=args.workers,
            progress=False,
            make_plots=False,
        )
        minutes = (time.perf_counter() - start) / 60
    print(
        f"heldout-sat, {args.episodes} episodes x {len(agents)} baselines, "
        f"{args.workers} workers: {minutes:.1f} min"
    )


if __name__ == "__main__":
    main()
