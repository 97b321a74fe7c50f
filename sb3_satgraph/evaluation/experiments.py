"""Run or reload a thesis experiment with the settings of the notebooks and ``make results``.

Two modes, chosen by environment variables so that ``make test`` can execute every
notebook quickly:

* full (default): the scenario's own episode count (50), results by default in
  ``results/<scenario>/`` (reused when already there: the harness resumes), figures
  copied by default to ``docs/figures/<scenario>/``;
* quick (``SATGRAPH_QUICK=1``): 2 episodes of at most 60 steps, results and figures by
  default in a scratch folder (``SATGRAPH_QUICK_DIR``, default ``/tmp/satgraph-quick``).

``run_experiment``'s ``out`` and ``figures`` arguments replace those defaults.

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
    scenario: str,
    agents: list[str] | None = None,
    workers: int | None = None,
    out: str | os.PathLike[str] | None = None,
    figures: str | os.PathLike[str] | None = None,
) -> EvaluationResult:
    """Run (or reload) ``scenario`` and copy its figures; returns the harness result.

    Parameters
    ----------
    scenario : str
        Name of a scenario of :mod:`sb3_satgraph.evaluation.scenarios`.
    agents : list of str or None
        Agents to run (default: the scenario's).
    workers : int or None
        Local processes (default: all cores; quick mode: 1).
    out : path or None
        Results folder of the harness (reused when already there: it resumes). Default:
        ``results/<scenario>`` of the repository, or the scratch folder in quick mode.
    figures : path or None
        Folder the figures are copied to. Default: ``docs/figures/<scenario>`` of the
        repository, or the scratch folder in quick mode.

    Returns
    -------
    EvaluationResult
        The harness result, with ``figures`` the copied figures.
    """
    get_scenario(scenario)
    # The repository paths are only defaults: callers outside a checkout (an installed
    # package) pass their own folders.
    if quick_mode():
        base = Path(os.environ.get("SATGRAPH_QUICK_DIR", "/tmp/satgraph-quick"))
        default_out, default_figures = base / "results" / scenario, base / "figures" / scenario
        episodes, overrides, workers = 2, {"max_steps": 60}, 1
    else:
        default_out = ROOT / "results" / scenario
        default_figures = ROOT / "docs" / "figures" / scenario
        episodes = (
            int(os.environ["SATGRAPH_EPISODES"]) if "SATGRAPH_EPISODES" in os.environ else None
        )
        overrides = None
    out = default_out if out is None else Path(out)
    figures = default_figures if figures is None else Path(figures)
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
