"""Ship the best checkpoint of a training run, chosen on validation episodes.

    python scripts/select_checkpoint.py --name hetero-track --episodes 60
    python scripts/select_checkpoint.py --name hetero-track-seed2 --dry-run

Scores the cloned model and every PPO checkpoint under ``logs/pretrained/<name>/`` on
validation episodes (:mod:`sb3_satgraph.training.selection`: the ``heldout-<task>`` set-up
with base seed 424242, never used by training or by the results page), copies the best to
``sb3_satgraph/models/<name>.zip`` and records the choice and every candidate's score in
its ``.json`` (``selection``). ``scripts/train_pretrained.py`` calls this at the end of an
imitation-recipe run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from _shipping import MODELS, git_commit, ship_model
from stable_baselines3 import PPO

from sb3_satgraph.pretrained import read_metadata, write_metadata
from sb3_satgraph.training.selection import (
    VALIDATION_METRIC,
    VALIDATION_SEED,
    best_candidate,
    run_candidates,
    validation_scores,
)

ROOT = Path(__file__).resolve().parents[1]


def select_and_ship(name: str, episodes: int = 60, workers: int = 2, dry_run: bool = False) -> int:
    """Score the candidates of ``logs/pretrained/<name>/``, ship the best as
    ``models/<name>.zip`` (unless ``dry_run``) and return its PPO steps."""
    meta_path = MODELS / f"{name}.json"
    if not meta_path.is_file():
        shipped = sorted(p.stem for p in MODELS.glob("*.json"))
        raise ValueError(f"name {name!r}: no shipped model; shipped: {', '.join(shipped)}")
    meta = read_metadata(meta_path)
    task = meta["task"]
    run = ROOT / "logs" / "pretrained" / name
    candidates = run_candidates(run)
    scores = validation_scores(candidates, task, episodes, out=run / "validation", workers=workers)
    best = best_candidate(candidates, scores)
    metric = VALIDATION_METRIC[task]
    for c in candidates:
        mark = "  <- best" if c == best else ""
        print(f"{c.ppo_steps:>7} PPO steps  {metric} {scores[c.ppo_steps]:.4f}  {c.path}{mark}")
    if dry_run:
        return best.ppo_steps

    ship_model(best.path, name)
    meta["selection"] = {
        "rule": f"best validation {metric} over the cloned model and every PPO checkpoint",
        "validation_scenario": f"heldout-{task}",
        "validation_seed": VALIDATION_SEED,
        "validation_episodes": episodes,
        "selected": best.path.name,
        "selected_ppo_steps": best.ppo_steps,
        "ppo_steps_trained": max(scores),
        "scores_by_ppo_steps": {str(s): round(v, 4) for s, v in sorted(scores.items())},
        "git_commit": git_commit(),
    }
    meta["ppo_steps"] = best.ppo_steps
    # The cloned model's counter holds 0: cloning takes no PPO steps.
    meta["timesteps"] = int(PPO.load(best.path, device="cpu").num_timesteps)
    write_metadata(MODELS / f"{name}.zip", meta)
    print(f"shipped {best.path} as models/{name}.zip")
    return best.ppo_steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--name", required=True, help="shipped model, e.g. hetero-track-seed2")
    parser.add_argument("--episodes", type=int, default=60, help="validation episodes")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--dry-run", action="store_true", help="score, but ship nothing")
    args = parser.parse_args()
    try:
        select_and_ship(args.name, args.episodes, args.workers, args.dry_run)
    except ValueError as error:
        parser.error(str(error))


if __name__ == "__main__":
    main()
