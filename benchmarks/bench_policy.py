"""Policy speed, ours against the plain-PyG comparison network (``plain_pyg.py``).

Run: ``make bench`` or ``python benchmarks/bench_policy.py [--gnn hetero,gcn,static_attention]``.

On 15x15 cluttered ``sat`` observations with the shipped models' observation (the three
extra channels) and ``abstract_input="pooled"``, for each network:

* SGD samples/s: forward + backward + optimizer step of PPO's loss (minibatch 128), as in
  ``PPO.train``, on padded minibatches; for ours also on minibatches from the rollout
  decoded once, as ``GraphRolloutBuffer`` hands them over (PPO's own path);
* one decision: median milliseconds of ``policy.predict`` on one observation;
* batch-50 decisions/s: ``policy.predict`` on 50 observations at once (the harness's
  lockstep evaluation);
* a short PPO run at the zoo settings (8 envs, 10 epochs, minibatch 128, no early stop):
  env steps/s end to end, and its split between rollout and SGD. It runs with each
  observation of ``--ppo-observation``: ``thesis`` (the thesis observation and constant
  abstract input, as ``zoo_configs/ppo.yml`` trains) and ``channels`` (the three extra
  channels and the pooled abstract input, as ``zoo_configs/ppo_finetune.yml`` and the
  shipped models).

The plain network gets our network's weights and must give the same outputs (checked
first), so the ratios compare two implementations of one function, measured in one run.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch as th
from plain_pyg import PlainPyGPolicy, same_outputs
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import sb3_satgraph  # noqa: F401
from sb3_satgraph.envs.observation import EXTRA_CHANNELS
from sb3_satgraph.policies import GNN_TYPES, SATGraphPolicy

# An older sb3_satgraph on PYTHONPATH (``bench_commits.py`` timing a commit before these
# existed) runs without them: the caller then sets GLIBC_TUNABLES itself.
try:
    from sb3_satgraph.cli import restart_with_tuned_allocator
except ImportError:  # pragma: no cover - older package

    def restart_with_tuned_allocator() -> None:
        pass


try:
    from sb3_satgraph.policies.decode import ROLLOUT_SAMPLES, DecodedRollout, RolloutSamples
    from sb3_satgraph.training.buffers import GraphRolloutBuffer
except ImportError:  # pragma: no cover - older package
    GraphRolloutBuffer = None

ENV_ID = "SATGraph-SAT-v0"


def machine() -> str:
    """The CPU and the kernels torch picks on it: ratios between builds and networks
    depend on both (an AMD EPYC with AVX2 and an Intel CPU with AVX-512 differ)."""
    model = "unknown CPU"
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            model = next(
                line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name")
            )
    except (OSError, StopIteration):
        pass
    capability = th.backends.cpu.get_cpu_capability()
    return f"{model}, {os.cpu_count()} cores, torch CPU capability {capability}"


def env_kwargs(channels: bool) -> dict:
    return {"observation_channels": list(EXTRA_CHANNELS)} if channels else {}


def policy_kwargs(gnn: str, hidden_dim: int, channels: bool) -> dict:
    kwargs = dict(gnn=gnn, hidden_dim=hidden_dim)
    if channels:
        kwargs.update(abstract_input="pooled", observation_channels=EXTRA_CHANNELS)
    return kwargs


def collect(n: int, seed: int = 0, channels: bool = True) -> dict[str, np.ndarray]:
    """``n`` observations of a random walk on the env."""
    env = gym.make(ENV_ID, **env_kwargs(channels))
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


def make_policy(
    gnn: str, hidden_dim: int, channels: bool = True, policy_class=SATGraphPolicy
) -> SATGraphPolicy:
    env = gym.make(ENV_ID, **env_kwargs(channels))
    return policy_class(
        env.observation_space,
        env.action_space,
        lambda _: 2e-4,
        **policy_kwargs(gnn, hidden_dim, channels),
    )


def ppo_update(
    policy: SATGraphPolicy, tensors: dict[str, th.Tensor], batch: int, decoded: bool = False
) -> Callable:
    """One PPO-style update on a random minibatch, as ``PPO.train`` does it.

    ``decoded``: minibatches come from the observations decoded once, as
    ``GraphRolloutBuffer`` hands them to the policy (decoding is not timed).
    """
    policy.set_training_mode(True)
    n = len(tensors["x"])
    rollout = DecodedRollout(tensors) if decoded else None
    rng = np.random.default_rng(0)
    actions = th.as_tensor(rng.integers(4, size=n))
    advantages = th.as_tensor(rng.standard_normal(n), dtype=th.float32)
    returns = th.as_tensor(rng.standard_normal(n), dtype=th.float32)

    def update() -> None:
        idx = th.as_tensor(rng.choice(n, batch, replace=False))
        if rollout is not None:
            mb = {ROLLOUT_SAMPLES: RolloutSamples(rollout, idx)}
        else:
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

    return update


def bench_training(policy, obs, batch: int, updates: int, decoded: bool = False) -> float:
    """SGD samples per second (``decoded``: see :func:`ppo_update`)."""
    update = ppo_update(policy, {k: th.as_tensor(v) for k, v in obs.items()}, batch, decoded)
    for _ in range(3):  # warm-up
        update()
    start = time.perf_counter()
    for _ in range(updates):
        update()
    return updates * batch / (time.perf_counter() - start)


def bench_decision(policy, obs, repeats: int) -> float:
    """Median milliseconds of ``policy.predict`` on one observation."""
    times = []
    for i in range(repeats):
        single = {k: v[i % len(v)] for k, v in obs.items()}
        start = time.perf_counter()
        policy.predict(single, deterministic=True)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times[10:]))


def bench_batch(policy, obs, batch: int, repeats: int) -> float:
    """Decisions per second of ``policy.predict`` on ``batch`` observations at once."""
    calls = [{k: v[i * batch : (i + 1) * batch] for k, v in obs.items()} for i in range(4)]
    policy.predict(calls[0], deterministic=True)
    start = time.perf_counter()
    for i in range(repeats):
        policy.predict(calls[i % len(calls)], deterministic=True)
    return repeats * batch / (time.perf_counter() - start)


class TimedPPO(PPO):
    """PPO that records the wall-clock of its rollouts and of its SGD (``train``)."""

    def _setup_model(self) -> None:
        super()._setup_model()
        self.seconds = {"rollout": 0.0, "sgd": 0.0}

    def collect_rollouts(self, *args, **kwargs):
        start = time.perf_counter()
        result = super().collect_rollouts(*args, **kwargs)
        self.seconds["rollout"] += time.perf_counter() - start
        return result

    def train(self) -> None:
        start = time.perf_counter()
        super().train()
        self.seconds["sgd"] += time.perf_counter() - start


def bench_ppo(
    policy_class, gnn: str, hidden_dim: int, steps: int, channels: bool = True
) -> tuple[float, dict]:
    """End-to-end env steps/s of a short PPO run, and its rollout / SGD seconds.

    Our policy runs as the zoo configs train it, with ``GraphRolloutBuffer`` (where the
    package has it); the plain network with SB3's ``DictRolloutBuffer``.
    """
    env = make_vec_env(ENV_ID, n_envs=8, seed=0, env_kwargs=env_kwargs(channels))
    model = TimedPPO(
        policy_class,
        env,
        rollout_buffer_class=GraphRolloutBuffer if policy_class is SATGraphPolicy else None,
        n_steps=256,
        batch_size=128,
        n_epochs=10,
        learning_rate=2e-4,
        ent_coef=0.01,
        target_kl=None,  # every epoch runs: the same work for both networks
        policy_kwargs=policy_kwargs(gnn, hidden_dim, channels),
        seed=0,
        device="cpu",
    )
    start = time.perf_counter()
    model.learn(steps)
    return steps / (time.perf_counter() - start), model.seconds


def main() -> None:
    restart_with_tuned_allocator()  # as the training commands do (SATGRAPH_ALLOCATOR=default: off)
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--gnn", default=",".join(GNN_TYPES))
    parser.add_argument("--hidden-dim", type=int, default=64)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--updates", type=int, default=30)
    parser.add_argument("--ppo-steps", type=int, default=4096, help="0 skips the PPO run")
    parser.add_argument(
        "--ppo-only",
        choices=["hetero", "plain-pyg"],
        help="only the PPO run of this network (for timing two builds pair by pair)",
    )
    parser.add_argument(
        "--ppo-observation",
        choices=["thesis", "channels", "both"],
        default="both",
        help="the PPO runs' observation (--ppo-only: one of them, default channels)",
    )
    args = parser.parse_args()
    observations = (
        ["thesis", "channels"] if args.ppo_observation == "both" else [args.ppo_observation]
    )
    th.manual_seed(0)
    if args.ppo_only:
        cls = SATGraphPolicy if args.ppo_only == "hetero" else PlainPyGPolicy
        observation = "channels" if args.ppo_observation == "both" else args.ppo_observation
        rate, seconds = bench_ppo(
            cls, "hetero", args.hidden_dim, args.ppo_steps, observation == "channels"
        )
        print(
            f"PPO {args.ppo_only} ({observation} observation) {args.ppo_steps} steps: "
            f"{rate:6,.0f} env steps/s; rollout {seconds['rollout']:.1f} s, "
            f"SGD {seconds['sgd']:.1f} s"
        )
        return
    obs = collect(1024)
    print(f"machine: {machine()}")
    print(
        f"torch threads: {th.get_num_threads()}; "
        f"GLIBC_TUNABLES={os.environ.get('GLIBC_TUNABLES', '(unset)')}"
    )
    ours = make_policy("hetero", args.hidden_dim)
    plain = make_policy("hetero", args.hidden_dim, policy_class=PlainPyGPolicy)
    gap = same_outputs(ours.features_extractor.network, plain.features_extractor.network, obs)
    print(f"plain PyG network vs ours, same weights: largest output difference {gap:.1e}")
    rows = {}
    for name in ["plain-pyg", *args.gnn.split(",")]:
        if name == "plain-pyg":
            policy = make_policy("hetero", args.hidden_dim, policy_class=PlainPyGPolicy)
        else:
            policy = make_policy(name, args.hidden_dim)
        rows[name] = (
            bench_training(policy, obs, args.batch, args.updates),
            bench_decision(policy, obs, 300),
            bench_batch(policy, obs, 50, 40),
        )
        sgd, ms, batch50 = rows[name]
        print(
            f"policy {name:16s} hidden={args.hidden_dim}: SGD {sgd:7,.0f} samples/s "
            f"(minibatch {args.batch}), one decision {ms:5.2f} ms, batch-50 {batch50:7,.0f} "
            "decisions/s"
        )
    if "hetero" in rows:
        (sgd, ms, b50), (psgd, pms, pb50) = rows["hetero"], rows["plain-pyg"]
        print(
            f"hetero / plain-pyg: SGD x{sgd / psgd:.2f}, one decision x{pms / ms:.2f} faster, "
            f"batch-50 x{b50 / pb50:.2f}"
        )
        # PPO's own path: minibatches from the rollout decoded once (GraphRolloutBuffer).
        decoded = bench_training(
            make_policy("hetero", args.hidden_dim), obs, args.batch, args.updates, decoded=True
        )
        print(
            f"policy hetero, minibatches from the decoded rollout (GraphRolloutBuffer): SGD "
            f"{decoded:7,.0f} samples/s, x{decoded / psgd:.2f} the plain network's"
        )
    for observation in observations if args.ppo_steps else []:
        runs = {}
        for name, cls in (("plain-pyg", PlainPyGPolicy), ("hetero", SATGraphPolicy)):
            rate, seconds = bench_ppo(
                cls, "hetero", args.hidden_dim, args.ppo_steps, observation == "channels"
            )
            runs[name] = rate
            print(
                f"PPO {name:10s} ({observation} observation) {args.ppo_steps} steps (8 envs "
                f"x 256, 10 epochs, minibatch 128): {rate:6,.0f} env steps/s; rollout "
                f"{seconds['rollout']:.1f} s, SGD {seconds['sgd']:.1f} s"
            )
        print(
            f"PPO hetero / plain-pyg ({observation} observation): "
            f"x{runs['hetero'] / runs['plain-pyg']:.2f}"
        )


if __name__ == "__main__":
    main()
