"""Regenerate docs/results.md: run every thesis experiment and put it beside the thesis.

    make results                       # 50 episodes per point (about 2.3 core-hours)
    SATGRAPH_EPISODES=10 make results  # fewer episodes, same page
    python scripts/make_results.py --only heldout-sat,heldout-search,heldout-track
    python scripts/make_results.py --from-saved      # rebuild the page only

Results land in results/<scenario>/ (resumable: episodes already there are kept), the
figures in docs/figures/<scenario>/. Every number on the page comes from those files.
Paths are under :data:`ROOT`, the repository checkout this package is installed from
(``make install`` installs it editable); ``--root`` names another checkout.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

from sb3_satgraph.evaluation.agents import is_learned, learned_model_paths
from sb3_satgraph.evaluation.experiments import run_experiment
from sb3_satgraph.evaluation.harness import reference_agent
from sb3_satgraph.evaluation.report import (
    markdown,
    paired_table,
    point_change_markdown,
    point_change_table,
)
from sb3_satgraph.evaluation.runner import file_hash
from sb3_satgraph.evaluation.scenarios import get_scenario

#: The checkout holding results/, docs/ (this file is sb3_satgraph/evaluation/...).
ROOT = Path(__file__).resolve().parents[2]

#: The thesis's finding for each experiment, as its text states it (chapter 5).
THESIS = {
    "heldout-sat": "Not a thesis experiment: the training set-up on held-out seeds.",
    "heldout-search": "Not a thesis experiment: the training set-up on held-out seeds.",
    "heldout-track": "Not a thesis experiment: the training set-up on held-out seeds.",
    "rollout-sat": "Not a thesis experiment: the non-myopic planner over greedy's goals, "
    "the search and track students' teacher, on the heldout-sat episodes; paired against "
    "the planner.",
    "rollout-search": "Not a thesis experiment: the non-myopic planner that teaches the "
    "search policy, on the heldout-search episodes; paired against the planner.",
    "rollout-track": "Not a thesis experiment: the non-myopic planner that teaches "
    "tracking, on the heldout-track episodes; paired against the planner.",
    "rollout-sat-21": "Not a thesis experiment: the search and track teacher on larger maps "
    "than it was tuned on, the episodes of sat-21's cluttered point (21x21, 20 targets, 2000 "
    "steps); paired against the planner.",
    "search-15": "Fig. 5.3: the learned policy decreases entropy fastest most of the time, on "
    "empty and cluttered maps; NBV m_p=3 catches up around step 500 (empty).",
    "search-11": "Fig. 5.4: GCN and ours best on empty maps; ours fastest on cluttered maps; "
    "NBV m_p=3 beats m_p=1 once the rate exceeds 80 %.",
    "search-21": "Fig. 5.5: ours better than NBV only for the first 350 steps on empty maps; "
    "on cluttered maps better until ~1300 steps (rate > 95 %).",
    "track-2": "Fig. 5.6: J-bar falls as the targets' mean distance grows; NBV m_p=3 slightly "
    "better below 5 cells, ours degrades more slowly beyond.",
    "track-n": "Figs. 5.7, 5.8: J-bar drops with the number of targets, ever more slowly; ours "
    "best with several targets and keeps the most of 20 targets tracked.",
    "sat-11": "Figs. 5.9-5.13: NBV m_p=3 has the best J-bar up to 15 targets; ours discovers "
    "targets fastest but tracks 5 targets worse at the end.",
    "sat-15": "Figs. 5.14-5.16: beyond 5 targets all methods but GCN have close J-bar; ours "
    "searches best and tracks less well.",
    "sat-21": "Figs. 5.17, 5.18, Table 5.1 (J-bar, empty / cluttered): NBV m_p=1 0.435 / 0.445, "
    "NBV m_p=3 0.453 / 0.449, GCN 0.447 / 0.431, static attention 0.440 / 0.430, "
    "ours 0.416 / 0.443; ours discovers fastest.",
    "motion-15": "Not a thesis experiment: its section 6.2 names the random walk as a limit "
    '("does not reflect the ground truth in realistic conditions"). Here the true targets '
    "move persistently or flee the robot while every agent's beliefs still assume the "
    "random walk (MODEL.md 13): who degrades least under the mismatch.",
    "heldout-sat-prm": "Not a thesis experiment: its section 6.2 proposes other probabilistic "
    "roadmap methods than the lattice. The PRM model against the planners on held-out PRM "
    "graphs, and the lattice model acting on them zero-shot (MODEL.md 12).",
    "prm-21": "Not a thesis experiment: sat-21 (Figs. 5.17, 5.18) on PRM graphs of the maps, "
    "with models trained on 15x15 maps (MODEL.md 12).",
    "ros-building": "Not a thesis experiment: its section 6.2 names lattices as a limit. A "
    "robot's own map (a ROS map_server map of a building floor, shipped with the package) "
    "laid out as a lattice whose edges the walls cut (MODEL.md 12); the policy never saw it.",
    "team-21": "Not a thesis experiment: its section 6.2 proposes deploying several robots "
    "(here a team of 1, 2 or 4 sharing one field of view, MODEL.md 11).",
    "tradeoff": "Figs. 5.19, 5.20, Table 5.2 (J-bar, empty / cluttered): NBV m_p=3 0.504 / 0.517, "
    "NBV search prioritised 0.425 / 0.445, ours (w=1,1) 0.495 / 0.503, ours "
    "(w_search=0.5, w_track=3) 0.546 / 0.585.",
}
ORDER = list(THESIS)


def saved_run(scenario: str) -> tuple[Path, list[Path]]:
    """The results folder and figures of the last full run of ``scenario`` on disk."""
    out = ROOT / "results" / scenario
    if not (out / "summary.csv").is_file():
        raise ValueError(f"{scenario}: no saved results in {out}; run it without --from-saved")
    run = json.loads((out / "run.json").read_text())
    expected = set(get_scenario(scenario).agents) - set(run.get("skipped_agents", []))
    if not expected <= set(run["agents"]):
        raise ValueError(
            f"{scenario}: the saved run has agents {run['agents']}, not all of the "
            f"scenario's {sorted(expected)}; run it without --from-saved"
        )
    return out, sorted((ROOT / "docs" / "figures" / scenario).glob("*.png"))


def stale_models(run: dict) -> list[str]:
    """Learned agents of a saved run whose model files differ from the shipped ones."""
    stale = []
    for spec in run["agents"]:
        if not is_learned(spec):
            continue
        shipped = [file_hash(path) for path in learned_model_paths(spec)]
        saved = [entry["sha256"] for entry in run.get("models", {}).get(spec, [])]
        if saved != shipped:
            stale.append(spec)
    return stale


def section(scenario: str, workers: int | None = None, from_saved: bool = False) -> str:
    if from_saved:
        out, figures = saved_run(scenario)
    else:
        result = run_experiment(
            scenario,
            workers=workers,
            out=ROOT / "results" / scenario,
            figures=ROOT / "docs" / "figures" / scenario,
        )
        out, figures = result.out, result.figures
    run = json.loads((out / "run.json").read_text())
    lines = [
        f"## {scenario}",
        "",
        f"*{run['description']}.* {run['episodes']} episodes per "
        f"agent and point (a learned agent: per training seed), base seed {run['seed']}.",
        "",
        f"**Thesis:** {THESIS[scenario]}",
        "",
    ]
    if run.get("skipped_agents"):
        lines += [f"Not shipped, so not run: {', '.join(run['skipped_agents'])}.", ""]
    stale = stale_models(run)
    if stale:
        lines += [
            f"**Stale:** the learned agents {', '.join(stale)} of this section were played by "
            "earlier versions of their model files than the ones shipped now (this experiment "
            "was not rerun after they were retrained).",
            "",
        ]
    # Recomputed from the episodes (seeded, so the page is reproducible), so that runs
    # saved before the harness wrote paired.csv get the paired tables too.
    reference = reference_agent(run["agents"], run.get("compare_to"))
    paired = paired_table(pd.read_csv(out / "episodes.csv"), reference) if reference else None
    episodes = pd.read_csv(out / "episodes.csv")
    lines.append(markdown(pd.read_csv(out / "summary.csv"), paired))
    for key in get_scenario(scenario).paired_sweep:
        baseline = f"{key}={get_scenario(scenario).sweep[key][0]}"
        changes = point_change_table(episodes, baseline, reference)
        lines.append(point_change_markdown(changes, baseline, reference))
    for path in figures:
        lines.append(f"![{path.stem}](figures/{scenario}/{path.name})")
    lines.append("")
    return "\n".join(lines)


def write_page(page: Path, sections: dict[str, str], marker: str) -> None:
    head = (ROOT / "docs" / "results_intro.md").read_text()
    # A section just computed ends in a newline, one kept from the page does not: the
    # same spacing for both, so that --only and --from-saved write the same page.
    body = [
        f"{marker} {name} -->\n{sections[name].strip(chr(10))}\n\n"
        for name in ORDER
        if name in sections
    ]
    missing = [name for name in ORDER if name not in sections]
    if missing:
        head += (
            f"\n**Not run in this revision:** {', '.join(missing)} "
            f"(`python scripts/make_results.py --only {','.join(missing)}`).\n"
        )
    page.write_text(head + "\n" + "\n".join(body))


def main(argv: list[str] | None = None) -> None:
    """The command line of ``scripts/make_results.py`` (``make results``)."""
    global ROOT
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--root", type=Path, help="repository checkout to write under (default: this one)"
    )
    parser.add_argument("--only", help="comma-separated scenarios (default: all)")
    parser.add_argument("--workers", type=int, help="local processes (default: all cores)")
    parser.add_argument(
        "--from-saved",
        action="store_true",
        help="only rebuild the page from results/ and docs/figures/ (no episode is run)",
    )
    args = parser.parse_args(argv)
    if args.root is not None:
        ROOT = args.root.resolve()
    scenarios = args.only.split(",") if args.only else ORDER
    page = ROOT / "docs" / "results.md"
    sections = {}
    marker = "<!-- scenario:"
    if page.exists():  # keep the sections of scenarios not re-run now
        for chunk in page.read_text().split(marker)[1:]:
            name, _, body = chunk.partition("-->")
            sections[name.strip()] = body.strip("\n")
    for scenario in scenarios:
        sections[scenario] = section(scenario, args.workers, args.from_saved)
        # After every experiment, so that a long run stopped midway keeps what it did.
        write_page(page, sections, marker)
    print(f"wrote {page}")


if __name__ == "__main__":
    main()
