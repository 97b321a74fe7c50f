"""The evaluation harness: a scenario, a list of agents -> results, tables and plots."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_satgraph.evaluation import report
from sb3_satgraph.evaluation.agents import check_agent, is_learned
from sb3_satgraph.evaluation.runner import (
    EpisodeTask,
    _freeze,
    episode_seed,
    load_result,
    run_tasks,
)
from sb3_satgraph.evaluation.scenarios import Scenario, get_scenario
from sb3_satgraph.world.config import WorldConfig


@dataclass
class EvaluationResult:
    """What :func:`evaluate` wrote and returns."""

    out: Path
    steps: pd.DataFrame
    episodes: pd.DataFrame
    summary: pd.DataFrame
    plots: list[Path]
    skipped_agents: list[str]
    #: :func:`~sb3_satgraph.evaluation.report.paired_table` (None: no reference agent).
    paired: pd.DataFrame | None = None


def resolve_agents(agents: list[str] | None, scenario: Scenario) -> tuple[list[str], list[str]]:
    """Check agent names; default learned agents that do not ship are skipped."""
    if agents is None:
        chosen, skipped = [], []
        for spec in scenario.agents:
            try:
                check_agent(spec)
                chosen.append(spec)
            except ValueError:
                if not is_learned(spec):
                    raise
                skipped.append(spec)
        return chosen, skipped
    for spec in agents:
        check_agent(spec)  # raises with the list of known agents
    return list(agents), []


def reference_agent(agents: list[str], compare_to: str | None = None) -> str | None:
    """The agent of the paired comparison: ``compare_to``, by default the first learned
    agent (None when there is none)."""
    if compare_to is None:
        return next((spec for spec in agents if is_learned(spec)), None)
    if compare_to not in agents:
        raise ValueError(f"compare_to {compare_to!r} is not among the agents: {', '.join(agents)}")
    return compare_to


def evaluate(
    scenario: str | Scenario,
    agents: list[str] | None = None,
    episodes: int | None = None,
    seed: int = 1000,
    out: str | Path = "eval_output",
    overrides: dict[str, Any] | None = None,
    workers: int | None = None,
    batch_size: int = 50,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
    make_plots: bool = True,
    compare_to: str | None = None,
) -> EvaluationResult:
    """Run every agent on the same episodes of a scenario and report.

    Parameters
    ----------
    scenario : str or Scenario
        A name of :data:`~sb3_satgraph.evaluation.scenarios.SCENARIOS` or a scenario.
    agents : list of str, optional
        Agent names (default: the scenario's): ``random``, ``lawnmower``, ``greedy``,
        ``nbv1``, ``nbv3``, ``nbv3-search``, ``GNN:TASK`` (a shipped model, e.g.
        ``hetero:sat``) or the path of a ``.zip``.
    episodes : int, optional
        Episodes per point and agent (default: the scenario's, 50).
    seed : int
        Base seed; episode ``i`` of a point gets the same seed for every agent.
    out : path
        Output folder; episodes already there are reused (resume).
    overrides : dict, optional
        Env options replacing the scenario's (``--set key=value``), e.g. ``max_steps``.
    workers : int, optional
        Local worker processes (default: all cores).
    batch_size : int
        Episodes of a learned agent played in lockstep with one batched policy call per
        step (1: one by one); the results do not depend on it.
    backend : str
        ``"local"`` or ``"ray"`` (``address`` joins an existing cluster).
    compare_to : str, optional
        Reference of the paired per-episode comparison (``paired.csv``, ``paired_*``
        columns of ``summary.csv``, a table per point in ``summary.md``); default: the
        first learned agent, none when there is no learned agent.
    """
    scenario = get_scenario(scenario) if isinstance(scenario, str) else scenario
    agents, skipped = resolve_agents(agents, scenario)
    reference = reference_agent(agents, compare_to)
    episodes = scenario.episodes if episodes is None else int(episodes)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    points = scenario.points(overrides)
    for _, options in points:
        WorldConfig(**{k: v for k, v in options.items() if k not in ("max_nodes", "max_edges")})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    members = {spec: check_agent(spec) for spec in agents}
    tasks = [
        EpisodeTask(spec, member, label, _freeze(options), i, episode_seed(seed, label, i))
        for label, options in points
        for spec in agents
        for member in range(members[spec])
        for i in range(episodes)
    ]
    (out / "run.json").write_text(
        json.dumps(
            {
                "scenario": scenario.name,
                "description": scenario.description,
                "agents": agents,
                "episodes": episodes,
                "seed": seed,
                "overrides": overrides or {},
                "points": [label for label, _ in points],
                "skipped_agents": skipped,
                "compare_to": reference,
            },
            indent=2,
            default=str,
        )
    )
    run_tasks(
        tasks,
        out,
        backend=backend,
        workers=workers,
        address=address,
        progress=progress,
        batch_size=batch_size,
    )

    results = [
        (
            {"agent": t.agent, "member": t.member, "point": t.point, "episode": t.episode},
            load_result(t.file(out)),
        )
        for t in tasks
    ]
    steps = report.step_table(results)
    table = report.episode_table(results)
    summary = report.summary_table(table)
    paired = None
    if reference is None:
        (out / "paired.csv").unlink(missing_ok=True)  # not an earlier run's in a reused folder
    else:
        paired = report.paired_table(table, reference)
        paired.to_csv(out / "paired.csv", index=False)
        summary = report.add_paired(summary, paired)
    steps.to_csv(out / "steps.csv.gz", index=False)
    table.to_csv(out / "episodes.csv", index=False)
    summary.to_csv(out / "summary.csv", index=False)
    header = (
        f"# {scenario.name}\n\n{scenario.description}. {episodes} episodes per agent and "
        f"point, base seed {seed}.\n\n"
    )
    (out / "summary.md").write_text(header + report.markdown(summary, paired))
    paths = []
    if make_plots:
        for kind in scenario.plots:
            paths += report.plots(kind, steps, table, out / "plots", scenario.name)
    return EvaluationResult(out, steps, table, summary, paths, skipped, paired)
