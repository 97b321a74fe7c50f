"""The paired verdict: per-episode differences against a reference, bootstrap interval."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from sb3_satgraph.cli.evaluate import main as eval_main
from sb3_satgraph.evaluation import evaluate
from sb3_satgraph.evaluation.report import (
    PAIRED_COLUMNS,
    bootstrap_interval,
    markdown,
    paired_table,
    summary_table,
)

N = 60


def _episodes(values: dict[str, np.ndarray | list[np.ndarray]], point: str = "p") -> pd.DataFrame:
    """An episode table: agent -> J-bar per episode (a list: one array per member)."""
    rows = []
    for agent, members in values.items():
        for member, jbar in enumerate(members if isinstance(members, list) else [members]):
            for i, value in enumerate(jbar):
                rows.append(
                    {
                        "agent": agent,
                        "member": member,
                        "point": point,
                        "episode": i,
                        "seed": 1000 + 7 * i,
                        "jbar": value,
                        "entropy_decrease": 0.5,
                    }
                )
    return pd.DataFrame(rows)


def _levels(n: int = N, seed: int = 1) -> np.ndarray:
    # Episodes differ far more from one another than the agents do: only a comparison
    # that pairs the episodes sees the agents' small difference.
    return np.random.default_rng(seed).uniform(0.2, 0.8, n)


def test_constant_difference_gives_that_mean_and_a_collapsed_interval():
    x = _levels()
    row = paired_table(_episodes({"ref": x + 0.1, "other": x}), "ref").iloc[0]
    assert list(row.index) == PAIRED_COLUMNS
    assert (row["reference"], row["agent"], row["metric"], row["n"]) == ("ref", "other", "jbar", N)
    assert row["diff"] == pytest.approx(0.1, abs=1e-12)
    assert row["low"] == pytest.approx(0.1, abs=1e-12)
    assert row["high"] == pytest.approx(0.1, abs=1e-12)
    assert row["verdict"] == "better"


def test_normal_differences_give_the_normal_interval():
    n, mean, sd = 400, 0.03, 0.2
    x = _levels(n)
    d = np.random.default_rng(2).normal(mean, sd, n)
    row = paired_table(_episodes({"ref": x + d, "other": x}), "ref").iloc[0]
    assert row["diff"] == pytest.approx(d.mean(), abs=1e-12)
    half = 1.96 * d.std() / np.sqrt(n)
    assert row["low"] == pytest.approx(d.mean() - half, abs=0.1 * half)
    assert row["high"] == pytest.approx(d.mean() + half, abs=0.1 * half)
    assert row["low"] < mean < row["high"]
    # Reproducible: a fixed seed gives the same interval, another seed a slightly other one.
    again = paired_table(_episodes({"ref": x + d, "other": x}), "ref").iloc[0]
    assert (again["low"], again["high"]) == (row["low"], row["high"])
    other_seed = paired_table(_episodes({"ref": x + d, "other": x}), "ref", seed=5).iloc[0]
    assert other_seed["low"] != row["low"]
    assert other_seed["low"] == pytest.approx(row["low"], abs=0.1 * half)


def test_pairing_is_by_episode_not_by_row_order():
    x = _levels()
    episodes = pd.concat(
        [
            _episodes({"ref": x + 0.05, "a": x, "b": x + 0.2}, point="p1"),
            _episodes({"ref": 1 - x, "a": 1 - x - 0.02, "b": 1 - x}, point="p2"),
        ],
        ignore_index=True,
    )
    shuffled = episodes.sample(frac=1.0, random_state=3)
    one, two = (
        paired_table(e, "ref").sort_values(["point", "agent"]).reset_index(drop=True)
        for e in (episodes, shuffled)
    )
    pd.testing.assert_frame_equal(one, two)
    # Rows paired by position would mix episodes and give a wide interval here.
    for _, row in one.iterrows():
        assert row["high"] - row["low"] < 1e-12
    assert one["diff"].round(12).tolist() == [0.05, -0.15, 0.02, 0.0]
    assert one["verdict"].tolist() == ["better", "worse", "better", "no clear difference"]


def test_members_are_averaged_per_episode():
    x = _levels()
    # The learned agent's two training seeds: +0.3 and -0.1 from the other, 0.1 on average.
    episodes = _episodes({"learned:sat": [x + 0.3, x - 0.1], "greedy": x})
    row = paired_table(episodes, "learned:sat").iloc[0]
    assert row["n"] == N  # episodes, not member-episodes
    assert row["diff"] == pytest.approx(0.1, abs=1e-12)
    assert row["high"] - row["low"] < 1e-12
    # And as the other side: greedy against the mean of the two members.
    back = paired_table(episodes, "greedy").iloc[0]
    assert back["diff"] == pytest.approx(-0.1, abs=1e-12)
    assert back["verdict"] == "worse"


def test_sign_higher_is_better_and_noise_is_no_clear_difference():
    x = _levels()
    noise = np.random.default_rng(4).normal(0.0, 0.05, N)
    table = paired_table(
        _episodes({"ref": x, "weaker": x - 0.04, "stronger": x + 0.04, "same": x + noise}), "ref"
    ).set_index("agent")
    assert table.loc["weaker", "diff"] > 0 and table.loc["weaker", "verdict"] == "better"
    assert table.loc["stronger", "diff"] < 0 and table.loc["stronger", "verdict"] == "worse"
    assert table.loc["same", "low"] < 0 < table.loc["same", "high"]
    assert table.loc["same", "verdict"] == "no clear difference"


def test_search_points_fall_back_to_entropy_decrease():
    x = _levels()
    search = _episodes({"ref": x, "other": x}, point="search")
    search["jbar"] = np.nan
    search.loc[search.agent == "ref", "entropy_decrease"] = 0.9
    search.loc[search.agent == "other", "entropy_decrease"] = 0.8
    track = _episodes({"ref": x, "other": x + 0.01}, point="track")
    table = paired_table(pd.concat([search, track]), "ref").set_index("point")
    assert table.loc["search", "metric"] == "entropy_decrease"
    assert table.loc["search", "diff"] == pytest.approx(0.1)
    assert table.loc["track", "metric"] == "jbar"
    assert table.loc["track", "diff"] == pytest.approx(-0.01)
    chosen = paired_table(track, "ref", metric="entropy_decrease").iloc[0]
    assert (chosen["metric"], chosen["diff"]) == ("entropy_decrease", 0.0)


def test_bootstrap_interval_of_two_values_and_unknown_reference():
    # Resampled means of [0, 1] are 0, 0.5 or 1 (1/4, 1/2, 1/4): the interval is [0, 1].
    assert bootstrap_interval(np.array([0.0, 1.0])) == (0.0, 1.0)
    with pytest.raises(ValueError, match="'nope' is not among the agents: ref, other"):
        paired_table(_episodes({"ref": _levels(), "other": _levels()}), "nope")


def test_markdown_shows_the_paired_table():
    x = _levels()
    episodes = _episodes({"ref": x + 0.012, "other": x})
    text = markdown(summary_table(episodes), paired_table(episodes, "ref"))
    assert "Paired against ref" in text
    assert "| other | +0.012 [+0.012, +0.012] | better | 60 |" in text


SMALL = {"grid_size": 7, "max_steps": 30, "num_targets": 2}


def test_evaluate_writes_the_paired_table(tmp_path):
    options = dict(episodes=2, seed=3, out=tmp_path, workers=1, overrides=SMALL, progress=False)
    options["make_plots"] = False
    # Default reference: the first learned agent, wherever it is in the list.
    result = evaluate("demo", agents=["greedy", "hetero:sat", "random"], **options)
    paired = pd.read_csv(tmp_path / "paired.csv")
    assert list(paired.columns) == PAIRED_COLUMNS
    assert set(paired["reference"]) == {"hetero:sat"}
    assert paired["agent"].tolist() == ["greedy", "random"]
    assert (paired["n"] == 2).all() and paired["metric"].eq("jbar").all()
    pd.testing.assert_frame_equal(paired, result.paired, check_dtype=False)
    summary = pd.read_csv(tmp_path / "summary.csv").set_index("agent")
    for column in ("paired_diff", "paired_low", "paired_high", "paired_verdict"):
        assert column in summary
    assert summary[["paired_diff", "paired_low", "paired_high"]].loc["hetero:sat"].isna().all()
    assert summary["paired_diff"].drop("hetero:sat").notna().all()
    assert "Paired against hetero:sat" in (tmp_path / "summary.md").read_text()

    # Only baselines: no reference by default, and no stale paired.csv left in the folder.
    result = evaluate("demo", agents=["greedy", "random"], **options)
    assert result.paired is None and not (tmp_path / "paired.csv").exists()
    assert "paired_diff" not in pd.read_csv(tmp_path / "summary.csv")
    with pytest.raises(ValueError, match="compare_to 'nbv3' is not among the agents: greedy"):
        evaluate("demo", agents=["greedy", "random"], compare_to="nbv3", **options)


def test_cli_compare_to(tmp_path, capsys):
    args = ["--scenario", "demo", "--agents", "random,greedy", "--out", str(tmp_path)]
    assert eval_main([*args, "--compare-to", "nbv3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("satgraph-eval: error: compare_to 'nbv3'") and err.count("\n") == 1
    assert "random, greedy" in err
    small = ["--episodes", "2", "--workers", "1", "--no-plots"]
    small += [f"--set={k}={v}" for k, v in SMALL.items()]
    assert eval_main([*args, *small, "--compare-to", "greedy"]) == 0
    out = capsys.readouterr().out
    assert "Paired against greedy" in out and "paired.csv" in out
    assert pd.read_csv(tmp_path / "paired.csv")["agent"].tolist() == ["random"]
