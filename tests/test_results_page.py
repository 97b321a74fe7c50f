"""The shipped results page: complete, at each scenario's episode count (50; 100 for the
held-out set-ups, 20 for team-21), and rebuilt from disk."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from sb3_satgraph.evaluation import results_page as make_results
from sb3_satgraph.evaluation.agents import is_learned
from sb3_satgraph.evaluation.scenarios import get_scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("scenario", make_results.ORDER)
def test_saved_results_have_all_episodes_and_every_seed(scenario):
    out, figures = make_results.saved_run(scenario)
    run = json.loads((out / "run.json").read_text())
    episodes = get_scenario(scenario).episodes
    # The scenario's own count (a run with SATGRAPH_EPISODES or --episodes differs from it).
    assert run["episodes"] == episodes >= 20
    summary = pd.read_csv(out / "summary.csv")
    learned = summary[summary.agent.map(is_learned)]
    assert len(learned) and (learned.seeds >= 2).all()
    assert (learned.episodes == episodes * learned.seeds).all()
    assert figures
    # The committed page shows exactly these tables.
    page = (ROOT / "docs" / "results.md").read_text()
    assert make_results.section(scenario, from_saved=True) in page


def test_saved_run_refuses_a_partial_run(tmp_path, monkeypatch):
    out = tmp_path / "results" / "sat-21"
    out.mkdir(parents=True)
    (out / "summary.csv").write_text("point,agent\n")
    (out / "run.json").write_text(json.dumps({"agents": ["random", "nbv1"]}))
    monkeypatch.setattr(make_results, "ROOT", tmp_path)
    with pytest.raises(ValueError, match="not all of the scenario's"):
        make_results.saved_run("sat-21")
    with pytest.raises(ValueError, match="no saved results"):
        make_results.saved_run("sat-15")


def test_a_kept_section_is_spaced_as_a_computed_one(tmp_path, monkeypatch):
    # --only X rebuilds X and keeps the others from the page: the page must read as
    # --from-saved writes it, whichever sections were computed.
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "results_intro.md").write_text("# Results\n")
    monkeypatch.setattr(make_results, "ROOT", tmp_path)
    names = make_results.ORDER[:3]
    computed = {name: f"## {name}\n\ntable of {name}\n" for name in names}
    page = tmp_path / "docs" / "results.md"
    make_results.write_page(page, computed, "<!-- scenario:")
    first = page.read_text()
    kept = {}
    for chunk in first.split("<!-- scenario:")[1:]:
        name, _, body = chunk.partition("-->")
        kept[name.strip()] = body.strip("\n")
    kept[names[1]] = computed[names[1]]
    make_results.write_page(page, kept, "<!-- scenario:")
    assert page.read_text() == first
    assert f"table of {names[0]}\n\n\n<!-- scenario: {names[1]} -->" in first
