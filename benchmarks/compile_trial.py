"""``torch.compile`` of an SGD update against eager, on the PyTorch path.

Run: ``SATGRAPH_NATIVE=0 OMP_NUM_THREADS=1 python benchmarks/compile_trial.py MODE``, MODE
one of ``eager``, ``compile`` (the default) and ``explain``.

The update is PPO's loss on a minibatch of 128 from the rollout decoded once (as
``GraphRolloutBuffer`` hands it over; ``bench_policy.py``'s ``ppo_update``), its backward and
the optimizer step; ``compile`` compiles the forward and the loss (``dynamic=True``, the
backward by AOTAutograd). ``explain`` prints dynamo's graph breaks and their places.
Times are CPU seconds per update (the machine may be shared).
"""

from __future__ import annotations

import sys
import time
from collections import Counter

import numpy as np
import torch as th
import torch._dynamo
from bench_policy import collect, make_policy

from sb3_satgraph.policies.decode import ROLLOUT_SAMPLES, DecodedRollout, RolloutSamples


def main() -> None:
    mode = sys.argv[1] if len(sys.argv) > 1 else "compile"
    th.manual_seed(0)
    tensors = {k: th.as_tensor(v) for k, v in collect(512).items()}
    policy = make_policy("hetero", 64)
    policy.set_training_mode(True)
    rollout = DecodedRollout(tensors)
    rng = np.random.default_rng(0)
    n = len(tensors["x"])
    actions = th.as_tensor(rng.integers(4, size=n))
    advantages = th.as_tensor(rng.standard_normal(n), dtype=th.float32)
    returns = th.as_tensor(rng.standard_normal(n), dtype=th.float32)

    def loss_of(minibatch, idx):
        values, log_prob, entropy = policy.evaluate_actions(minibatch, actions[idx])
        return (
            -(log_prob * advantages[idx]).mean()
            + 0.5 * ((returns[idx] - values.flatten()) ** 2).mean()
            - 0.01 * entropy.mean()
        )

    def minibatch():
        idx = th.as_tensor(rng.choice(n, 128, replace=False))
        return {ROLLOUT_SAMPLES: RolloutSamples(rollout, idx)}, idx

    if mode == "explain":
        explanation = torch._dynamo.explain(loss_of)(*minibatch())
        print(f"{explanation.graph_count} graphs, {explanation.graph_break_count} graph breaks")
        reasons = Counter()
        for item in explanation.break_reasons:
            frame = item.user_stack[-1] if item.user_stack else None
            where = f"{frame.filename.split('/')[-1]}:{frame.lineno}" if frame else "?"
            reasons[(str(item.reason).splitlines()[0][:90], where)] += 1
        for (reason, where), count in reasons.most_common():
            print(f"  {count}x {reason} ({where})")
        return

    loss_fn = loss_of if mode == "eager" else th.compile(loss_of, dynamic=True)

    def update():
        policy.optimizer.zero_grad()
        loss_fn(*minibatch()).backward()
        policy.optimizer.step()

    start = time.perf_counter()
    update()
    print(f"{mode}: first update {time.perf_counter() - start:.1f} s")
    for _ in range(4):
        update()
    times = []
    for _ in range(6):
        start = time.process_time()
        for _ in range(5):
            update()
        times.append((time.process_time() - start) / 5 * 1e3)
    print(f"{mode}: SGD update {np.median(times):.1f} ms CPU (median of 6 x 5 updates)")


if __name__ == "__main__":
    main()
