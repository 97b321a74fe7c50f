"""Environment steps per second (15x15 cluttered, sat, 6 targets, random valid actions,
observation built every step, one process; then 21x21, a PRM, the ROS building map and
the 4-robot team env of ``team-21`` with and without the channels' C kernels),
then the batched env (:class:`~sb3_satgraph.envs.SATGraphVecEnv`) at B = 1, 8, 64, 256
beside the single env, with the thesis observation and with the shipped models' three
channels.

Run: ``make bench`` or ``python benchmarks/bench_env.py [--steps N] [--batched-only]
[--batch-sizes 1,8,64,256] [--rounds 3]``; ``--profile B`` prints instead where 200
array steps of the batched env with the three channels at B slots spend their time
(cProfile, after 20).

The batched figures are episode-steps per second summed over the B slots. Each ratio is to
the single env (``gym.make``) with the same observation: ``--rounds`` rounds (3) time the
single env and then the batched env at each B in turn, a ratio is one round's batched
rate over that round's single rate, and the figures printed are the rounds' medians.
All slots of the batched env start together and, on ``sat`` (no termination), end
together every ``max_steps`` (800) array steps. A measurement runs at least that many
array steps, so that it covers whole episodes as the single env's does (a step late in an
episode, with more targets known, costs more than an early one); one that covers fewer
episode ends than its steps imply is charged the missing resets at the time of a full
reset of its slots, timed apart, so that every figure includes its resets as the single
env's does.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import sb3_satgraph  # noqa: F401  (registers the envs)
from sb3_satgraph.envs import SATGraphVecEnv

SAT = dict(task="sat", grid_size=15, obstacles="cluttered", num_targets=6)
#: The channels the shipped models read.
THREE_CHANNELS = ("belief_mass", "view_gain", "reach_gain")
#: name -> (observation options, (scale, power)): a measurement at B slots runs
#: ``scale * steps * B**power`` episode-steps (a few seconds each at the default --steps).
OBSERVATIONS = {
    "thesis": ({}, (0.5, 0.45)),
    "3-channel": ({"observation_channels": THREE_CHANNELS}, (0.2, 0.25)),
}
WARMUP_STEPS = 3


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


def bench_batched(num_envs: int, array_steps: int, seed: int = 0, **options) -> dict:
    """Episode-steps per second, summed over the slots, of ``SATGraphVecEnv(num_envs,
    "SATGraph-v0", **options)`` under random valid actions, its resets included."""
    venv = SATGraphVecEnv(num_envs, env_id="SATGraph-v0", **options)
    # Whole episodes, as the single env's figure covers: a step late in an episode, with
    # more targets known, costs more than an early one.
    array_steps = max(array_steps, venv.config.max_steps)
    venv.seed(seed)
    venv.reset()
    start = time.perf_counter()
    obs = venv.reset()
    reset_time = time.perf_counter() - start
    rng = np.random.default_rng(seed)

    def step():
        mask = obs["action_mask"]
        return venv.step((rng.random(mask.shape) * mask).argmax(1))

    for _ in range(WARMUP_STEPS):
        obs, _, _, _ = step()
    ends = 0
    start = time.perf_counter()
    for _ in range(array_steps):
        obs, _, dones, _ = step()
        ends += int(dones.sum())
    elapsed = time.perf_counter() - start
    episode_length = venv.config.max_steps
    venv.close()
    missing = max(0.0, array_steps * num_envs / episode_length - ends)
    charged = missing * reset_time / num_envs
    return {
        "rate": array_steps * num_envs / (elapsed + charged),
        "array_steps": array_steps,
        "seconds": elapsed + charged,
        "reset_ms": 1e3 * reset_time,
        "episode_length": episode_length,
    }


def batched_section(steps: int, batch_sizes: list[int], rounds: int = 3) -> None:
    """The single env, then the batched env at each B, ``rounds`` times in turn: each
    ratio is a round's batched rate over the same round's single rate, so that a slow
    spell of the machine falls on both sides of it; the figures are the rounds' medians."""
    print(
        "batched env, 15x15 cluttered sat, 6 targets, random valid actions, observation "
        "built every step (episode-steps/s summed over the slots, one process; "
        f"x = to the single env of the same observation, the median of {rounds} rounds "
        "of both in turn, the rounds' range in brackets)"
    )
    for name, (options, (scale, power)) in OBSERVATIONS.items():
        single_steps = max(100, round(scale * steps))
        singles, runs = [], {num_envs: [] for num_envs in batch_sizes}
        for _ in range(rounds):
            singles.append(bench_env(single_steps, **SAT, **options))
            for num_envs in batch_sizes:
                array_steps = max(10, round(scale * steps * num_envs**power / num_envs))
                runs[num_envs].append(bench_batched(num_envs, array_steps, **SAT, **options))
        print(
            f"single  {name:<9}      : {np.median(singles):10,.0f} steps/s "
            f"({rounds} x {single_steps:,} steps)"
        )
        for num_envs, results in runs.items():
            rates = [r["rate"] for r in results]
            ratios = [rate / single for rate, single in zip(rates, singles, strict=True)]
            r = results[0]
            print(
                f"batched {name:<9} B={num_envs:<4}: {np.median(rates):10,.0f} steps/s "
                f"x{np.median(ratios):.2f} [x{min(ratios):.2f}-x{max(ratios):.2f}]  "
                f"({rounds} x {r['array_steps']:,} array steps; a reset of all slots "
                f"{np.median([r['reset_ms'] for r in results]):,.0f} ms, "
                f"one per {r['episode_length']} steps)"
            )


#: The team set-up of ``team-21`` with the team model's observation.
TEAM = dict(
    num_robots=4,
    grid_size=21,
    obstacles="cluttered",
    num_targets=(10, 20),
    max_steps=500,
    observation_channels=THREE_CHANNELS,
    team_aware_channels=True,
)


def bench_team(steps: int, seed: int = 0) -> float:
    """Team steps per second (one step moves every robot and builds every robot's
    observation) of ``SATGraphTeamEnv(**TEAM)`` under random valid actions."""
    from sb3_satgraph.envs import SATGraphTeamEnv

    env = SATGraphTeamEnv(**TEAM)
    rng = np.random.default_rng(seed)
    observations, _ = env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        actions = {
            agent: int(rng.choice(np.flatnonzero(obs["action_mask"])))
            for agent, obs in observations.items()
        }
        observations, _, terminations, truncations, _ = env.step(actions)
        if any(terminations.values()) or any(truncations.values()):
            observations, _ = env.reset()
    return steps / (time.perf_counter() - start)


def team_section(steps: int) -> None:
    """The team env with and without the channels' C kernels (the same numbers)."""
    from sb3_satgraph.world import kernels

    team_steps = max(50, steps // 100)
    fast = bench_team(team_steps)
    with kernels.disabled():
        slow = bench_team(team_steps)
    print(
        f"team env, 4 robots, 21x21 cluttered, 10-20 targets, team-aware channels: "
        f"{fast:,.0f} team steps/s with the C kernels, {slow:,.0f} with numpy "
        f"(x{fast / slow:.2f}; {team_steps} steps each)"
    )


def profile_batched(num_envs: int, seed: int = 0) -> None:
    """cProfile's top functions (own time) of 200 array steps of ``SATGraphVecEnv(num_envs)``
    with the three channels, random valid actions, after 20 unprofiled ones."""
    import cProfile
    import pstats

    venv = SATGraphVecEnv(
        num_envs, env_id="SATGraph-v0", **SAT, observation_channels=THREE_CHANNELS
    )
    venv.seed(seed)
    obs = venv.reset()
    rng = np.random.default_rng(seed)

    def run(steps: int) -> None:
        nonlocal obs
        for _ in range(steps):
            mask = obs["action_mask"]
            obs, _, _, _ = venv.step((rng.random(mask.shape) * mask).argmax(1))

    run(20)
    profiler = cProfile.Profile()
    profiler.runcall(run, 200)
    venv.close()
    pstats.Stats(profiler).sort_stats("tottime").print_stats(15)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=40_000, help="scales every step budget")
    parser.add_argument(
        "--batched-only", action="store_true", help="only the batched env and its single env"
    )
    parser.add_argument(
        "--batch-sizes",
        default="1,8,64,256",
        help="comma-separated B of the batched env (default: 1,8,64,256)",
    )
    parser.add_argument(
        "--rounds", type=int, default=3, help="rounds of the single and batched envs in turn"
    )
    parser.add_argument(
        "--profile", type=int, metavar="B", help="profile the batched env with channels at B"
    )
    args = parser.parse_args()
    if args.profile:
        profile_batched(args.profile)
        return
    batch_sizes = [int(b) for b in args.batch_sizes.split(",") if b.strip()]
    if not args.batched_only:
        sat = SAT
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
        team_section(args.steps)
    if batch_sizes:
        batched_section(args.steps, batch_sizes, args.rounds)


if __name__ == "__main__":
    main()
