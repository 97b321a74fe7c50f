"""J-bar on fixed validation episodes against wall-clock: PPO from scratch vs imitation + PPO.

    python scripts/learning_curve.py --task sat \\
        --run "imitation + PPO=logs/pretrained/hetero-sat" \\
        --run "PPO from scratch=logs/curve/ppo-sat" --episodes 20

Each ``--run LABEL=FOLDER`` is a training folder of ``scripts/train_pretrained.py`` (or
any folder): every ``student-<k>.zip`` (imitation rounds) and ``rl_model_<n>_steps.zip``
(PPO checkpoints) under it is evaluated on the same validation episodes, placed at its
wall-clock since the run's first file was written. Validation episodes use base seed
``--seed`` (default 424242), which neither training nor the ``heldout-*`` results
(base seed 1000) use. The planners' J-bar on the same episodes are horizontal lines.
``--point LABEL=MODEL.zip@SECONDS`` adds a finished model at a known wall-clock. Writes
``docs/figures/learning_curve_<task><suffix>.png`` and ``.csv`` (``--suffix``, default none).

``--x steps`` places each PPO checkpoint at its step count instead (a ``--point`` at the
number after ``@``; imitation rounds at 0), for runs that were resumed or shared the
machine unevenly, where wall-clock would mislead:

    python scripts/learning_curve.py --task track --x steps --suffix _anchor \
        --run "anchored=RUN" --run "ppo_finetune=RUN" \
        --point "start=sb3_satgraph/models/hetero-track.zip@0" --episodes 20
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from sb3_satgraph.evaluation import evaluate  # noqa: E402
from sb3_satgraph.training.selection import VALIDATION_METRIC, VALIDATION_SEED  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
METRIC = VALIDATION_METRIC  # the score checkpoint selection uses


def checkpoints(folder: Path) -> list[tuple[Path, float]]:
    """Model files of a run and their wall-clock (s) since the run started."""
    files = sorted(folder.rglob("*.zip"))
    found = [p for p in files if re.fullmatch(r"student-\d+\.zip|rl_model_\d+_steps\.zip", p.name)]
    if not found:
        raise ValueError(f"--run {folder}: no student-<k>.zip or rl_model_<n>_steps.zip")
    start = min(p.stat().st_mtime for p in folder.rglob("*") if p.is_file())
    first_files = [p for p in folder.rglob("config.json")]
    if first_files:
        start = min(start, min(p.stat().st_mtime for p in first_files))
    return sorted(((p, p.stat().st_mtime - start) for p in found), key=lambda item: item[1])


def ppo_steps(path: Path) -> int:
    """The PPO steps of a checkpoint ``rl_model_<n>_steps.zip``; 0 for an imitation round."""
    match = re.fullmatch(r"rl_model_(\d+)_steps\.zip", path.name)
    return int(match.group(1)) if match else 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", choices=sorted(METRIC), default="sat")
    parser.add_argument("--run", action="append", required=True, metavar="LABEL=FOLDER")
    parser.add_argument(
        "--point",
        action="append",
        default=[],
        metavar="LABEL=MODEL.zip@SECONDS",
        help="a finished model with a known training wall-clock (e.g. from its .json)",
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=VALIDATION_SEED)
    parser.add_argument("--planners", default="greedy,nbv3")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(ROOT / "results" / "learning-curve"))
    parser.add_argument("--x", choices=("wall-clock", "steps"), default="wall-clock")
    parser.add_argument("--suffix", default="", help="added to the figure's file names")
    args = parser.parse_args()

    metric = METRIC[args.task]
    scenario = f"heldout-{args.task}"
    runs = []
    for item in args.run:
        label, sep, folder = item.partition("=")
        if not sep:
            parser.error(f"--run expects LABEL=FOLDER, got {item!r}")
        found = checkpoints(Path(folder))
        if args.x == "steps":
            found = sorted(((p, float(ppo_steps(p))) for p, _ in found), key=lambda i: i[1])
        runs.append((label, found))
    for item in args.point:
        label, sep, rest = item.partition("=")
        path, at, seconds = rest.rpartition("@")
        if not sep or not at or not Path(path).is_file():
            parser.error(f"--point expects LABEL=MODEL.zip@SECONDS, got {item!r}")
        runs.append((label, [(Path(path), float(seconds))]))
    agents = args.planners.split(",") + [str(p) for _, found in runs for p, _ in found]
    result = evaluate(
        scenario,
        agents=agents,
        episodes=args.episodes,
        seed=args.seed,
        out=Path(args.out) / args.task,
        workers=args.workers,
        make_plots=False,
        progress=True,
    )
    means = result.episodes.groupby("agent")[metric].mean()
    x_column = "wall_clock_s" if args.x == "wall-clock" else "ppo_steps"
    rows = [
        {"run": label, "model": str(p), x_column: t, metric: means[str(p)]}
        for label, found in runs
        for p, t in found
    ]
    table = pd.DataFrame(rows)
    figures = ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    name = f"learning_curve_{args.task}{args.suffix}"
    table.to_csv(figures / f"{name}.csv", index=False)

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, group in table.groupby("run", sort=False):
        scale = 60 if args.x == "wall-clock" else 1000
        ax.plot(group[x_column] / scale, group[metric], marker="o", ms=3, label=label)
    for planner, style in zip(args.planners.split(","), ("--", ":", "-."), strict=False):
        ax.axhline(means[planner], color="grey", ls=style, label=planner)
    ax.set_xlabel(
        "training wall-clock on this machine (minutes; 2 cores, shared with other jobs)"
        if args.x == "wall-clock"
        else "PPO steps (thousands)"
    )
    ax.set_ylabel("J-bar (higher is better)" if metric == "jbar" else "entropy decrease")
    ax.set_title(f"{scenario}: {args.episodes} validation episodes (base seed {args.seed})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(figures / f"{name}.png", dpi=120)
    print(table.to_string(index=False))
    print({p: round(float(means[p]), 4) for p in args.planners.split(",")})


if __name__ == "__main__":
    main()
