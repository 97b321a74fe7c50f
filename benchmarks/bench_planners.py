"""Cost and quality of every agent on one scenario: J-bar (paired) and ms per decision.

Every agent meets the same episodes (the harness, one worker, so the timings are one
process's); the time of each decision is the wall-clock of one ``act`` call on one
observation (a learned policy decides one robot at a time here, without the harness's
lockstep batches), measured over the first ``--timed`` episodes.

Run: ``python benchmarks/bench_planners.py [--scenario heldout-sat] [--episodes 30]``
(``make bench`` runs it with a few episodes; ``--out`` keeps the episodes, so adding
an agent to a finished run plays only that agent's).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from sb3_satgraph.evaluation import evaluate
from sb3_satgraph.evaluation.agents import make_agent
from sb3_satgraph.evaluation.recorder import make_env, reset_env, step_env
from sb3_satgraph.evaluation.runner import episode_seed
from sb3_satgraph.evaluation.scenarios import get_scenario

AGENTS = ("random", "lawnmower", "greedy", "nbv1", "nbv3", "rollout", "hetero:sat")


def decision_ms(spec: str, scenario: str, episodes: int, seed: int, max_steps: int) -> float:
    """Median milliseconds of one decision of ``spec`` over the first episodes."""
    agent = make_agent(spec)
    (label, options), *_ = get_scenario(scenario).points()
    env = make_env({**options, **agent.env_options})
    times = []
    for i in range(episodes):
        episode = episode_seed(seed, label, i)
        observations, infos = reset_env(env, episode)
        agent.reset(env, episode)
        for _ in range(min(env.config.max_steps, max_steps)):
            start = time.perf_counter()
            actions = agent.act_team(observations, infos)
            times.append(time.perf_counter() - start)
            observations, _, terminated, truncated, infos = step_env(env, actions)
            if terminated or truncated:
                break
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default="heldout-sat")
    parser.add_argument("--agents", default=",".join(AGENTS))
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--timed", type=int, default=2, help="episodes timed per agent")
    parser.add_argument("--timed-steps", type=int, default=200, help="steps timed per episode")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--reference", default="greedy", help="paired against this agent")
    parser.add_argument(
        "--out", help="keep the episodes here (a rerun reuses those already played)"
    )
    args = parser.parse_args()
    agents = args.agents.split(",")
    with tempfile.TemporaryDirectory() as scratch:
        out = args.out or scratch
        start = time.perf_counter()
        result = evaluate(
            args.scenario,
            agents=agents,
            episodes=args.episodes,
            seed=args.seed,
            out=out,
            workers=1,
            progress=False,
            make_plots=False,
            compare_to=args.reference,
        )
        minutes = (time.perf_counter() - start) / 60
    summary = result.summary.set_index("agent")
    paired = result.paired.set_index("agent")
    print(f"{args.scenario}, {args.episodes} episodes, base seed {args.seed} ({minutes:.1f} min)")
    print(f"| agent | J-bar | minus {args.reference} [95 % CI] | ms per decision |")
    print("|---|---|---|---|")
    for spec in agents:
        ms = decision_ms(spec, args.scenario, args.timed, args.seed, args.timed_steps)
        jbar = summary.loc[spec, "jbar_mean"]
        if spec == args.reference:
            diff = "-"
        else:
            # paired_table gives reference minus agent: flip it to agent minus reference.
            row = paired.loc[spec]
            diff = f"{-row['diff']:+.3f} [{-row['high']:+.3f}, {-row['low']:+.3f}]"
        print(f"| {spec} | {jbar:.3f} | {diff} | {ms:.2f} |")


if __name__ == "__main__":
    main()
