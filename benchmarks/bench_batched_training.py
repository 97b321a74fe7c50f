"""What the batched world buys end to end: PPO at the zoo settings, and greedy imitation.

Run: ``python benchmarks/bench_batched_training.py [--ppo-steps 16000] [--rounds 3]``.

Each comparison runs the same work twice in one process, one right after the other:

* PPO with ``zoo_configs/ppo_finetune.yml``'s settings for ``SATGraph-SAT-v0`` (the
  recipe the shipped models are fine-tuned with: 8 envs x 500 steps, minibatch 256, 5
  epochs, ``target_kl`` 0.01, the three extra channels, the pooled abstract input) on
  rl-zoo's ``DummyVecEnv`` and on
  :class:`~sb3_satgraph.envs.SATGraphVecEnv` (the same episodes): wall-clock, split
  into rollouts and SGD, and the env's share of the rollouts (its ``step`` calls);
* ``satgraph-imitate``'s run (greedy teacher, 8 chunks, ``--rounds`` rounds of 4000
  states, the same observation) with each round labelled chunk by chunk and in lockstep
  on the batched world (the same labels): wall-clock, split into labelling and fitting.

Each comparison ends with Amdahl's bound: the end-to-end ratio to the unbatched run if
the env's steps (PPO) or the whole labelling (imitation) took no time at all.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch as th
import yaml
from bench_policy import TimedPPO
from stable_baselines3.common.env_util import make_vec_env

import sb3_satgraph  # noqa: F401  (registers the envs)
from sb3_satgraph.envs import make_batched_vec_env
from sb3_satgraph.policies import SATGraphPolicy
from sb3_satgraph.training import imitation
from sb3_satgraph.training.buffers import GraphRolloutBuffer
from sb3_satgraph.training.zoo import resolve_config

ENV_ID = "SATGraph-SAT-v0"


def finetune_entry() -> dict:
    """``ppo_finetune.yml``'s entry for :data:`ENV_ID`, its strings evaluated as rl-zoo does."""
    with open(resolve_config("ppo_finetune")) as f:
        entry = yaml.safe_load(f)[ENV_ID]
    entry["policy_kwargs"] = eval(entry["policy_kwargs"], {"dict": dict})  # rl-zoo's convention
    return entry


def bench_ppo(batched: bool, steps: int) -> tuple[float, dict]:
    entry = finetune_entry()
    env_kwargs = dict(entry.get("env_kwargs") or {})
    n_envs = int(entry["n_envs"])
    if batched:
        env = make_batched_vec_env(n_envs, ENV_ID, seed=0, **env_kwargs)
    else:
        env = make_vec_env(ENV_ID, n_envs=n_envs, seed=0, env_kwargs=env_kwargs)
    settings = {
        key: entry[key]
        for key in ("n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "ent_coef")
        if key in entry
    }
    seconds = {"env": 0.0}
    env.step_wait = _timed(env.step_wait, seconds, "env")
    model = TimedPPO(
        SATGraphPolicy,
        env,
        rollout_buffer_class=GraphRolloutBuffer,
        learning_rate=float(entry["learning_rate"]),
        clip_range=float(entry.get("clip_range", 0.2)),
        target_kl=entry.get("target_kl"),
        policy_kwargs=entry["policy_kwargs"],
        seed=0,
        device="cpu",
        **settings,
    )
    start = time.perf_counter()
    model.learn(steps)
    return time.perf_counter() - start, {**model.seconds, **seconds}


def _timed(function, seconds: dict, key: str):
    """``function``, adding the wall-clock of each call to ``seconds[key]``."""

    def timed(*args, **kwargs):
        start = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            seconds[key] += time.perf_counter() - start

    return timed


def bench_imitation(batched: bool, rounds: int) -> tuple[float, dict]:
    entry = finetune_entry()
    config = imitation.ImitationConfig(
        env_id=ENV_ID,
        expert="greedy",
        rounds=rounds,
        steps_per_round=4000,
        n_envs=8,
        seed=1,
        env_kwargs=dict(entry.get("env_kwargs") or {}),
        policy_kwargs=entry["policy_kwargs"],
    )
    seconds = {"labelling": 0.0, "fitting": 0.0}
    collect, fit = imitation.collect_round, imitation.fit

    def batched_collect(*args, **kwargs):
        return collect(*args, **{**kwargs, "batched": batched})

    imitation.collect_round = _timed(batched_collect, seconds, "labelling")
    imitation.fit = _timed(fit, seconds, "fitting")
    try:
        start = time.perf_counter()
        with tempfile.TemporaryDirectory() as work_dir:
            imitation.imitate(config, work_dir, progress=False)
        return time.perf_counter() - start, seconds
    finally:
        imitation.collect_round, imitation.fit = collect, fit


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--ppo-steps", type=int, default=16_000, help="0 skips PPO")
    parser.add_argument("--rounds", type=int, default=3, help="0 skips imitation")
    args = parser.parse_args()
    th.set_num_threads(1)
    if args.ppo_steps:
        rows = {kind: bench_ppo(kind == "batched", args.ppo_steps) for kind in ("dummy", "batched")}
        report(f"PPO {args.ppo_steps} steps", rows, ("rollout", "sgd"), "dummy", "rollouts")
    if args.rounds:
        rows = {
            kind: bench_imitation(kind == "batched", args.rounds)
            for kind in ("chunk by chunk", "batched")
        }
        report(
            f"imitation {args.rounds} rounds",
            rows,
            ("labelling", "fitting"),
            "chunk by chunk",
            "labelling",
        )


def report(title: str, rows: dict, parts: tuple[str, str], before: str, part: str) -> None:
    """Each run's wall-clock and its two parts, then batched against ``before``."""
    for kind, (total, seconds) in rows.items():
        split = ", ".join(f"{name} {seconds[name]:5.1f} s" for name in parts)
        print(f"{title}, {kind:14s}: {total:6.1f} s ({split})")
    (slow, slow_parts), (fast, fast_parts) = rows[before], rows["batched"]
    key = parts[0]
    print(
        f"{title}, batched / {before}: x{slow / fast:.2f} end to end, "
        f"x{slow_parts[key] / fast_parts[key]:.2f} on {part}"
    )
    # Amdahl: what the env could give at most, if it cost nothing at all.
    free = "env" if "env" in slow_parts else key
    for kind, (total, seconds) in rows.items():
        print(
            f"{title}, {kind:14s}: {free} {seconds[free]:5.1f} s; with it free at most "
            f"x{slow / (total - seconds[free]):.2f} of {before} end to end"
        )


if __name__ == "__main__":
    main()
