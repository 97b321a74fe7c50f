"""``satgraph-imitate``: behaviour cloning + DAgger from a planner, saved as a PPO model.

    satgraph-imitate --env SATGraph-SAT-v0 --expert greedy --rounds 4 \\
        --steps-per-round 8000 --seed 1 --out logs/imitate/sat.zip
    satgraph-train --algo ppo --env SATGraph-SAT-v0 --conf-file ppo_finetune \\
        -i logs/imitate/sat.zip -n 200000 --seed 1

A team (``--env SATGraph-Team-v0``) is labelled robot by robot with the planner's team
plan and trained as one shared policy; ``--initial-model hetero-sat`` starts the student
as independent play of that model, and ``--env-mixture`` mixes set-ups chunk by chunk::

    satgraph-imitate --env SATGraph-Team-v0 --expert greedy --initial-model hetero-sat \
        --env-mixture '[{"num_robots": 2}, {"num_robots": 4}]' --out logs/imitate/team.zip

The env options, the policy options and ``gamma`` come from the env's entry of the zoo
config (default: the package's ``ppo_finetune.yml``, the fine-tuning recipe), so that the
saved model is exactly what ``satgraph-train -i`` continues. The rounds go to
``--work-dir`` (default ``<out>.imitate/``); running the same command again resumes.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from sb3_satgraph.cli import restart_with_tuned_allocator


def _literal(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def zoo_entry(conf: str, env_id: str) -> dict[str, Any]:
    """The env's ``env_kwargs``, ``policy_kwargs`` and ``gamma`` of a zoo config."""
    from sb3_satgraph.training.zoo import resolve_config

    path = resolve_config(conf)
    with open(path) as f:
        config = yaml.safe_load(f)  # zoo configs use standard tags only (docs/security.md)
    if env_id not in config:
        raise ValueError(f"--env {env_id!r} has no entry in {path}; entries: {sorted(config)}")
    entry = config[env_id]
    policy_kwargs = entry.get("policy_kwargs", {})
    if isinstance(policy_kwargs, str):
        policy_kwargs = eval(policy_kwargs, {"dict": dict})  # rl-zoo's own convention
    return {
        "env_kwargs": dict(entry.get("env_kwargs") or {}),
        "policy_kwargs": dict(policy_kwargs),
        "gamma": float(entry.get("gamma", 0.99)),
        "config": str(path),
    }


def _key_values(items: list[str], option: str) -> dict[str, Any]:
    out = {}
    for item in items:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"{option} expects key:value, got {item!r}")
        out[key] = _literal(value)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="satgraph-imitate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--env", required=True, help="env id, e.g. SATGraph-SAT-v0")
    parser.add_argument("--expert", default="greedy", help="teacher agent (default greedy)")
    parser.add_argument("--rounds", type=int, default=4, help="rounds, round 0 = BC (4)")
    parser.add_argument("--steps-per-round", type=int, default=8000, help="states per round")
    parser.add_argument("--n-envs", type=int, default=8, help="episodes side by side (8)")
    parser.add_argument("--epochs", type=int, default=4, help="passes per round (4)")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--lr", type=float, default=1e-3, help="Adam step size (1e-3)")
    parser.add_argument("--beta-decay", type=float, default=0.5, help="teacher share decay")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True, help="the model .zip to write")
    parser.add_argument("--work-dir", help="rounds and students (default <out>.imitate/)")
    parser.add_argument(
        "--conf-file", default="ppo_finetune", help="zoo config of env and policy options"
    )
    parser.add_argument(
        "--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE", help="env options (added)"
    )
    parser.add_argument(
        "--policy-kwargs", nargs="*", default=[], metavar="KEY:VALUE", help="policy options"
    )
    parser.add_argument(
        "--initial-model",
        help="start from this model (a shipped name or .zip) instead of fresh weights",
    )
    parser.add_argument(
        "--env-mixture",
        default="[]",
        metavar="JSON",
        help="list of env-option dicts; chunk i plays entry i mod its length (default [])",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes labelling a round's chunks side by side; same labels for any number (1)",
    )
    parser.add_argument("--no-progress", action="store_true")
    return parser


def main(argv: list[str] | None = None) -> int:
    if argv is None:  # started as a command, not called from Python
        restart_with_tuned_allocator()
    parser = build_parser()
    args = parser.parse_args(argv)
    out = Path(args.out)
    if out.suffix != ".zip":
        parser.error(f"--out must name a .zip file, got {args.out!r}")
    work_dir = Path(args.work_dir) if args.work_dir else out.with_suffix(".imitate")
    from sb3_satgraph.cli import sigterm_as_ctrl_c

    sigterm_as_ctrl_c()  # `kill` stops the run as Ctrl-C does (the rounds so far are kept)
    try:
        return _run(parser, args, out, work_dir)
    except OSError as error:
        # A read-only or full --out / --work-dir: one line naming the path.
        where = error.filename or out
        parser.exit(2, f"satgraph-imitate: error: cannot write {where} ({error.strerror})\n")


def _run(
    parser: argparse.ArgumentParser, args: argparse.Namespace, out: Path, work_dir: Path
) -> int:
    """The run of :func:`main`, whose ``OSError`` it turns into one line."""
    from sb3_satgraph.training.imitation import ImitationConfig, imitate, read_log

    if not out.parent.is_dir() and out.parent != Path(""):
        out.parent.mkdir(parents=True, exist_ok=True)
    try:
        entry = zoo_entry(args.conf_file, args.env)
        try:
            mixture = json.loads(args.env_mixture)
        except json.JSONDecodeError as error:
            raise ValueError(f"--env-mixture is not JSON ({error}): {args.env_mixture!r}") from None
        config = ImitationConfig(
            env_id=args.env,
            expert=args.expert,
            rounds=args.rounds,
            steps_per_round=args.steps_per_round,
            n_envs=args.n_envs,
            epochs=args.epochs,
            batch_size=args.batch_size,
            learning_rate=args.lr,
            beta_decay=args.beta_decay,
            gamma=entry["gamma"],
            seed=args.seed,
            env_kwargs={**entry["env_kwargs"], **_key_values(args.env_kwargs, "--env-kwargs")},
            policy_kwargs={
                **entry["policy_kwargs"],
                **_key_values(args.policy_kwargs, "--policy-kwargs"),
            },
            initial_model=args.initial_model,
            env_mixture=mixture,
        )
        from sb3_satgraph.evaluation.agents import check_agent

        check_agent(config.expert)
        if args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        model = imitate(config, work_dir, progress=not args.no_progress, workers=args.workers)
    except ValueError as error:
        parser.exit(2, f"satgraph-imitate: error: {error}\n")
    except KeyboardInterrupt:
        parser.exit(130, f"\ninterrupted; run the same command again to resume ({work_dir})\n")
    model.save(out)
    log = read_log(work_dir)
    summary = {"out": str(out), "work_dir": str(work_dir), "rounds": log}
    (work_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    last = log[-1]
    print(
        f"wrote {out}: {last['dataset']} labelled states, cross-entropy to {config.expert} "
        f"{last['cross_entropy_after']:.3f} nats, agreement {last['agreement_after']:.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
