"""Named scenarios: every experiment of thesis chapter 5.

A scenario fixes env options, optionally sweeps some of them (the cartesian product of
the values gives its *points*), and names the plots and tables that report it.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from typing import Any

from sb3_satgraph.world.motion import TARGET_MOTIONS
from sb3_satgraph.world.ros_map import BUILDING_MAP

BASELINE_AGENTS = ("random", "lawnmower", "greedy", "nbv1", "nbv3")
OBSTACLES = ("empty", "cluttered")
#: The planners that plan on any graph (lawnmower needs the lattice's lanes, MODEL.md 12).
GRAPH_AGENTS = ("random", "greedy", "nbv1", "nbv3")
#: Team sizes of ``team-21`` (MODEL.md 11).
TEAM_SIZES = (1, 2, 4)
#: Learned team policies (``team_column=True``) that ``team-21`` evaluates: the shipped
#: ``models/hetero-sat-team.zip`` (a listed model that does not ship is skipped with a
#: note, like every default learned agent).
TEAM_LEARNED_AGENTS: tuple[str, ...] = ("hetero:sat-team",)


@dataclass(frozen=True)
class Scenario:
    """One experiment.

    Parameters
    ----------
    name : str
        Command-line name.
    description : str
        What it reproduces (thesis figures and tables).
    env : dict
        Env options shared by every point.
    sweep : dict
        Option -> values; every combination is one point.
    plots : tuple of str
        ``entropy_decrease``, ``discovered``, ``thresholds``, ``jbar_vs_targets``,
        ``jbar_vs_distance``, ``robots`` (against the team size ``num_robots``).
    agents : tuple of str
        Default agents (learned ones that do not ship are skipped with a note).
    episodes : int
        Default episodes per point and agent.
    compare_to : str, optional
        The agent every other is paired against, when it is among the agents run (by
        default the first learned agent).
    """

    name: str
    description: str
    env: dict[str, Any]
    sweep: dict[str, tuple] = field(default_factory=dict)
    plots: tuple[str, ...] = ()
    agents: tuple[str, ...] = BASELINE_AGENTS
    episodes: int = 50
    #: Swept options whose points meet the same episodes (the same seeds: the same maps,
    #: starts and draws), so that the points can be compared episode by episode.
    paired_sweep: tuple[str, ...] = ()
    compare_to: str | None = None

    def describe(
        self, overrides: dict[str, Any] | None = None, grid_sizes: set[int] | None = None
    ) -> str:
        """The description as run: the lattice size of the maps actually used
        (``grid_sizes``, e.g. from ``--set grid_size=7``) in place of the scenario's, and
        the overrides named."""
        text = self.description
        if grid_sizes and len(grid_sizes) == 1:
            size = next(iter(grid_sizes))
            text = re.sub(r"\b\d+x\d+\b", f"{size}x{size}", text)
        if overrides:
            text += " (with " + ", ".join(f"{k}={v}" for k, v in overrides.items()) + ")"
        return text

    def points(self, overrides: dict[str, Any] | None = None) -> list[tuple[str, dict[str, Any]]]:
        """``(label, env options)`` of every point, with ``overrides`` applied last."""
        overrides = overrides or {}
        sweep = {k: v for k, v in self.sweep.items() if k not in overrides}
        keys = list(sweep)
        out = []
        for values in itertools.product(*(sweep[k] for k in keys)) if keys else [()]:
            options = {**self.env, **dict(zip(keys, values, strict=True)), **overrides}
            if "grid_size" not in overrides and _own_map(overrides):
                # The scenario's lattice size describes its generated maps: a map or graph
                # of the user's own has its own size.
                options.pop("grid_size", None)
            label = ",".join(f"{k}={v}" for k, v in zip(keys, values, strict=True)) or "all"
            out.append((label, options))
        return out

    def seed_label(self, options: dict[str, Any], overrides: dict[str, Any] | None = None) -> str:
        """What an episode's seed is derived from at the point with ``options`` (as
        :meth:`points` gives them for ``overrides``): the point's label without the
        :attr:`paired_sweep` options."""
        skipped = set(overrides or {}) | set(self.paired_sweep)
        keys = [k for k in self.sweep if k not in skipped]
        return ",".join(f"{k}={options[k]}" for k in keys) or "all"


def _own_map(overrides: dict[str, Any]) -> bool:
    """Whether ``overrides`` bring a map or graph file (or object) of the user's own."""
    obstacles, graph = overrides.get("obstacles"), overrides.get("graph")
    generated = isinstance(obstacles, str) and obstacles in ("empty", "cluttered")
    own_graph = graph is not None and not (isinstance(graph, str) and graph == "prm")
    return (obstacles is not None and not generated) or own_graph


#: The training set-ups whose held-out episodes the ``heldout-*`` (and ``rollout-*``)
#: scenarios play: task -> (env id, env options, plots).
HELDOUT_SETUPS: dict[str, tuple[str, dict[str, Any], tuple[str, ...]]] = {
    "sat": (
        "SATGraph-SAT-v0",
        dict(task="sat", num_targets=(1, 6), max_steps=800),
        ("discovered", "thresholds"),
    ),
    "search": (
        "SATGraph-Search-v0",
        dict(task="search", num_targets=0, search_init="mixed"),
        ("entropy_decrease",),
    ),
    "track": (
        "SATGraph-Track-v0",
        dict(task="track", num_targets=(1, 6), max_steps=250),
        ("thresholds",),
    ),
}


#: The rollout planner each task's students learn from (docs/benchmarks.md, "The rollout
#: planner"): on search and track over greedy's goals, on the others over the moves.
TEACHERS: dict[str, str] = {
    "sat": "rollout:goals=4:horizon=40",
    "search": "rollout",
    "track": "rollout",
}


def _search(size: int, figure: str) -> Scenario:
    return Scenario(
        name=f"search-{size}",
        description=f"Pure search, {size}x{size} empty and cluttered ({figure})",
        env=dict(task="search", grid_size=size, num_targets=0, search_init="dense"),
        sweep={"obstacles": OBSTACLES},
        plots=("entropy_decrease",),
        agents=(*BASELINE_AGENTS, "hetero:search"),
    )


def _sat_sweep(size: int, figures: str) -> Scenario:
    return Scenario(
        name=f"sat-{size}",
        description=f"Search and track, {size}x{size}, 1 to 20 targets ({figures})",
        env=dict(task="sat", grid_size=size),
        sweep={"obstacles": OBSTACLES, "num_targets": (1, 5, 10, 15, 20)},
        plots=("jbar_vs_targets", "discovered", "thresholds"),
        agents=(*BASELINE_AGENTS, "hetero:sat", "gcn:sat", "static_attention:sat"),
    )


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        _search(15, "Fig. 5.3"),
        _search(11, "Fig. 5.4"),
        _search(21, "Fig. 5.5"),
        Scenario(
            name="track-2",
            description="Tracking 2 known targets: J-bar vs their mean distance (Fig. 5.6)",
            env=dict(task="track", grid_size=15, num_targets=2),
            sweep={"obstacles": OBSTACLES},
            plots=("jbar_vs_distance",),
            agents=(*BASELINE_AGENTS, "hetero:track"),
        ),
        Scenario(
            name="track-n",
            description="Tracking 1 to 20 known targets (Figs. 5.7, 5.8)",
            env=dict(task="track", grid_size=15),
            sweep={"obstacles": OBSTACLES, "num_targets": (1, 2, 5, 10, 15, 20)},
            plots=("jbar_vs_targets", "thresholds"),
            agents=(*BASELINE_AGENTS, "hetero:track"),
        ),
        _sat_sweep(11, "Figs. 5.9-5.13"),
        _sat_sweep(15, "Figs. 5.14-5.16"),
        Scenario(
            name="sat-21",
            description="Search and track, 21x21, 20 targets (Figs. 5.17, 5.18, Table 5.1)",
            env=dict(task="sat", grid_size=21, num_targets=20),
            sweep={"obstacles": OBSTACLES},
            plots=("discovered", "thresholds"),
            agents=(*BASELINE_AGENTS, "hetero:sat", "gcn:sat", "static_attention:sat"),
        ),
        Scenario(
            name="tradeoff",
            description="Search/track trade-off, 15x15, 20 targets (Figs. 5.19, 5.20, Table 5.2)",
            env=dict(task="sat", grid_size=15, num_targets=20),
            sweep={"obstacles": OBSTACLES},
            plots=("discovered", "thresholds"),
            agents=("nbv3", "nbv3-search", "hetero:sat", "hetero:sat-track3"),
        ),
        *(
            Scenario(
                name=f"heldout-{task}",
                description=f"The {env_id} training set-up on held-out seeds (pretrained {task})",
                env=dict(options),
                plots=plots,
                agents=(*BASELINE_AGENTS, f"hetero:{task}"),
                # Twice the episodes of the others: the headline verdicts are read here.
                episodes=100,
            )
            for task, (env_id, options, plots) in HELDOUT_SETUPS.items()
        ),
        *(
            Scenario(
                name=f"rollout-{task}",
                description=(
                    f"The rollout planner (the teacher) on the {env_id} held-out episodes, "
                    f"against the planners and the shipped {task} policy"
                ),
                env=dict(options),
                plots=plots,
                agents=("greedy", "nbv3", TEACHERS[task], f"hetero:{task}"),
                # The heldout-{task} points' options: the same 100 episodes.
                episodes=100,
                compare_to=TEACHERS[task],
            )
            for task, (env_id, options, plots) in HELDOUT_SETUPS.items()
        ),
        Scenario(
            name="rollout-sat-21",
            description=(
                "The rollout planner (the search and track teacher) on sat-21's cluttered "
                "maps: 21x21, 20 targets, 2000 steps, against the planners and the shipped "
                "sat policy"
            ),
            env=dict(task="sat", grid_size=21, num_targets=20),
            # One swept value, so that the seeds are those of sat-21's cluttered point.
            sweep={"obstacles": ("cluttered",)},
            plots=("discovered", "thresholds"),
            agents=("greedy", "nbv3", TEACHERS["sat"], "hetero:sat"),
            # 30, not 50: the planner takes about 0.1 s a decision with 20 targets found.
            episodes=30,
            compare_to=TEACHERS["sat"],
        ),
        Scenario(
            name="motion-15",
            description=(
                "Targets that move otherwise than the beliefs assume: the SATGraph-SAT-v0 "
                "set-up with random-walk, persistent and evasive targets (MODEL.md 13)"
            ),
            env=dict(
                task="sat", grid_size=15, obstacles="cluttered", num_targets=(1, 6), max_steps=800
            ),
            sweep={"target_motion": TARGET_MOTIONS},
            # The same maps, starts and random-walk draws under every motion (MODEL.md 13),
            # so each agent's loss from the mismatch is paired episode by episode.
            paired_sweep=("target_motion",),
            plots=("discovered", "thresholds"),
            agents=(*BASELINE_AGENTS, "hetero:sat"),
        ),
        Scenario(
            name="heldout-sat-prm",
            description=(
                "The SATGraph-SAT-PRM-v0 training set-up on held-out seeds: probabilistic "
                "roadmaps of 15x15 cluttered maps, 1 to 6 targets (MODEL.md 12)"
            ),
            env=dict(task="sat", graph="prm", num_targets=(1, 6), max_steps=800),
            plots=("discovered", "thresholds"),
            # The PRM model, then the lattice model zero-shot (12 move slots, not 4).
            agents=(*GRAPH_AGENTS, "hetero:sat-prm", "hetero:sat"),
            episodes=100,
        ),
        Scenario(
            name="prm-21",
            description=(
                "Search and track on probabilistic roadmaps of 21x21 cluttered maps, 20 "
                "targets (MODEL.md 12; sat-21 on a PRM)"
            ),
            env=dict(task="sat", graph="prm", grid_size=21, num_targets=20),
            plots=("discovered", "thresholds"),
            agents=(*GRAPH_AGENTS, "hetero:sat-prm", "hetero:sat"),
            # 2000 steps of NBV m_p=3 with 20 targets: 20 episodes, as team-21.
            episodes=20,
        ),
        Scenario(
            name="ros-building",
            description=(
                "Search and track on a ROS map_server map of a building floor (24 m x 18 m, "
                "rooms off a corridor, thin walls), 1 to 6 targets (MODEL.md 12)"
            ),
            # A 1.5 m lattice (16x16, 167 free nodes) and the sensor and position scales of
            # the training set-up in lattice steps (8 / 5.5 and 77 / 5.5 of them).
            env=dict(
                task="sat",
                obstacles=str(BUILDING_MAP),
                resolution=1.5,
                sensor_range=2.2,
                position_scale=21.0,
                num_targets=(1, 6),
                max_steps=800,
            ),
            plots=("discovered", "thresholds"),
            agents=(*BASELINE_AGENTS, "hetero:sat"),
        ),
        Scenario(
            name="team-21",
            description=(
                "A team of robots: search and track, 21x21, 20 targets, 1, 2 or 4 robots "
                "(MODEL.md 11)"
            ),
            # max_steps is the sat default of the lattice: 2000 steps on 21x21.
            env=dict(task="sat", grid_size=21, num_targets=20),
            sweep={"obstacles": OBSTACLES, "num_robots": TEAM_SIZES},
            plots=("robots", "discovered", "thresholds"),
            # The baselines plan the team in robot order; the learned team policy comes
            # first among the learned agents (the paired tables' reference), then
            # independent play of the single-robot model on every robot.
            agents=(*BASELINE_AGENTS, *TEAM_LEARNED_AGENTS, "independent:hetero:sat"),
            # 20, not 50: NBV m_p=3 planning 4 robots on 21x21 with 20 targets for 2000
            # steps makes 50 episodes per point cost about 3 core-hours on a laptop.
            episodes=20,
        ),
        Scenario(
            name="demo",
            description="The demo: search and track, 15x15 cluttered, 1 to 6 targets",
            env=dict(task="sat", grid_size=15, obstacles="cluttered", num_targets=(1, 6)),
            plots=("discovered", "thresholds", "entropy_decrease"),
            agents=(*BASELINE_AGENTS, "hetero:sat"),
            episodes=5,
        ),
    )
}


def get_scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]
