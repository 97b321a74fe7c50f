"""Train (or resume) one of the shipped models and export it into sb3_satgraph/models/.

    python scripts/train_pretrained.py --task sat --gnn hetero --steps 150000
    python scripts/train_pretrained.py --task sat --recipe imitation --expert greedy \
        --rounds 5 --steps-per-round 8000 --steps 200000

Recipe ``ppo`` (the thesis): PPO from scratch with ``zoo_configs/ppo.yml``. Recipe
``imitation``: ``satgraph-imitate`` from ``--expert`` (behaviour cloning + DAgger), then
``--steps`` of PPO fine-tuning with ``zoo_configs/ppo_finetune.yml`` (``satgraph-train -i``).

Runs ``satgraph-train`` (rl-zoo3) with the package's zoo config, checkpoints every
``--save-freq`` steps into ``logs/pretrained/``, resumes from the newest checkpoint when
run again, and finally writes ``sb3_satgraph/models/<gnn>-<task>.zip`` plus a ``.json``
with the config, seed, steps, wall-clock and git commit that made it. With the imitation
recipe the shipped file is then the best of the cloned model and the PPO checkpoints on
validation episodes (``scripts/select_checkpoint.py``; ``--select-episodes 0`` keeps the
last checkpoint).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from _shipping import git_commit, ship_model
from bound_target_xi import bound_target_xi
from select_checkpoint import select_and_ship
from stable_baselines3 import PPO

from sb3_satgraph.pretrained import read_metadata, write_metadata

ROOT = Path(__file__).resolve().parents[1]
ENV_OF_TASK = {
    "sat": "SATGraph-SAT-v0",
    "search": "SATGraph-Search-v0",
    "track": "SATGraph-Track-v0",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", choices=sorted(ENV_OF_TASK), required=True)
    parser.add_argument(
        "--env-id",
        help="train on this registered env instead of the task's (e.g. SATGraph-SAT-PRM-v0)",
    )
    parser.add_argument("--gnn", choices=["hetero", "gcn", "static_attention"], default="hetero")
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--n-epochs", type=int, default=10)
    parser.add_argument("--save-freq", type=int, default=16000)
    parser.add_argument("--w-search", type=float, default=1.0, help="reward weight (env option)")
    parser.add_argument("--w-track", type=float, default=1.0, help="reward weight (env option)")
    parser.add_argument("--variant", default="", help="suffix of the model name, e.g. track3")
    parser.add_argument("--recipe", choices=("ppo", "imitation"), default="ppo")
    parser.add_argument("--expert", default="greedy", help="teacher of the imitation recipe")
    parser.add_argument("--rounds", type=int, default=5, help="imitation rounds")
    parser.add_argument("--steps-per-round", type=int, default=8000, help="imitation states")
    parser.add_argument("--imitation-epochs", type=int, default=4, help="passes per round")
    parser.add_argument(
        "--imitation-workers", type=int, default=1, help="processes labelling (satgraph-imitate)"
    )
    parser.add_argument(
        "--select-episodes",
        type=int,
        default=60,
        help="imitation recipe: validation episodes that choose the shipped checkpoint "
        "(scripts/select_checkpoint.py); 0 ships the last one",
    )
    parser.add_argument(
        "--bound-target-xi",
        action="store_true",
        help="imitation recipe: clip target_xi at the cloning data's largest value "
        "(scripts/bound_target_xi.py)",
    )
    args = parser.parse_args()

    env_id = args.env_id or ENV_OF_TASK[args.task]
    name = f"{args.gnn}-{args.task}" + (f"-{args.variant}" if args.variant else "")
    shipped = ROOT / "sb3_satgraph" / "models" / f"{name}.json"
    shipped_meta = read_metadata(shipped) if shipped.exists() else {}
    trained = shipped_meta.get("selection", {}).get("ppo_steps_trained", 0)
    if shipped_meta.get("recipe", "ppo") == args.recipe and (
        max(shipped_meta.get("timesteps", 0), trained) >= args.steps
    ):
        print(f"{name}: shipped with >= {args.steps} steps, nothing to do")
        return
    log_root = ROOT / "logs" / "pretrained" / name
    conf = "ppo_finetune" if args.recipe == "imitation" else "ppo"
    if args.recipe == "imitation":
        params = []  # the cloned model's own policy; epochs of the fine-tuning config
    else:
        params = [
            f"n_epochs:{args.n_epochs}",
            f"policy_kwargs:dict(gnn='{args.gnn}',hidden_dim=64)",
        ]
    command = [
        str(Path(sys.executable).with_name("satgraph-train")),
        "--algo",
        "ppo",
        "--env",
        env_id,
        "--seed",
        str(args.seed),
        "-n",
        str(args.steps),
        "-f",
        str(log_root),
        "--save-freq",
        str(args.save_freq),
        "--eval-freq",
        "-1",
        "--progress",
        "--log-interval",
        "1",
        "--conf-file",
        conf,
    ]
    if params:
        command += ["-params", *params]
    from sb3_satgraph.cli.imitate import zoo_entry

    env_kwargs = zoo_entry(conf, env_id)["env_kwargs"]
    reward_kwargs = {}
    if (args.w_search, args.w_track) != (1.0, 1.0):
        reward_kwargs = {"w_search": args.w_search, "w_track": args.w_track}
        # --env-kwargs replaces the config's env_kwargs, so the config's are repeated.
        command += ["--env-kwargs"] + [
            f"{key}:{value!r}" for key, value in {**env_kwargs, **reward_kwargs}.items()
        ]
    imitation = {}
    imitation_ran = False
    wall = 0.0
    if args.recipe == "imitation":
        cloned = log_root / "imitate" / "cloned.zip"
        imitate = [
            str(Path(sys.executable).with_name("satgraph-imitate")),
            "--env",
            env_id,
            "--expert",
            args.expert,
            "--rounds",
            str(args.rounds),
            "--steps-per-round",
            str(args.steps_per_round),
            "--epochs",
            str(args.imitation_epochs),
            "--seed",
            str(args.seed),
            "--out",
            str(cloned),
            "--workers",
            str(args.imitation_workers),
        ]
        if reward_kwargs:
            imitate += ["--env-kwargs"] + [f"{k}:{v!r}" for k, v in reward_kwargs.items()]
        if args.gnn != "hetero":  # an ablation: same observation and recipe, other network
            imitate += ["--policy-kwargs", f"gnn:{args.gnn!r}"]
        start = time.time()
        imitation_ran = not cloned.is_file()
        if imitation_ran:
            subprocess.run(imitate, check=True, cwd=ROOT)
        wall += time.time() - start
        summary = json.loads((cloned.with_suffix(".imitate") / "summary.json").read_text())
        rounds = summary["rounds"]
        imitation = {
            "expert": args.expert,
            "rounds": len(rounds),
            "steps_per_round": args.steps_per_round,
            "epochs": args.imitation_epochs,
            "labelled_states": rounds[-1]["dataset"],
            "cross_entropy_to_expert": round(rounds[-1]["cross_entropy_after"], 4),
            "agreement_with_expert": round(rounds[-1]["agreement_after"], 4),
            "wall_clock_s": round(sum(r["wall_clock_s"] for r in rounds), 1),
        }
    checkpoints = list((log_root / "ppo").glob(f"{env_id}_*/rl_model_*_steps.zip"))
    finals = list((log_root / "ppo").glob(f"{env_id}_*/{env_id}.zip"))
    newest_steps = max((int(p.stem.split("_")[2]) for p in checkpoints), default=0)
    if finals and newest_steps >= args.steps:
        print(f"{name}: trained to {newest_steps} steps already; exporting")
    else:
        if checkpoints:  # resume the run folder holding the newest checkpoint
            newest = max(checkpoints, key=lambda p: int(p.stem.split("_")[2]))
            command += ["--resume", str(newest.parent)]
        elif args.recipe == "imitation":
            command += ["-i", str(cloned)]
        start = time.time()
        subprocess.run(command, check=True, cwd=ROOT)
        wall += time.time() - start

    # rl-zoo saves the final model in the newest run folder of this env.
    final = max(
        (log_root / "ppo").glob(f"{env_id}_*/{env_id}.zip"), key=lambda p: p.stat().st_mtime
    )
    model = PPO.load(final, device="cpu")
    shipped = ship_model(final, name)
    meta_path = shipped.with_suffix(".json")
    previous = read_metadata(meta_path) if meta_path.exists() else {}
    # A resumed run adds its time to the earlier part's; a model of another recipe is
    # being replaced, and its time does not count.
    earlier = (
        previous.get("wall_clock_s", 0.0) if previous.get("recipe", "ppo") == args.recipe else 0.0
    )
    if imitation and not imitation_ran:
        earlier += imitation["wall_clock_s"]  # the cloning ran before this call
    commit = git_commit()
    meta = {
        "name": name,
        "env_id": env_id,
        "task": args.task,
        "gnn": args.gnn,
        "algo": "ppo",
        "seed": args.seed,
        "timesteps": int(model.num_timesteps),
        "config": f"zoo_configs/{conf}.yml",
        "overrides": params,
        "w_search": args.w_search,
        "w_track": args.w_track,
        "recipe": args.recipe,
        "observation_channels": list(env_kwargs.get("observation_channels", [])),
        "abstract_input": model.policy.features_extractor.network.abstract_input,
        "wall_clock_s": round(earlier + wall, 1),
        "git_commit": commit,
    }
    if imitation:
        meta["imitation"] = imitation
        meta["ppo_steps"] = int(model.num_timesteps)
    write_metadata(shipped, meta)
    if args.recipe == "imitation" and args.select_episodes > 0:
        select_and_ship(name, episodes=args.select_episodes)
    if args.recipe == "imitation" and args.bound_target_xi:
        bound_target_xi(name)
    meta = read_metadata(shipped)
    print(json.dumps(meta, indent=2))


if __name__ == "__main__":
    main()
