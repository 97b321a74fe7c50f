"""Policy speed: one decision (batch 1) and training throughput (minibatch 128).

Run: ``make bench`` or ``python benchmarks/bench_policy.py [--gnn hetero,gcn,static_attention]``.
Training throughput is samples per second through forward + backward + optimizer step of
a PPO-style loss, on 15x15 cluttered ``sat`` observations, as in ``PPO.train``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.utils import obs_as_tensor

import sb3_satgraph  # noqa: F401
from sb3_satgraph.policies import GNN_TYPES, SATGraphPolicy


def collect(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    env = gym.make("SATGraph-SAT-v0")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(n):
        out.append(obs)
        valid = np.flatnonzero(obs["action_mask"])
        obs, _, term, trunc, _ = env.step(int(valid[rng.integers(len(valid))]))
        if term or trunc:
            obs, _ = env.reset()
    return {k: np.stack([o[k] for o in out]) for k in out[0]}


def make_policy(gnn: str, hidden_dim: int) -> SATGraphPolicy:
    env = gym.make("SATGraph-SAT-v0")
    return SATGraphPolicy(
        env.observation_space, env.action_space, lambda _: 2e-4, gnn=gnn, hidden_dim=hidden_dim
    )


def bench_decision(policy: SATGraphPolicy, obs: dict[str, np.ndarray], repeats: int) -> float:
    """Median milliseconds of ``policy.predict`` on one observation."""
    times = []
    for i in range(repeats):
        single = {k: v[i % len(v)] for k, v in obs.items()}
        start = time.perf_counter()
        policy.predict(single, deterministic=True)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times[10:]))


def bench_training(
    policy: SATGraphPolicy, obs: dict[str, np.ndarray], batch: int, updates: int
) -> float:
    """Samples per second through forward, backward and an optimizer step."""
    policy.set_training_mode(True)
    tensors = obs_as_tensor(obs, policy.device)
    n = len(obs["x"])
    rng = np.random.default_rng(0)
    actions = th.as_tensor(rng.integers(4, size=n))
    advantages = th.as_tensor(rng.standard_normal(n), dtype=th.float32)
    returns = th.as_tensor(rng.standard_normal(n), dtype=th.float32)

    def update(idx: np.ndarray) -> None:
        mb = {k: v[idx] for k, v in tensors.items()}
        values, log_prob, entropy = policy.evaluate_actions(mb, actions[idx])
        loss = (
            -(log_prob * advantages[idx]).mean()
            + 0.5 * ((returns[idx] - values.flatten()) ** 2).mean()
            - 0.01 * entropy.mean()
        )
        policy.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(policy.parameters(), 0.5)
        policy.optimizer.step()

    for _ in range(3):  # warm-up
        update(rng.choice(n, batch, replace=False))
    start = time.perf_counter()
    for _ in range(updates):
        update(rng.choice(n, batch, replace=False))
    return updates * batch / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--gnn", default=",".join(GNN_TYPES))
    parser.add_argument("--hidden-dim", type=int, default=64)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--updates", type=int, default=30)
    args = parser.parse_args()
    th.manual_seed(0)
    obs = collect(1024)
    print(f"torch threads: {th.get_num_threads()}")
    for gnn in args.gnn.split(","):
        policy = make_policy(gnn, args.hidden_dim)
        ms = bench_decision(policy, obs, 300)
        rate = bench_training(policy, obs, args.batch, args.updates)
        print(
            f"policy gnn={gnn:16s} hidden={args.hidden_dim}: one decision {ms:6.2f} ms, "
            f"training {rate:7,.0f} samples/s (minibatch {args.batch})"
        )


if __name__ == "__main__":
    main()
