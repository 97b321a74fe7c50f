"""``satgraph-demo``: the pretrained search-and-track policy against the baselines.

Runs the ``demo`` scenario (15x15 cluttered maps, 1 to 6 unknown targets, 800 steps) for
a handful of episodes with the shipped ``hetero:sat`` policy, NBV with horizon 1 and 3,
greedy, lawnmower and random, prints the summary table, and writes the plots and an
animated GIF of one episode of the learned policy to the output folder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sb3_satgraph.cli import fail
from sb3_satgraph.evaluation import evaluate
from sb3_satgraph.evaluation.agents import check_agent, make_agent
from sb3_satgraph.evaluation.animation import record_gif
from sb3_satgraph.evaluation.runner import episode_seed
from sb3_satgraph.evaluation.scenarios import get_scenario

DEMO_AGENTS = ("hetero:sat", "nbv1", "nbv3", "greedy", "lawnmower", "random")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="satgraph-demo", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("demo_output"))
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--steps", type=int, default=None, help="episode length (default 800)")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        fail(parser, f"--episodes must be >= 1, got {args.episodes}")
    if args.steps is not None and args.steps < 1:
        fail(parser, f"--steps must be >= 1, got {args.steps}")
    if args.workers is not None and args.workers < 1:
        fail(parser, f"--workers must be >= 1 (leave it out for all cores), got {args.workers}")
    from sb3_satgraph.cli import sigterm_as_ctrl_c

    restore_sigterm = sigterm_as_ctrl_c()  # `kill` stops the demo as Ctrl-C does
    try:
        return _run(args)
    except ValueError as error:
        fail(parser, str(error))
    except OSError as error:
        fail(parser, f"cannot write {error.filename or args.out} ({error.strerror})")
    except KeyboardInterrupt:
        parser.exit(
            130,
            f"\n{parser.prog}: interrupted; run the same command again to resume (the "
            f"finished episodes in {args.out} are kept)\n",
        )
    finally:
        restore_sigterm()


def _run(args: argparse.Namespace) -> int:
    agents = []
    for spec in DEMO_AGENTS:
        try:
            check_agent(spec)
            agents.append(spec)
        except ValueError as error:
            print(f"note: skipping {spec}: {error}")
    overrides = {} if args.steps is None else {"max_steps": args.steps}
    result = evaluate(
        "demo",
        agents=agents,
        episodes=args.episodes,
        seed=args.seed,
        out=args.out,
        overrides=overrides,
        workers=args.workers,
    )
    print((result.out / "summary.md").read_text())

    star = agents[0]
    options = get_scenario("demo").points(overrides)[0][1]
    gif = record_gif(
        options,
        make_agent(star),
        episode_seed(args.seed, "all", 0),
        args.out / f"episode_{star.replace(':', '-')}.gif",
    )
    print(f"wrote to {args.out}/:")
    print("  summary.md, summary.csv   the table above (mean / std over episodes)")
    print("  episodes.csv, steps.csv.gz  per-episode and per-step metrics")
    for path in result.plots:
        print(f"  {path.relative_to(args.out)}")
    print(f"  {gif.relative_to(args.out)}   one episode of {star}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
