"""Choosing which checkpoint of a training run to keep, on validation episodes.

PPO fine-tuning of a cloned policy does not improve it monotonically (on 60 validation
episodes one seed of ``hetero-track`` rose from J-bar 0.671 when cloned to 0.684 after 32k
PPO steps and fell back to 0.666 at 80k), so the imitation recipe keeps the best of the
cloned model and the PPO checkpoints: early stopping, scored afterwards on the checkpoints
the run saved.

Validation episodes are the ``heldout-<task>`` set-up with base seed
:data:`VALIDATION_SEED`, which neither training (seeds 1, 2, ...) nor the results page
(``heldout-*`` use base seed 1000, the other scenarios their own settings) use, so the
held-out verdicts stay out of sample.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

#: Base seed of the validation episodes (also ``scripts/learning_curve.py``'s default).
VALIDATION_SEED = 424242
#: The score of each task, higher is better: J-bar, or for pure search (no targets) the
#: entropy decrease at the end.
VALIDATION_METRIC = {"sat": "jbar", "track": "jbar", "search": "entropy_decrease"}

_CHECKPOINT = re.compile(r"rl_model_(\d+)_steps")


@dataclass(frozen=True)
class Candidate:
    """A model file of a training run.

    Attributes
    ----------
    path : Path
        The ``.zip``.
    ppo_steps : int
        PPO steps behind it; 0 for the cloned model of ``satgraph-imitate``.
    """

    path: Path
    ppo_steps: int


def run_candidates(run_dir: str | Path) -> list[Candidate]:
    """The cloned model (``imitate/cloned.zip``) and every PPO checkpoint
    (``ppo/*/rl_model_<n>_steps.zip``) of a ``scripts/train_pretrained.py`` run folder,
    by PPO steps. A step count saved in two run folders (a resumed run) counts once, from
    the folder that sorts last."""
    run_dir = Path(run_dir)
    found: dict[int, Path] = {}
    cloned = run_dir / "imitate" / "cloned.zip"
    if cloned.is_file():
        found[0] = cloned
    for path in sorted(run_dir.glob("ppo/*/rl_model_*_steps.zip")):
        match = _CHECKPOINT.fullmatch(path.stem)
        if match:
            found[int(match.group(1))] = path
    if not found:
        raise ValueError(
            f"run_dir {str(run_dir)!r}: no imitate/cloned.zip or ppo/*/rl_model_<n>_steps.zip"
        )
    return [Candidate(path, steps) for steps, path in sorted(found.items())]


def best_candidate(candidates: list[Candidate], scores: dict[int, float]) -> Candidate:
    """The candidate with the highest score (``scores`` by PPO steps); a tie goes to the
    one with fewer PPO steps."""
    missing = [c.ppo_steps for c in candidates if c.ppo_steps not in scores]
    if not candidates or missing:
        raise ValueError(f"scores: no score for the candidates at PPO steps {missing}")
    return max(candidates, key=lambda c: (scores[c.ppo_steps], -c.ppo_steps))


def validation_scores(
    candidates: list[Candidate],
    task: str,
    episodes: int = 60,
    out: str | Path = "validation",
    workers: int | None = 2,
    seed: int = VALIDATION_SEED,
) -> dict[int, float]:
    """Mean validation score of every candidate (by PPO steps), all on the same episodes.

    Parameters
    ----------
    candidates : list of Candidate
        From :func:`run_candidates`.
    task : str
        ``sat``, ``track`` or ``search``: the ``heldout-<task>`` set-up and the metric of
        :data:`VALIDATION_METRIC`.
    episodes : int
        Validation episodes per candidate.
    out : str or Path
        The harness's output folder (an interrupted scoring resumes from it).
    workers : int, optional
        Local evaluation processes.
    seed : int
        Base seed of the episodes.
    """
    if task not in VALIDATION_METRIC:
        raise ValueError(f"task must be one of {sorted(VALIDATION_METRIC)}, got {task!r}")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    from sb3_satgraph.evaluation import evaluate

    result = evaluate(
        f"heldout-{task}",
        agents=[str(c.path) for c in candidates],
        episodes=episodes,
        seed=seed,
        out=out,
        workers=workers,
        make_plots=False,
        progress=True,
    )
    means = result.episodes.groupby("agent")[VALIDATION_METRIC[task]].mean()
    return {c.ppo_steps: float(means[str(c.path)]) for c in candidates}
