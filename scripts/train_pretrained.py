"""Train (or resume) one of the shipped models and export it into sb3_satgraph/models/.

    python scripts/train_pretrained.py --task sat --gnn hetero --steps 150000

Runs ``satgraph-train`` (rl-zoo3) with the package's zoo config, checkpoints every
``--save-freq`` steps into ``logs/pretrained/``, resumes from the newest checkpoint when
run again, and finally writes ``sb3_satgraph/models/<gnn>-<task>.zip`` plus a ``.json``
with the config, seed, steps, wall-clock and git commit that made it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from stable_baselines3 import PPO

ROOT = Path(__file__).resolve().parents[1]
ENV_OF_TASK = {
    "sat": "SATGraph-SAT-v0",
    "search": "SATGraph-Search-v0",
    "track": "SATGraph-Track-v0",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", choices=sorted(ENV_OF_TASK), required=True)
    parser.add_argument("--gnn", choices=["hetero", "gcn", "static_attention"], default="hetero")
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--n-epochs", type=int, default=10)
    parser.add_argument("--save-freq", type=int, default=16000)
    parser.add_argument("--w-search", type=float, default=1.0, help="reward weight (env option)")
    parser.add_argument("--w-track", type=float, default=1.0, help="reward weight (env option)")
    parser.add_argument("--variant", default="", help="suffix of the model name, e.g. track3")
    args = parser.parse_args()

    env_id = ENV_OF_TASK[args.task]
    name = f"{args.gnn}-{args.task}" + (f"-{args.variant}" if args.variant else "")
    shipped = ROOT / "sb3_satgraph" / "models" / f"{name}.json"
    if shipped.exists() and json.loads(shipped.read_text())["timesteps"] >= args.steps:
        print(f"{name}: shipped with >= {args.steps} steps, nothing to do")
        return
    log_root = ROOT / "logs" / "pretrained" / name
    params = [f"n_epochs:{args.n_epochs}", f"policy_kwargs:dict(gnn='{args.gnn}',hidden_dim=64)"]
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
        "-params",
        *params,
    ]
    if (args.w_search, args.w_track) != (1.0, 1.0):
        # --env-kwargs replaces the config's env_kwargs, so the reward scale is repeated.
        command += [
            "--env-kwargs",
            "reward_scale:0.1",
            f"w_search:{args.w_search}",
            f"w_track:{args.w_track}",
        ]
    checkpoints = list((log_root / "ppo").glob(f"{env_id}_*/rl_model_*_steps.zip"))
    if checkpoints:  # resume the run folder holding the newest checkpoint
        newest = max(checkpoints, key=lambda p: int(p.stem.split("_")[2]))
        command += ["--resume", str(newest.parent)]
    start = time.time()
    subprocess.run(command, check=True, cwd=ROOT)
    wall = time.time() - start

    # rl-zoo saves the final model in the newest run folder of this env.
    final = max(
        (log_root / "ppo").glob(f"{env_id}_*/{env_id}.zip"), key=lambda p: p.stat().st_mtime
    )
    model = PPO.load(final, device="cpu")
    out = ROOT / "sb3_satgraph" / "models"
    out.mkdir(exist_ok=True)
    # Atomic: an evaluation globbing models/ never loads a half-copied file.
    shutil.copy(final, out / f".{name}.zip.tmp")
    os.replace(out / f".{name}.zip.tmp", out / f"{name}.zip")
    meta_path = out / f"{name}.json"
    previous = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    commit = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    meta = {
        "name": name,
        "env_id": env_id,
        "task": args.task,
        "gnn": args.gnn,
        "algo": "ppo",
        "seed": args.seed,
        "timesteps": int(model.num_timesteps),
        "config": "zoo_configs/ppo.yml",
        "overrides": params,
        "w_search": args.w_search,
        "w_track": args.w_track,
        "wall_clock_s": round(previous.get("wall_clock_s", 0.0) + wall, 1),
        "git_commit": commit,
    }
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    print(json.dumps(meta, indent=2))


if __name__ == "__main__":
    main()
