"""Environment steps per second (15x15 cluttered, sat, 6 targets, random valid actions,
observation built every step, one process; then 21x21, a PRM and the ROS building map).

Run: ``make bench`` or ``python benchmarks/bench_env.py [--steps N]``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import sb3_satgraph  # noqa: F401  (registers the envs)


def bench_env(steps: int, seed: int = 0, **options) -> float:
    """Steps per second of ``gym.make("SATGraph-v0", **options)`` under random valid actions."""
    env = gym.make("SATGraph-v0", **options)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        valid = np.flatnonzero(obs["action_mask"])
        obs, _, terminated, truncated, _ = env.step(int(valid[rng.integers(len(valid))]))
        if terminated or truncated:
            obs, _ = env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=40_000)
    args = parser.parse_args()
    sat = dict(task="sat", grid_size=15, obstacles="cluttered", num_targets=6)
    rate = bench_env(args.steps, **sat)
    print(f"env  15x15 cluttered sat, 6 targets : {rate:10,.0f} steps/s (one process)")
    big = dict(task="sat", grid_size=21, obstacles="cluttered", num_targets=20)
    rate = bench_env(args.steps // 4, **big)
    print(f"env  21x21 cluttered sat, 20 targets: {rate:10,.0f} steps/s (one process)")
    rate = bench_env(args.steps // 2, **sat, graph="prm")
    print(f"env  15x15 PRM (150 nodes), 6 targets: {rate:10,.0f} steps/s (one process)")
    from sb3_satgraph.world.ros_map import BUILDING_MAP

    building = dict(obstacles=str(BUILDING_MAP), resolution=1.5, sensor_range=2.2)
    rate = bench_env(args.steps // 2, task="sat", num_targets=6, **building)
    print(f"env  ROS building map, 6 targets    : {rate:10,.0f} steps/s (one process)")


if __name__ == "__main__":
    main()
