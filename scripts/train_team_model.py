"""Train (or resume) a team model and export it into sb3_satgraph/models/.

    python scripts/train_team_model.py --from hetero-sat --num-robots 2 --steps 120000
    python scripts/train_team_model.py --recipe team-imitation --expert greedy \
        --from hetero-sat --seed 1 --variant imitation

The shipped ``hetero-sat-team`` (and ``-seed2``, ``--seed 2 --variant seed2``):

    python scripts/train_team_model.py --recipe team-imitation --expert greedy \
        --from hetero-sat --team-aware-channels --seed 1

Recipe ``team-imitation`` (docs/benchmarks.md, "Teams"):
``satgraph-imitate`` on ``SATGraph-Team-v0`` from the team planner ``--expert``, the
student starting as independent play of ``--from``, its chunks mixing 2 and 4 robots on
21x21 empty and cluttered maps with 10-20 targets and ``--max-steps`` steps
(:data:`TEAM_MIXTURE`, the regime of the ``team-21`` scenario), rounds kept in
``logs/pretrained/<name>/imitate/`` and resumed when run again; ``--steps`` > 0 adds PPO
fine-tuning from the cloned model, in the same regime (map size, targets, episode length,
team-aware channels) with ``--num-robots`` robots in each team env. Use a ``--variant`` so
that the shipped ``<from>-team.zip`` is not replaced.

Recipe ``team-warm-start`` (measured, not shipped): the team model starts as
independent play of the shipped single-robot model ``--from``
(``sb3_satgraph.training.team.team_model_from_single``: the same network with a zero
weight on the team column), then ``--steps`` robot steps of PPO
fine-tuning on ``SATGraph-Team-v0`` with ``zoo_configs/ppo_finetune.yml``
(``satgraph-train -i``), checkpointed into ``logs/pretrained/<name>/`` and resumed from
the newest checkpoint when run again. Writes ``sb3_satgraph/models/<from>-team.zip`` and
its ``.json`` (recipe, initial model and its hash, team size, steps, wall-clock, commit).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from _shipping import git_commit, ship_model
from stable_baselines3 import PPO

from sb3_satgraph.cli.imitate import zoo_entry
from sb3_satgraph.evaluation.runner import file_hash
from sb3_satgraph.pretrained import load_pretrained, model_path, write_metadata
from sb3_satgraph.training.team import team_model_from_single

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "SATGraph-Team-v0"
#: The imitation recipe's set-ups, chunk by chunk (``satgraph-imitate --env-mixture``).
TEAM_MIXTURE = [
    {"num_robots": 4, "obstacles": "cluttered"},
    {"num_robots": 2, "obstacles": "empty"},
    {"num_robots": 4, "obstacles": "empty"},
    {"num_robots": 2, "obstacles": "cluttered"},
]
#: Options of every chunk of the imitation recipe besides the zoo config's.
TEAM_IMITATION_ENV = {"grid_size": 21, "num_targets": (10, 20), "max_steps": 500}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--from", dest="single", default="hetero-sat", help="shipped model")
    parser.add_argument("--num-robots", type=int, default=2)
    parser.add_argument(
        "--recipe", choices=("team-imitation", "team-warm-start"), default="team-warm-start"
    )
    parser.add_argument("--steps", type=int, default=0, help="robot steps of PPO")
    parser.add_argument("--expert", default="greedy", help="teacher of team-imitation")
    parser.add_argument(
        "--max-steps", type=int, default=500, help="team-imitation episode length (500)"
    )
    parser.add_argument(
        "--team-aware-channels",
        action="store_true",
        help="team-imitation: each robot's gain channels count the others' views as seen",
    )
    parser.add_argument("--rounds", type=int, default=5, help="imitation rounds")
    parser.add_argument("--steps-per-round", type=int, default=24000, help="imitation states")
    parser.add_argument("--imitation-epochs", type=int, default=3, help="passes per round")
    parser.add_argument("--imitation-lr", type=float, default=5e-4, help="imitation step size")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--save-freq", type=int, default=8000, help="team steps")
    parser.add_argument("--variant", default="", help="suffix, e.g. seed2")
    args = parser.parse_args()
    name = f"{args.single}-team" + (f"-{args.variant}" if args.variant else "")
    log_root = ROOT / "logs" / "pretrained" / name
    log_root.mkdir(parents=True, exist_ok=True)
    env_kwargs = {**zoo_entry("ppo_finetune", ENV_ID)["env_kwargs"], "num_robots": args.num_robots}
    start = time.time()
    initial = log_root / "initial.zip"
    imitation: dict = {}
    if args.recipe == "team-imitation":
        initial = log_root / "imitated.zip"
        imitation_env = {**TEAM_IMITATION_ENV, "max_steps": args.max_steps}
        if args.team_aware_channels:
            imitation_env["team_aware_channels"] = True
        command = [
            str(Path(sys.executable).with_name("satgraph-imitate")),
            *("--env", ENV_ID, "--expert", args.expert, "--initial-model", args.single),
            *("--rounds", str(args.rounds), "--steps-per-round", str(args.steps_per_round)),
            *("--epochs", str(args.imitation_epochs), "--lr", str(args.imitation_lr)),
            *("--seed", str(args.seed), "--out", str(initial)),
            *("--work-dir", str(log_root / "imitate"), "--no-progress"),
            *("--env-mixture", json.dumps(TEAM_MIXTURE)),
            "--env-kwargs",
            *(f"{key}:{value!r}" for key, value in imitation_env.items()),
            *(f"{key}:{value!r}" for key, value in env_kwargs.items() if key != "num_robots"),
        ]
        if not initial.is_file():
            subprocess.run(command, check=True, cwd=ROOT)
        summary = json.loads((log_root / "imitate" / "summary.json").read_text())
        last = summary["rounds"][-1]
        imitation = {
            "teacher": args.expert,
            "env_mixture": TEAM_MIXTURE,
            "env_kwargs": imitation_env,
            "rounds": len(summary["rounds"]),
            "labelled_states": last["dataset"],
            "cross_entropy": round(last["cross_entropy_after"], 4),
            "agreement": round(last["agreement_after"], 4),
            "wall_clock_s": round(sum(r["wall_clock_s"] for r in summary["rounds"]), 1),
        }
    elif not initial.is_file():
        single = load_pretrained(args.single)
        extra = {k: v for k, v in env_kwargs.items() if k not in ("num_robots",)}
        extra.pop("observation_channels", None)  # the single model's own are used
        team_model_from_single(single, args.num_robots, args.seed, extra).save(initial)
    if args.recipe == "team-warm-start" and args.steps <= 0:
        parser.error("--recipe team-warm-start needs --steps > 0 (robot steps of PPO)")
    if imitation:
        # PPO plays the cloned student in its imitation regime (map size, targets, episode
        # length, team-aware channels), with --num-robots robots in every team env.
        env_kwargs = {**env_kwargs, **imitation["env_kwargs"], "num_robots": args.num_robots}
    command = [
        str(Path(sys.executable).with_name("satgraph-train")),
        *("--algo", "ppo", "--env", ENV_ID, "--seed", str(args.seed)),
        *("-n", str(args.steps), "-f", str(log_root), "--save-freq", str(args.save_freq)),
        *("--eval-freq", "-1", "--log-interval", "1", "--conf-file", "ppo_finetune"),
        "--env-kwargs",
        *(f"{key}:{value!r}" for key, value in env_kwargs.items()),
    ]
    checkpoints = list((log_root / "ppo").glob(f"{ENV_ID}_*/rl_model_*_steps.zip"))
    finals = list((log_root / "ppo").glob(f"{ENV_ID}_*/{ENV_ID}.zip"))
    newest = max((int(p.stem.split("_")[2]) for p in checkpoints), default=0)
    if args.steps > 0 and not (finals and newest >= args.steps):
        if checkpoints:
            folder = max(checkpoints, key=lambda p: int(p.stem.split("_")[2])).parent
            command += ["--resume", str(folder)]
        else:
            command += ["-i", str(initial)]
        subprocess.run(command, check=True, cwd=ROOT)
    if args.steps > 0:
        final = max((log_root / "ppo").glob(f"{ENV_ID}_*/{ENV_ID}.zip"), key=os.path.getmtime)
    else:
        final = initial
    model = PPO.load(final, device="cpu")
    # The team sizes it was trained with: imitation's mixture, then PPO's teams.
    trained_robots = [e["num_robots"] for e in TEAM_MIXTURE] if imitation else []
    if args.steps > 0:
        trained_robots.append(args.num_robots)
    shipped = ship_model(final, name)
    meta = {
        "name": name,
        "env_id": ENV_ID,
        "task": "sat",
        "gnn": "hetero",
        "algo": "ppo",
        "seed": args.seed,
        "timesteps": int(model.num_timesteps),
        "config": "zoo_configs/ppo_finetune.yml",
        "overrides": [],
        "w_search": 1.0,
        "w_track": 1.0,
        "recipe": args.recipe,
        **({"imitation": imitation} if imitation else {}),
        "initial_model": args.single,
        "initial_model_sha256": file_hash(model_path(args.single)),
        # The largest team it was trained with (the env make_pretrained_env builds).
        "num_robots": max(trained_robots),
        **({"ppo_num_robots": args.num_robots} if args.steps > 0 else {}),
        "team_column": True,
        "team_aware_channels": bool(
            model.policy.features_extractor_kwargs.get("team_aware_channels", False)
        ),
        "observation_channels": list(env_kwargs.get("observation_channels", [])),
        # What make_pretrained_env builds besides the env id's defaults (the padding).
        **(
            {"env_kwargs": {k: v for k, v in TEAM_IMITATION_ENV.items() if k != "max_steps"}}
            if args.recipe == "team-imitation"
            else {}
        ),
        "abstract_input": model.policy.features_extractor.network.abstract_input,
        "ppo_steps": int(model.num_timesteps),
        "wall_clock_s": round(time.time() - start, 1),
        "git_commit": git_commit(),
    }
    write_metadata(shipped, meta)
    print(json.dumps(meta, indent=2))


if __name__ == "__main__":
    main()
