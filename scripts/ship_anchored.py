"""Ship an anchored PPO fine-tuning of a shipped model in its place (``--algo ppo_anchor``).

    python scripts/ship_anchored.py --model hetero-track --trained RUN.zip --steps 240000

The model's ``.json`` keeps its imitation record and gains ``anchored_fine_tuning``: the
config, the PPO steps of the run, the initial model and its hash, the commit.
"""

from __future__ import annotations

import argparse

from _shipping import MODELS, git_commit, ship_model

from sb3_satgraph.evaluation.runner import file_hash
from sb3_satgraph.pretrained import read_metadata, write_metadata


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--model", required=True, help="a shipped model, e.g. hetero-track")
    parser.add_argument("--trained", required=True, help="the fine-tuned model file")
    parser.add_argument("--steps", type=int, required=True, help="PPO steps of the run")
    parser.add_argument("--wall-clock", type=float, default=None, help="seconds of the run")
    args = parser.parse_args()
    meta = read_metadata(MODELS / f"{args.model}.json")
    if "anchored_fine_tuning" in meta:
        raise SystemExit(f"{args.model} is already an anchored fine-tuning; ship from its start")
    initial = file_hash(MODELS / f"{args.model}.zip")
    ship_model(args.trained, args.model)
    meta["anchored_fine_tuning"] = {
        "config": "zoo_configs/ppo_anchor.yml",
        "algo": "ppo_anchor",
        "ppo_steps": args.steps,
        "initial_model_sha256": initial,
        "wall_clock_s": args.wall_clock,
        "git_commit": git_commit(),
    }
    meta["timesteps"] = meta.get("timesteps", 0) + args.steps
    write_metadata(MODELS / f"{args.model}.zip", meta)
    print(f"shipped {args.trained} as {args.model}")


if __name__ == "__main__":
    main()
