"""A rerun into an existing --out never mixes episodes of other settings (issue 12, item 1)."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd

from sb3_satgraph.evaluation import evaluate
from sb3_satgraph.evaluation.runner import EpisodeTask, episode_key, stored_key

TINY = {"grid_size": 7, "max_steps": 20}


def _run(out, **kwargs):
    options = dict(scenario="demo", agents=["random", "greedy"], episodes=2, out=out)
    options.update(workers=1, progress=False, make_plots=False, overrides=dict(TINY))
    options["overrides"].update(kwargs.pop("overrides", {}))
    return evaluate(**{**options, **kwargs})


def test_rerun_with_another_seed_runs_the_new_episodes(tmp_path):
    first = _run(tmp_path / "a", seed=1)
    again = _run(tmp_path / "a", seed=2)
    fresh = _run(tmp_path / "b", seed=2)
    pd.testing.assert_frame_equal(again.episodes, fresh.episodes)
    assert not np.array_equal(first.episodes["seed"], again.episodes["seed"])


def test_rerun_with_other_env_options_runs_the_new_episodes(tmp_path):
    _run(tmp_path / "a", seed=1)
    longer = _run(tmp_path / "a", seed=1, overrides={"max_steps": 30})
    assert (longer.episodes["steps"] == 30).all()


def test_same_settings_reuse_the_saved_episodes(tmp_path, monkeypatch):
    first = _run(tmp_path / "a", seed=1)
    import sb3_satgraph.evaluation.runner as runner

    def fail(*args, **kwargs):
        raise AssertionError("a finished episode was run again")

    monkeypatch.setattr(runner, "run_unit", fail)
    again = _run(tmp_path / "a", seed=1)
    pd.testing.assert_frame_equal(first.episodes, again.episodes)


def test_damaged_episode_file_is_named_and_run_again(tmp_path, capsys):
    first = _run(tmp_path / "a", seed=1)
    victim = next((tmp_path / "a" / "episodes").rglob("*.npz"))
    victim.write_bytes(victim.read_bytes()[:40])  # a kill mid-copy
    assert stored_key(victim) is None
    assert victim.name in capsys.readouterr().out
    again = _run(tmp_path / "a", seed=1)
    pd.testing.assert_frame_equal(first.episodes, again.episodes)


def test_a_retrained_model_at_the_same_path_changes_the_key(tmp_path):
    from sb3_satgraph.pretrained import model_path

    path = tmp_path / "model.zip"
    shutil.copy(model_path("gcn-sat"), path)
    task = EpisodeTask(str(path), 0, "all", (("grid_size", 7),), 0, 123)
    before = episode_key(task)
    shutil.copy(model_path("static_attention-sat"), path)
    assert episode_key(task) != before
    assert episode_key(task) == episode_key(task)


def test_a_run_that_stops_early_leaves_the_earlier_run_record(tmp_path, monkeypatch):
    import pytest

    import sb3_satgraph.evaluation.harness as harness

    _run(tmp_path / "a", seed=1)
    before = (tmp_path / "a" / "run.json").read_text()

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(harness, "run_tasks", killed)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path / "a", seed=2)
    # The record still names the settings (and model files) of the episodes on disk.
    assert (tmp_path / "a" / "run.json").read_text() == before
