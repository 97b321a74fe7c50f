"""``satgraph-eval``: run agents on a thesis scenario, write tables and plots.

    satgraph-eval --scenario sat-15 --agents random,lawnmower,greedy,nbv1,nbv3 \\
        --episodes 50 --seed 1000 --workers 2 --backend local --out results/sat-15
"""

from __future__ import annotations

import argparse
import ast
import sys

from sb3_satgraph.cli import fail, restart_with_tuned_allocator, sigterm_as_ctrl_c
from sb3_satgraph.evaluation.scenarios import SCENARIOS


def _parse_value(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text  # a bare word: 'cluttered', a path, ...


def parse_overrides(items: list[str]) -> dict:
    """``--set key=value`` items -> env options (names from the env's ``ENV_OPTIONS``)."""
    from sb3_satgraph.envs.satgraph_env import ENV_OPTIONS

    allowed = set(ENV_OPTIONS)
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set expects key=value, got {item!r}")
        if key not in allowed:
            raise ValueError(
                f"--set: unknown option {key!r}; options: {', '.join(sorted(allowed))}"
            )
        out[key] = _parse_value(value)
    return out


def main(argv: list[str] | None = None) -> int:
    if argv is None:  # started as a command, not called from Python
        restart_with_tuned_allocator()
    parser = argparse.ArgumentParser(
        prog="satgraph-eval",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--scenario", help="scenario name (see --list)")
    parser.add_argument("--list", action="store_true", help="list the scenarios and exit")
    parser.add_argument("--agents", help="comma-separated agents (default: the scenario's)")
    parser.add_argument("--episodes", type=int, help="episodes per point and agent")
    parser.add_argument("--seed", type=int, default=1000, help="base seed (default 1000)")
    parser.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    parser.add_argument(
        "--batch-size",
        type=int,
        default=50,
        help="episodes of a learned agent played in lockstep, one policy call per step "
        "(default 50; 1 = one by one)",
    )
    parser.add_argument("--backend", choices=("local", "ray"), default="local")
    parser.add_argument("--address", help="Ray cluster address (default: start a local Ray)")
    parser.add_argument(
        "--ray-listen-all",
        action="store_true",
        help="let a local Ray listen on this machine's address, so that other machines "
        "can join it (default: 127.0.0.1 only; see docs/security.md)",
    )
    parser.add_argument(
        "--out", default=None, help="output folder (default eval_output/<scenario>)"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override an env option of the scenario (repeatable)",
    )
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument(
        "--compare-to",
        metavar="AGENT",
        help="reference of the paired per-episode comparison with every other agent "
        "(default: the first learned agent)",
    )
    args = parser.parse_args(argv)
    if args.list:
        width = max(map(len, SCENARIOS))
        for name, scenario in SCENARIOS.items():
            print(f"{name:{width}}  {scenario.description}")
        return 0
    if not args.scenario:
        parser.error("--scenario is required (or --list)")
    if args.workers is not None and args.workers < 1:
        fail(parser, f"--workers must be >= 1 (leave it out for all cores), got {args.workers}")
    agents = None
    if args.agents is not None:
        agents = [name.strip() for name in args.agents.split(",") if name.strip()]
        if not agents:
            fail(parser, "--agents is empty; name at least one agent (or leave it out)")
    from sb3_satgraph.evaluation.harness import evaluate

    out = args.out or f"eval_output/{args.scenario}"
    restore_sigterm = sigterm_as_ctrl_c()  # `kill` stops the run as Ctrl-C does
    try:
        result = evaluate(
            args.scenario,
            agents=agents,
            episodes=args.episodes,
            seed=args.seed,
            out=out,
            overrides=parse_overrides(args.set),
            workers=args.workers,
            batch_size=args.batch_size,
            backend=args.backend,
            address=args.address,
            make_plots=not args.no_plots,
            compare_to=args.compare_to,
            ray_listen_all=args.ray_listen_all,
        )
    except ValueError as error:
        print(f"satgraph-eval: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"\nsatgraph-eval: interrupted; run the same command again to resume (the "
            f"finished episodes in {out} are kept)",
            file=sys.stderr,
        )
        return 130
    except OSError as error:
        # Any write the harness did not name itself (a plot, a folder of its own).
        where = error.filename or out
        print(f"satgraph-eval: error: cannot write {where} ({error.strerror})", file=sys.stderr)
        return 2
    finally:
        restore_sigterm()
    for spec in result.skipped_agents:
        print(f"note: {spec} is not shipped; skipped")
    print((result.out / "summary.md").read_text())
    print(
        f"wrote {result.out}/: steps.csv.gz, episodes.csv, summary.csv, summary.md"
        + (", paired.csv" if result.paired is not None else "")
        + (f", {len(result.plots)} plots in plots/" if result.plots else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
