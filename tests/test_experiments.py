"""``run_experiment`` takes its folders as arguments; the repository's are defaults only."""

from __future__ import annotations

from pathlib import Path

import pytest

from sb3_satgraph.evaluation import experiments
from sb3_satgraph.evaluation.harness import EvaluationResult


@pytest.fixture
def fake_evaluate(monkeypatch, tmp_path):
    """Stand-in for the harness: records its arguments and writes one plot."""
    calls = []

    def evaluate(scenario, *, agents, episodes, out, overrides, workers):
        calls.append(dict(scenario=scenario, out=out, episodes=episodes, workers=workers))
        plot = tmp_path / "harness" / "plot.png"
        plot.parent.mkdir(exist_ok=True)
        plot.write_bytes(b"png")
        return EvaluationResult(Path(out), None, None, None, [plot], [])

    monkeypatch.setattr(experiments, "evaluate", evaluate)
    return calls


def test_explicit_folders_are_used(fake_evaluate, tmp_path, monkeypatch):
    monkeypatch.delenv("SATGRAPH_QUICK", raising=False)
    monkeypatch.setenv("SATGRAPH_EPISODES", "3")
    result = experiments.run_experiment(
        "search-15", workers=2, out=tmp_path / "res", figures=str(tmp_path / "fig")
    )
    assert fake_evaluate == [
        dict(scenario="search-15", out=tmp_path / "res", episodes=3, workers=2)
    ]
    assert result.figures == [tmp_path / "fig" / "plot.png"]
    assert (tmp_path / "fig" / "plot.png").read_bytes() == b"png"


def test_default_folders(fake_evaluate, tmp_path, monkeypatch):
    # Full mode defaults to the repository's folders (not created here: only inspected).
    monkeypatch.delenv("SATGRAPH_QUICK", raising=False)
    monkeypatch.setattr(experiments, "ROOT", tmp_path / "repo")
    experiments.run_experiment("search-15")
    assert fake_evaluate[-1]["out"] == tmp_path / "repo" / "results" / "search-15"
    assert (tmp_path / "repo" / "docs" / "figures" / "search-15" / "plot.png").is_file()
    # Quick mode: the scratch folder, 2 episodes, 1 worker, as before.
    monkeypatch.setenv("SATGRAPH_QUICK", "1")
    monkeypatch.setenv("SATGRAPH_QUICK_DIR", str(tmp_path / "quick"))
    result = experiments.run_experiment("search-15", workers=4)
    assert fake_evaluate[-1] == dict(
        scenario="search-15",
        out=tmp_path / "quick" / "results" / "search-15",
        episodes=2,
        workers=1,
    )
    assert result.figures == [tmp_path / "quick" / "figures" / "search-15" / "plot.png"]
