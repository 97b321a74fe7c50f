"""Run or reload a thesis experiment with the settings of the notebooks and ``make results``.

Two modes, chosen by environment variables so that ``make test`` can execute every
notebook quickly:

* full (default): the scenario's own episode count (50), results in
  ``results/<scenario>/`` (reused when already there: the harness resumes), figures
  copied to ``docs/figures/<scenario>/``;
* quick (``SATGRAPH_QUICK=1``): 2 episodes of at most 60 steps, results and figures in
  a scratch folder (``SATGRAPH_QUICK_DIR``, default ``/tmp/satgraph-quick``).

``SATGRAPH_EPISODES`` overrides the episode count of a full run.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from sb3_satgraph.evaluation.harness import EvaluationResult, evaluate
from sb3_satgraph.evaluation.scenarios import get_scenario

ROOT = Path(__file__).resolve().parents[2]


def quick_mode() -> bool:
    return os.environ.get("SATGRAPH_QUICK", "") not in ("", "0")


def run_experiment(
    scenario: str, agents: list[str] | None = None, workers: int | None = None
) -> EvaluationResult:
    """Run (or reload) ``scenario`` and copy its figures; returns the harness result.

    ``workers`` local processes (default: all cores; quick mode: 1).
    """
    get_scenario(scenario)
    if quick_mode():
        base = Path(os.environ.get("SATGRAPH_QUICK_DIR", "/tmp/satgraph-quick"))
        out, figures = base / "results" / scenario, base / "figures" / scenario
        episodes, overrides, workers = 2, {"max_steps": 60}, 1
    else:
        out, figures = ROOT / "results" / scenario, ROOT / "docs" / "figures" / scenario
        episodes = (
            int(os.environ["SATGRAPH_EPISODES"]) if "SATGRAPH_EPISODES" in os.environ else None
        )
        overrides = None
    result = evaluate(
        scenario, agents=agents, episodes=episodes, out=out, overrides=overrides, workers=workers
    )
    figures.mkdir(parents=True, exist_ok=True)
    for path in result.plots:
        shutil.copy(path, figures / path.name)
    result.figures = sorted(figures / p.name for p in result.plots)
    return result


def show(result: EvaluationResult) -> None:
    """Display the summary table and the figures in a notebook."""
    from IPython.display import Image, Markdown, display

    display(Markdown((result.out / "summary.md").read_text()))
    for path in getattr(result, "figures", result.plots):
        display(Image(filename=str(path)))
