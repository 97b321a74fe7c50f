"""Where the policy's time goes: ``torch.profiler`` over PPO-style SGD updates and decisions.

Run: ``python benchmarks/profile_policy.py [--gnn hetero] [--updates 20] [--rows 25]``.
Prints the operators ranked by self CPU time for (1) minibatch SGD updates (forward,
backward, optimizer step of PPO's loss, minibatch 256, the fine-tuning config) and (2)
batch-1 decisions, plus the split of one update's wall-clock between decoding the
observation, the network's forward and the backward + step. The model is built as the
shipped ones are (``observation_channels`` and ``abstract_input="pooled"``).

It then splits PPO's own update (minibatches from the decoded rollout, as
``GraphRolloutBuffer`` hands them over) by wall-clock: assembly, layer 3's
``PlaceReadouts`` forward and backward, the rest of the forward and backward, clipping and
the optimizer step. Use that split for sizes: ``torch.profiler``'s per-operator times
inflated the place-sized operators two- to threefold against it on an AMD EPYC, so its
table is for ranking operators.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch as th
from bench_policy import collect, make_policy, ppo_update
from torch.profiler import ProfilerActivity, profile

from sb3_satgraph.cli import restart_with_tuned_allocator
from sb3_satgraph.policies import native, pooling
from sb3_satgraph.policies.decode import (
    ROLLOUT_SAMPLES,
    DecodedRollout,
    RolloutSamples,
    decode_observation,
)


def split_update(policy, tensors, batch: int, repeats: int) -> dict[str, float]:
    """Milliseconds per update spent decoding, in the forward, and in backward + step."""
    rng = np.random.default_rng(1)
    n = len(tensors["x"])
    totals = {"decode": 0.0, "forward": 0.0, "backward+step": 0.0}
    for _ in range(repeats):
        idx = th.as_tensor(rng.choice(n, batch, replace=False))
        mb = {k: v[idx] for k, v in tensors.items()}
        start = time.perf_counter()
        data = decode_observation(mb)
        decoded = time.perf_counter()
        logits, latent = policy.features_extractor.network(data)
        loss = logits.logsumexp(-1).mean() + policy.value_net(latent).square().mean()
        forward = time.perf_counter()
        policy.optimizer.zero_grad()
        loss.backward()
        policy.optimizer.step()
        done = time.perf_counter()
        totals["decode"] += decoded - start
        totals["forward"] += forward - decoded
        totals["backward+step"] += done - forward
    return {k: 1e3 * v / repeats for k, v in totals.items()}


def split_decoded_update(policy, tensors, batch: int, repeats: int) -> dict[str, float]:
    """Milliseconds per update of PPO's path (``GraphRolloutBuffer``), part by part.

    ``DecodedRollout.batch`` and ``PlaceReadouts``' forward and backward are timed by
    wrapping them; the other parts are what is left of the forward and of the backward.
    Where the native kernels are built, the "PlaceReadouts" parts are those of the op
    ``satgraph::gcn_tail``, which also holds layer 2's GCN.
    """
    rollout = DecodedRollout(tensors)
    rng = np.random.default_rng(2)
    n = len(tensors["x"])
    actions = th.as_tensor(rng.integers(4, size=n))
    timed = {"assembly": 0.0, "PlaceReadouts forward": 0.0, "PlaceReadouts backward": 0.0}

    def wrap(function, name):
        def timed_call(*args, **kwargs):
            start = time.perf_counter()
            result = function(*args, **kwargs)
            timed[name] += time.perf_counter() - start
            return result

        return timed_call

    # Where the native kernels are built, layer 2's GCN runs inside their op too
    # (satgraph::gcn_tail, whose implementations are native's _gcn_tail_forward/backward).
    if native.available():
        owner, names = native, ("_gcn_tail_forward", "_gcn_tail_backward")
        saved = rollout.batch, *(getattr(owner, name) for name in names)
        for name, label in zip(
            names, ("PlaceReadouts forward", "PlaceReadouts backward"), strict=True
        ):
            setattr(owner, name, wrap(getattr(owner, name), label))
    else:
        owner, names = pooling.PlaceReadouts, ("forward", "backward")
        saved = rollout.batch, *(getattr(owner, name) for name in names)
        for name, label in zip(
            names, ("PlaceReadouts forward", "PlaceReadouts backward"), strict=True
        ):
            setattr(owner, name, staticmethod(wrap(getattr(owner, name), label)))
    rollout.batch = wrap(rollout.batch, "assembly")
    walls = {"forward": 0.0, "backward": 0.0, "clip": 0.0, "step": 0.0}
    policy.set_training_mode(True)
    try:
        for repeat in range(repeats + 3):
            if repeat == 3:  # after warm-up
                timed.update(dict.fromkeys(timed, 0.0))
                walls.update(dict.fromkeys(walls, 0.0))
            idx = th.as_tensor(rng.choice(n, batch, replace=False))
            start = time.perf_counter()
            values, log_prob, entropy = policy.evaluate_actions(
                {ROLLOUT_SAMPLES: RolloutSamples(rollout, idx)}, actions[idx]
            )
            loss = -log_prob.mean() + values.square().mean() - 0.01 * entropy.mean()
            forward = time.perf_counter()
            policy.optimizer.zero_grad()
            loss.backward()
            backward = time.perf_counter()
            th.nn.utils.clip_grad_norm_(policy.parameters(), 0.5)
            clipped = time.perf_counter()
            policy.optimizer.step()
            done = time.perf_counter()
            walls["forward"] += forward - start
            walls["backward"] += backward - forward
            walls["clip"] += clipped - backward
            walls["step"] += done - clipped
    finally:
        rollout.batch = saved[0]
        for name, function in zip(names, saved[1:], strict=True):
            setattr(owner, name, function if owner is native else staticmethod(function))
    parts = {
        "assembly": timed["assembly"],
        "PlaceReadouts forward": timed["PlaceReadouts forward"],
        "rest of the forward": walls["forward"]
        - timed["assembly"]
        - timed["PlaceReadouts forward"],
        "PlaceReadouts backward": timed["PlaceReadouts backward"],
        "rest of the backward": walls["backward"] - timed["PlaceReadouts backward"],
        "clip": walls["clip"],
        "step": walls["step"],
    }
    return {k: 1e3 * v / repeats for k, v in parts.items()}


def main() -> None:
    restart_with_tuned_allocator()
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--gnn", default="hetero")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--rows", type=int, default=25)
    args = parser.parse_args()
    th.manual_seed(0)
    obs = collect(1024, channels=True)
    policy = make_policy(args.gnn, 64, channels=True)
    tensors = {k: th.as_tensor(v) for k, v in obs.items()}
    update = ppo_update(policy, tensors, args.batch)
    for _ in range(3):
        update()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(args.updates):
            update()
    print(f"== SGD: {args.updates} updates of minibatch {args.batch}, gnn={args.gnn} ==")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.rows))
    split = split_update(policy, tensors, args.batch, args.updates)
    print("one update, ms: " + ", ".join(f"{k} {v:.1f}" for k, v in split.items()))
    parts = split_decoded_update(policy, tensors, args.batch, args.updates)
    print(
        f"one update on PPO's path (decoded rollout, minibatch {args.batch}), "
        f"{sum(parts.values()):.1f} ms: " + ", ".join(f"{k} {v:.1f}" for k, v in parts.items())
    )

    policy.set_training_mode(False)
    singles = [{k: v[i] for k, v in obs.items()} for i in range(200)]
    for single in singles[:10]:
        policy.predict(single, deterministic=True)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for single in singles:
            policy.predict(single, deterministic=True)
    print(f"== decisions: {len(singles)} calls of policy.predict (batch 1) ==")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.rows))


if __name__ == "__main__":
    main()
