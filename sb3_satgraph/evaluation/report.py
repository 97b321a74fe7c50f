"""Tables and plots of a harness run, in the thesis's style."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from sb3_satgraph.evaluation import metrics
from sb3_satgraph.evaluation.recorder import EpisodeResult

SUMMARY_METRICS = {
    "jbar": "J-bar",
    "entropy_decrease": "entropy decrease rate (end)",
    "entropy_decrease_100": "entropy decrease rate (step 100)",
    "discovered": "fraction discovered (end)",
    "all_discovered": "all discovered (fraction of episodes)",
    "all_discovered_step": "step all discovered (those episodes)",
    "distance_mean": "distance per robot (steps)",
    "return": "return",
    **{c: f"{c.replace('_', ' ')} (fraction)" for c in metrics.CATEGORIES},
}


#: The step of the early search metric (the thesis reads its search curves at step 100).
EARLY_STEP = 100


def step_table(results: list[tuple[dict, EpisodeResult]]) -> pd.DataFrame:
    """One row per (agent, seed member, point, episode, step)."""
    frames = []
    for key, r in results:
        steps = np.arange(r.steps + 1)
        frames.append(
            pd.DataFrame(
                {
                    **{k: key[k] for k in ("agent", "member", "point", "episode")},
                    "step": steps,
                    "search_entropy": r.search_entropy,
                    "entropy_decrease": metrics.entropy_decrease_rate(
                        r.search_entropy, r.initial_search_entropy
                    ),
                    "track_entropy": r.track_entropy,
                    "target_entropy": r.target_entropy,
                    "discovered": metrics.fraction_discovered(r.n_discovered, r.num_targets),
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def episode_table(results: list[tuple[dict, EpisodeResult]]) -> pd.DataFrame:
    """One row per episode: its summary metrics, the team's size, the step at which every
    target had been discovered (NaN: never) and each robot's travelled distance
    (``distance_robot_<i>``, moves; ``distance_mean`` over the robots; ``metres_mean`` the
    mean in metres)."""
    rows = []
    for key, r in results:
        split = r.split()
        m = r.num_targets or np.nan  # no targets: tracking does not apply
        found_all = r.all_discovered_step
        rows.append(
            {
                **key,
                "seed": r.seed,
                "num_targets": r.num_targets,
                "steps": r.steps,
                "jbar": r.jbar if r.num_targets else np.nan,
                "entropy_decrease": metrics.entropy_decrease_rate(
                    r.search_entropy[-1:], r.initial_search_entropy
                )[0],
                # An episode that ended before step 100 keeps its last value.
                "entropy_decrease_100": metrics.entropy_decrease_rate(
                    r.search_entropy[min(EARLY_STEP, r.steps) :][:1], r.initial_search_entropy
                )[0],
                "discovered": metrics.fraction_discovered(r.n_discovered[-1:], r.num_targets)[0]
                if r.num_targets
                else np.nan,
                "all_discovered": float(np.isfinite(found_all)) if r.num_targets else np.nan,
                "all_discovered_step": found_all,
                "return": float(r.reward.sum()),
                "mean_target_distance": r.mean_target_distance,
                **{c: split[c] / m for c in metrics.CATEGORIES},
                "num_robots": r.num_robots,
                "distance_mean": float(np.mean(r.robot_distance)) if r.robot_distance else np.nan,
                "metres_mean": float(np.mean(r.robot_metres)) if r.robot_metres else np.nan,
                **{f"distance_robot_{i}": d for i, d in enumerate(r.robot_distance)},
            }
        )
    return pd.DataFrame(rows)


def summary_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """Mean and std across episodes; for agents with several training seeds, the mean
    of the per-seed means and the std across seeds (``*_seed_std``)."""
    cols = [c for c in SUMMARY_METRICS if c in episodes]
    per_member = episodes.groupby(["point", "agent", "member"], sort=False)[cols].mean()
    out = episodes.groupby(["point", "agent"], sort=False)[cols].agg(["mean", "std"])
    out.columns = [f"{c}_{s}" for c, s in out.columns]
    seeds = per_member.groupby(["point", "agent"], sort=False)
    members = seeds.size()
    for c in cols:
        out[f"{c}_seed_std"] = seeds[c].std().where(members > 1)
    out["episodes"] = episodes.groupby(["point", "agent"], sort=False).size()
    out["seeds"] = members
    return out.reset_index()


#: Columns of :func:`paired_table`.
PAIRED_COLUMNS = ["point", "reference", "agent", "metric", "n", "diff", "low", "high", "verdict"]


def bootstrap_interval(
    diffs: np.ndarray, n_boot: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """95 % percentile bootstrap interval of the mean of ``diffs``.

    Parameters
    ----------
    diffs : numpy.ndarray
        One value per episode (at least one).
    n_boot : int
        Resamples of the episodes, with replacement.
    seed : int
        Seed of the generator: the same input gives the same interval.

    Returns
    -------
    low, high : float
        The 2.5 and 97.5 percentiles of the resampled means.
    """
    rng = np.random.default_rng(seed)
    # One row of episode indices per resample: every resampled mean in one vectorised step.
    index = rng.integers(0, len(diffs), size=(n_boot, len(diffs)))
    low, high = np.percentile(diffs[index].mean(axis=1), [2.5, 97.5])
    return float(low), float(high)


def paired_table(
    episodes: pd.DataFrame,
    reference: str,
    metric: str | None = None,
    n_boot: int = 10_000,
    seed: int = 0,
) -> pd.DataFrame:
    """Per-episode differences between ``reference`` and every other agent, per point.

    All agents meet the same episodes (episode ``i`` of a point has one seed for every
    agent), so agents are compared episode by episode: the between-episode spread, which
    is much larger than most differences between agents, cancels out.

    Parameters
    ----------
    episodes : pandas.DataFrame
        :func:`episode_table`: columns ``point``, ``agent``, ``episode`` (and ``seed``,
        when there, must match too), ``member`` and the metric.
    reference : str
        The agent the others are compared with.
    metric : str, optional
        Column to compare (higher is better). Default: ``jbar``, or, at points where it
        is all NaN (pure search, no targets), ``entropy_decrease`` (end).
    n_boot : int
        Bootstrap resamples of the episodes.
    seed : int
        Seed of the bootstrap (reproducible intervals).

    Returns
    -------
    pandas.DataFrame
        :data:`PAIRED_COLUMNS`: one row per point and other agent. ``diff`` is the mean
        over episodes of reference minus agent (an agent with several training-seed
        members counts as the mean of its members on that episode); ``low`` / ``high``
        its 95 % percentile bootstrap interval (NaN below two paired episodes); ``n``
        the paired episodes; ``verdict`` says how the reference does: ``better`` or
        ``worse`` where the interval excludes 0, else ``no clear difference``.
    """
    if reference not in set(episodes["agent"]):
        raise ValueError(
            f"reference {reference!r} is not among the agents: "
            f"{', '.join(episodes['agent'].unique())}"
        )
    keys = [c for c in ("episode", "seed") if c in episodes]
    rows = []
    for point, group in episodes.groupby("point", sort=False):
        if reference not in set(group["agent"]):
            continue
        name = metric or (
            "jbar" if "jbar" in group and group["jbar"].notna().any() else "entropy_decrease"
        )
        # Rows: episodes (sorted, so the bootstrap sees a fixed order); columns: agents,
        # each the mean of its members on that episode.
        values = group.groupby([*keys, "agent"])[name].mean().unstack("agent")
        for agent in group["agent"].unique():
            if agent == reference:
                continue
            diffs = (values[reference] - values[agent]).dropna().to_numpy()
            n = len(diffs)
            low = high = np.nan
            verdict = "-"  # one episode has no spread to resample
            if n >= 2:
                # A fresh generator per comparison: its interval does not depend on
                # which other agents or points are in the table.
                low, high = bootstrap_interval(diffs, n_boot, seed)
                verdict = "better" if low > 0 else "worse" if high < 0 else "no clear difference"
            mean = diffs.mean() if n else np.nan
            rows.append([point, reference, agent, name, n, mean, low, high, verdict])
    return pd.DataFrame(rows, columns=PAIRED_COLUMNS)


def point_change_table(
    episodes: pd.DataFrame,
    baseline_point: str,
    reference: str | None = None,
    metric: str = "jbar",
    n_boot: int = 10_000,
    seed: int = 0,
) -> pd.DataFrame:
    """How much each agent's ``metric`` changes from ``baseline_point`` to each other
    point, on the same episodes (a scenario's :attr:`~Scenario.paired_sweep`).

    Parameters
    ----------
    episodes : pandas.DataFrame
        :func:`episode_table` of a run whose points meet the same episodes (episode ``i``
        has the same seed at every point).
    baseline_point : str
        The point the others are compared with (e.g. ``target_motion=random_walk``).
    reference : str, optional
        An agent whose change every other agent's is compared with, episode by episode.
    metric, n_boot, seed
        As :func:`paired_table`.

    Returns
    -------
    pandas.DataFrame
        One row per other point and agent: ``change`` (mean over episodes of the metric at
        the point minus at the baseline point) and its 95 % bootstrap ``low`` / ``high``;
        with ``reference``, ``vs_reference`` (the reference's change minus the agent's)
        with its interval and verdict (``less`` / ``more``: the reference loses less or
        more than the agent, where the interval excludes 0); ``n`` the paired episodes.

    Raises
    ------
    ValueError
        If ``baseline_point`` is not a point of ``episodes``, or the points' episodes do
        not share their seeds.
    """
    points = list(dict.fromkeys(episodes["point"]))
    if baseline_point not in points:
        raise ValueError(f"baseline_point {baseline_point!r} is not among the points {points}")
    values = episodes.groupby(["point", "episode", "seed", "agent"])[metric].mean()
    seeds = episodes.groupby("point")["seed"].apply(lambda s: tuple(sorted(set(s))))
    rows = []
    base = values.xs(baseline_point, level="point").unstack("agent")
    for point in points:
        if point == baseline_point:
            continue
        if seeds[point] != seeds[baseline_point]:
            raise ValueError(
                f"points {baseline_point!r} and {point!r} do not meet the same episodes "
                "(other seeds): their change cannot be paired"
            )
        changes = values.xs(point, level="point").unstack("agent") - base
        for agent in dict.fromkeys(episodes["agent"]):
            diffs = changes[agent].dropna().to_numpy()
            row = {"point": point, "agent": agent, "n": len(diffs), "change": np.nan}
            row.update(low=np.nan, high=np.nan, vs_reference=np.nan, vs_low=np.nan)
            row.update(vs_high=np.nan, verdict="-")
            if len(diffs):
                row["change"] = diffs.mean()
            if len(diffs) >= 2:
                row["low"], row["high"] = bootstrap_interval(diffs, n_boot, seed)
            if reference is not None and agent != reference and reference in changes:
                gap = (changes[reference] - changes[agent]).dropna().to_numpy()
                if len(gap) >= 2:
                    row["vs_reference"] = gap.mean()
                    row["vs_low"], row["vs_high"] = bootstrap_interval(gap, n_boot, seed)
                    row["verdict"] = (
                        "less"
                        if row["vs_low"] > 0
                        else "more"
                        if row["vs_high"] < 0
                        else "no clear difference"
                    )
            rows.append(row)
    return pd.DataFrame(rows)


def point_change_markdown(changes: pd.DataFrame, baseline_point: str, reference: str | None):
    """The table of :func:`point_change_table`, one block per point."""
    lines = []
    for point, group in changes.groupby("point", sort=False):
        lines += [
            f"### {point} against {baseline_point}",
            "",
            f"J-bar at {point} minus at {baseline_point}, per episode (the same episodes); "
            "mean [95 % bootstrap interval]"
            + (
                f"; then {reference}'s change minus the agent's (positive: {reference} loses less)."
                if reference
                else "."
            ),
            "",
            "| agent | change | "
            + (f"{reference}'s change minus the agent's | {reference} loses | " * bool(reference))
            + "episodes |",
            "|---|---|" + ("---|---|" if reference else "") + "---|",
        ]
        for _, row in group.iterrows():
            cell = "-" if pd.isna(row["change"]) else _signed(row["change"])
            if not pd.isna(row["low"]):
                cell += f" [{_signed(row['low'])}, {_signed(row['high'])}]"
            extra = ""
            if reference:
                vs = "-"
                if not pd.isna(row["vs_reference"]):
                    vs = (
                        f"{_signed(row['vs_reference'])} "
                        f"[{_signed(row['vs_low'])}, {_signed(row['vs_high'])}]"
                    )
                extra = f" {vs} | {row['verdict']} |"
            lines.append(f"| {row['agent']} | {cell} |{extra} {row['n']} |")
        lines.append("")
    return "\n".join(lines)


def add_paired(summary: pd.DataFrame, paired: pd.DataFrame) -> pd.DataFrame:
    """``summary`` with ``paired_*`` columns: each agent against the reference (NaN on
    the reference's own rows)."""
    columns = {c: f"paired_{c}" for c in PAIRED_COLUMNS[1:] if c != "agent"}
    extra = paired.rename(columns=columns)[["point", "agent", *columns.values()]]
    return summary.merge(extra, on=["point", "agent"], how="left")


def _signed(value: float) -> str:
    return f"{value:+.3f}"


def paired_markdown(paired: pd.DataFrame) -> str:
    """One "Paired against <reference>" table (a point's rows of :func:`paired_table`)."""
    if paired.empty:
        return ""
    reference, name = paired["reference"].iloc[0], paired["metric"].iloc[0]
    lines = [
        f"Paired against {reference}: {SUMMARY_METRICS.get(name, name)} of {reference} "
        "minus the agent's, per episode; mean [95 % bootstrap interval].",
        "",
        f"| agent | difference | {reference} is | episodes |",
        "|---|---|---|---|",
    ]
    for _, row in paired.iterrows():
        cell = "-" if pd.isna(row["diff"]) else _signed(row["diff"])
        if not pd.isna(row["low"]):
            cell += f" [{_signed(row['low'])}, {_signed(row['high'])}]"
        lines.append(f"| {row['agent']} | {cell} | {row['verdict']} | {row['n']} |")
    return "\n".join(lines) + "\n"


def markdown(summary: pd.DataFrame, paired: pd.DataFrame | None = None) -> str:
    """``mean / std`` per metric, one table per point, each followed by its rows of
    ``paired`` (:func:`paired_table`) when given."""
    lines = []
    cols = [c for c in SUMMARY_METRICS if f"{c}_mean" in summary]
    for point, group in summary.groupby("point", sort=False):
        lines += [
            f"### {point}",
            "",
            "| agent | " + " | ".join(SUMMARY_METRICS[c] for c in cols) + " | episodes |",
            "|---" * (len(cols) + 2) + "|",
        ]
        for _, row in group.iterrows():
            cells = []
            for c in cols:
                mean, std, seed_std = row[f"{c}_mean"], row[f"{c}_std"], row.get(f"{c}_seed_std")
                if pd.isna(mean):
                    cells.append("-")
                    continue
                cell = f"{mean:.3f} / {0.0 if pd.isna(std) else std:.3f}"
                if seed_std is not None and not pd.isna(seed_std):
                    cell += f" (seeds {seed_std:.3f})"
                cells.append(cell)
            lines.append(f"| {row['agent']} | " + " | ".join(cells) + f" | {row['episodes']} |")
        lines.append("")
        if paired is not None and (paired["point"] == point).any():
            lines.append(paired_markdown(paired[paired["point"] == point]))
    return "\n".join(lines)


def _axes(title: str, xlabel: str, ylabel: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    return fig, ax


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def curve_plots(
    steps: pd.DataFrame, column: str, ylabel: str, out: Path, scenario: str
) -> list[Path]:
    """Mean over episodes with a shaded +-1 std band, one line per agent, per point."""
    paths = []
    for point, group in steps.groupby("point", sort=False):
        fig, ax = _axes(f"{scenario}: {point}", "step", ylabel)
        for agent, data in group.groupby("agent", sort=False):
            stats = data.groupby("step")[column].agg(["mean", "std"]).fillna(0.0)
            ax.plot(stats.index, stats["mean"], label=agent, lw=1.4)
            ax.fill_between(
                stats.index, stats["mean"] - stats["std"], stats["mean"] + stats["std"], alpha=0.15
            )
        ax.set_ylim(0, 1.02)
        ax.legend(fontsize=8)
        paths.append(_save(fig, out / f"{column}_{_slug(point)}.png"))
    return paths


def threshold_plots(episodes: pd.DataFrame, out: Path, scenario: str) -> list[Path]:
    """Grouped bars: fraction of targets tracked / not lost / almost lost / lost."""
    paths = []
    for point, group in episodes.groupby("point", sort=False):
        if not group["num_targets"].max():
            continue
        fig, ax = _axes(f"{scenario}: {point}", "", "fraction of targets")
        means = group.groupby("agent", sort=False)[list(metrics.CATEGORIES)].mean()
        width = 0.8 / max(len(means), 1)
        x = np.arange(len(metrics.CATEGORIES))
        for i, (agent, row) in enumerate(means.iterrows()):
            ax.bar(x + i * width, row.values, width, label=agent)
        ax.set_xticks(x + 0.4 - width / 2, [c.replace("_", " ") for c in metrics.CATEGORIES])
        ax.set_ylim(0, 1)
        ax.legend(fontsize=8)
        paths.append(_save(fig, out / f"thresholds_{_slug(point)}.png"))
    return paths


def jbar_vs_targets_plots(episodes: pd.DataFrame, out: Path, scenario: str) -> list[Path]:
    """J-bar (mean +- std) against the number of targets, per obstacle type."""
    paths = []
    data = episodes.assign(obstacles=episodes["point"].str.extract(r"obstacles=(\w+)")[0])
    for obstacles, group in data.groupby("obstacles", sort=False):
        fig, ax = _axes(f"{scenario}: {obstacles}", "number of targets", "J-bar")
        for agent, rows in group.groupby("agent", sort=False):
            stats = rows.groupby("num_targets")["jbar"].agg(["mean", "std"]).fillna(0.0)
            ax.errorbar(
                stats.index,
                stats["mean"],
                yerr=stats["std"],
                label=agent,
                capsize=3,
                marker="o",
                lw=1.2,
            )
        ax.legend(fontsize=8)
        paths.append(_save(fig, out / f"jbar_vs_targets_{obstacles}.png"))
    return paths


def jbar_vs_distance_plots(episodes: pd.DataFrame, out: Path, scenario: str) -> list[Path]:
    """J-bar against the targets' mean distance (binned means, thesis Fig. 5.6)."""
    paths = []
    for point, group in episodes.groupby("point", sort=False):
        fig, ax = _axes(
            f"{scenario}: {point}", "mean distance between targets (lattice steps)", "J-bar"
        )
        edges = np.linspace(
            group["mean_target_distance"].min(), group["mean_target_distance"].max() + 1e-9, 7
        )
        centres = (edges[:-1] + edges[1:]) / 2
        for agent, rows in group.groupby("agent", sort=False):
            bins = np.digitize(rows["mean_target_distance"], edges) - 1
            means = [rows["jbar"][bins == b].mean() for b in range(len(centres))]
            ax.plot(centres, means, marker="o", label=agent)
            ax.scatter(rows["mean_target_distance"], rows["jbar"], s=6, alpha=0.25)
        ax.legend(fontsize=8)
        paths.append(_save(fig, out / f"jbar_vs_distance_{_slug(point)}.png"))
    return paths


#: Fractions of the episode length at which ``robots`` plots the entropy decrease rate.
ROBOTS_PLOT_FRACTIONS = (0.125, 0.25, 0.5, 1.0)


def _errorbars(ax, frame: pd.DataFrame, x: str, y: str) -> None:
    """One mean +- std line per agent of ``y`` against ``x`` (ticks at the values of x)."""
    for agent, rows in frame.groupby("agent", sort=False):
        stats = rows.groupby(x)[y].agg(["mean", "std"]).fillna(0.0)
        ax.errorbar(
            stats.index, stats["mean"], yerr=stats["std"], label=agent, capsize=3, marker="o"
        )
    ax.set_xticks(sorted(frame[x].unique()))


def _without_robots(point: str) -> str:
    """A point's label without its ``num_robots=`` part (the points a ``robots`` plot
    joins into one figure)."""
    parts = [p for p in point.split(",") if not p.startswith("num_robots=")]
    return ",".join(parts) or "all"


def robots_plots(
    steps: pd.DataFrame, episodes: pd.DataFrame, out: Path, scenario: str
) -> list[Path]:
    """Team size sweeps (MODEL.md 11): against the number of robots R, per other point
    (e.g. obstacle type), one line per agent (mean +- std over episodes):

    * J-bar;
    * the entropy decrease rate at fixed steps, :data:`ROBOTS_PLOT_FRACTIONS` of the
      longest episode (one panel each);
    * the step at which every target had been discovered; an episode in which some
      target never was counts its length (a lower bound, said on the axis).
    """
    paths = []
    episodes = episodes.assign(group=episodes["point"].map(_without_robots))
    steps = steps.merge(
        episodes[["agent", "member", "point", "episode", "num_robots", "group"]],
        on=["agent", "member", "point", "episode"],
    )
    last = int(steps["step"].max())
    marks = sorted({max(1, round(f * last)) for f in ROBOTS_PLOT_FRACTIONS})
    for group, rows in episodes.groupby("group", sort=False):
        slug = _slug(group)
        if rows["jbar"].notna().any():
            fig, ax = _axes(f"{scenario}: {group}", "robots R", "J-bar")
            _errorbars(ax, rows, "num_robots", "jbar")
            ax.legend(fontsize=8)
            paths.append(_save(fig, out / f"jbar_vs_robots_{slug}.png"))
        if rows["num_targets"].max() > 0:
            fig, ax = _axes(
                f"{scenario}: {group}",
                "robots R",
                "step every target was discovered\n(episode length if some never was)",
            )
            censored = rows.assign(
                found=rows["all_discovered_step"].fillna(rows["steps"]).astype(float)
            )
            _errorbars(ax, censored, "num_robots", "found")
            ax.legend(fontsize=8)
            paths.append(_save(fig, out / f"all_discovered_vs_robots_{slug}.png"))

        # Each episode's rate at each mark; an episode that ended earlier (a search that
        # cleared the map) keeps its last value.
        data = steps[steps["group"] == group]
        keys = ["agent", "member", "point", "episode", "num_robots"]
        fig, axes = _panels(len(marks), f"{scenario}: {group}")
        for ax, mark in zip(axes, marks, strict=True):
            at = data[data["step"] <= mark].groupby(keys, sort=False).tail(1)
            _errorbars(ax, at, "num_robots", "entropy_decrease")
            ax.set_title(f"step {mark}", fontsize=9)
            ax.set_xlabel("robots R")
            ax.set_ylim(0, 1.02)
        axes[0].set_ylabel("entropy decrease rate")
        axes[-1].legend(fontsize=7)
        paths.append(_save(fig, out / f"entropy_decrease_vs_robots_{slug}.png"))
    return paths


def _panels(count: int, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, count, figsize=(3.2 * count, 3.6), sharey=True, squeeze=False)
    fig.suptitle(title, fontsize=10)
    for ax in axes[0]:
        ax.grid(alpha=0.3)
    return fig, list(axes[0])


def _slug(text: str) -> str:
    return text.replace("=", "-").replace(",", "_").replace(" ", "")


def plots(kind: str, steps: pd.DataFrame, episodes: pd.DataFrame, out: Path, scenario: str):
    """Draw one kind of plot into ``out``; returns the PNG paths."""
    out.mkdir(parents=True, exist_ok=True)
    if kind == "entropy_decrease":
        return curve_plots(steps, "entropy_decrease", "entropy decrease rate", out, scenario)
    if kind == "discovered":
        return curve_plots(steps, "discovered", "fraction of targets discovered", out, scenario)
    if kind == "thresholds":
        return threshold_plots(episodes, out, scenario)
    if kind == "jbar_vs_targets":
        return jbar_vs_targets_plots(episodes, out, scenario)
    if kind == "jbar_vs_distance":
        return jbar_vs_distance_plots(episodes, out, scenario)
    if kind == "robots":
        return robots_plots(steps, episodes, out, scenario)
    raise ValueError(f"unknown plot kind {kind!r}")
