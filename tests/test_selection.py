"""Choosing the shipped checkpoint of a run on validation episodes."""

from __future__ import annotations

import shutil

import pytest

from sb3_satgraph.pretrained import model_path
from sb3_satgraph.training.selection import (
    Candidate,
    best_candidate,
    run_candidates,
    validation_scores,
)


def _touch(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"")
    return path


def test_candidates_are_the_cloned_model_and_every_checkpoint_by_steps(tmp_path):
    cloned = _touch(tmp_path / "imitate" / "cloned.zip")
    _touch(tmp_path / "ppo" / "Env_1" / "rl_model_32000_steps.zip")
    first = _touch(tmp_path / "ppo" / "Env_1" / "rl_model_16000_steps.zip")
    resumed = _touch(tmp_path / "ppo" / "Env_2" / "rl_model_16000_steps.zip")
    _touch(tmp_path / "ppo" / "Env_1" / "Env.zip")  # the final model duplicates a checkpoint
    _touch(tmp_path / "imitate" / "cloned.imitate" / "student-0.zip")
    found = run_candidates(tmp_path)
    assert [c.ppo_steps for c in found] == [0, 16000, 32000]
    assert found[0].path == cloned
    # A step count saved twice (a resumed run) comes from the later run folder.
    assert found[1].path == resumed != first


def test_a_run_without_candidates_is_refused(tmp_path):
    with pytest.raises(ValueError, match="run_dir"):
        run_candidates(tmp_path)


def test_the_best_score_wins_and_a_tie_goes_to_fewer_steps(tmp_path):
    candidates = [Candidate(tmp_path / f"{s}.zip", s) for s in (0, 16000, 32000, 48000)]
    assert (
        best_candidate(candidates, {0: 0.5, 16000: 0.7, 32000: 0.6, 48000: 0.7}).ppo_steps == 16000
    )
    assert best_candidate(candidates, {0: 0.9, 16000: 0.7, 32000: 0.6, 48000: 0.8}).ppo_steps == 0
    with pytest.raises(ValueError, match="48000"):
        best_candidate(candidates, {0: 0.5, 16000: 0.7, 32000: 0.6})


def test_every_candidate_meets_the_same_validation_episodes(tmp_path):
    # The same model under two step counts must score exactly the same: the episodes
    # (maps, targets, seeds) do not depend on the candidate.
    shipped = model_path("hetero-track")
    copy = tmp_path / "copy.zip"
    shutil.copy(shipped, copy)
    candidates = [Candidate(shipped, 0), Candidate(copy, 16000)]
    scores = validation_scores(candidates, "track", episodes=2, out=tmp_path / "v", workers=1)
    assert set(scores) == {0, 16000}
    assert scores[0] == scores[16000]
    assert 0.0 <= scores[0] <= 1.0


def test_bad_selection_arguments_raise(tmp_path):
    candidates = [Candidate(tmp_path / "a.zip", 0)]
    with pytest.raises(ValueError, match="task"):
        validation_scores(candidates, "fly", episodes=2)
    with pytest.raises(ValueError, match="episodes"):
        validation_scores(candidates, "track", episodes=0)
