"""The evaluation harness: a scenario, a list of agents -> results, tables and plots."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_satgraph.evaluation import report
from sb3_satgraph.evaluation.agents import check_agent, is_learned, learned_model_paths
from sb3_satgraph.evaluation.runner import (
    EpisodeTask,
    _freeze,
    agent_slug,
    episode_key,
    episode_seed,
    file_hash,
    load_result,
    output_error,
    run_tasks,
)
from sb3_satgraph.evaluation.scenarios import Scenario, get_scenario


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
    """Check agent names; default learned agents that do not ship are skipped.

    ``None`` means the scenario's agents; an empty list is an error (not the default).
    """
    if agents is not None and not list(agents):
        raise ValueError("agents: the list is empty; name at least one agent")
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
    check_unique_agents(agents)
    return list(agents), []


def check_unique_agents(agents: list[str]) -> None:
    """Refuse an agent named twice and two agents whose result folders would be one.

    An agent listed twice would count every episode twice; two names with the same
    folder name (``a b.zip`` and ``a_b.zip``) would replace each other's episodes.

    Raises
    ------
    ValueError
        Naming the agents.
    """
    seen: dict[str, str] = {}
    for spec in agents:
        if spec in seen.values():
            raise ValueError(f"agents: {spec!r} is listed twice; name each agent once")
        slug = agent_slug(spec)
        if slug in seen:
            raise ValueError(
                f"agents: {seen[slug]!r} and {spec!r} would share the result folder "
                f"episodes/{slug}; rename one of the files"
            )
        seen[slug] = spec


def check_model_files(agents: list[str]) -> None:
    """Read every learned agent's model file once (safely), before any episode runs: a
    file that is not a SATGraph model fails here in one line, not inside a worker."""
    from sb3_satgraph.safe_load import read_model_zip

    for spec in agents:
        if is_learned(spec):
            for path in learned_model_paths(spec):
                read_model_zip(path)


def reference_agent(agents: list[str], compare_to: str | None = None) -> str | None:
    """The agent of the paired comparison: ``compare_to``, by default the first learned
    agent (None when there is none)."""
    if compare_to is None:
        return next((spec for spec in agents if is_learned(spec)), None)
    if compare_to not in agents:
        raise ValueError(f"compare_to {compare_to!r} is not among the agents: {', '.join(agents)}")
    return compare_to


def check_point_options(options: dict[str, Any]) -> int:
    """Build the env of a point once (validating every option); return its grid size."""
    from sb3_satgraph.evaluation.recorder import make_env

    env = make_env(options)
    env.close()
    return int(env.config.grid_size)


def prepare_out(out: str | Path) -> Path:
    """Create the output folder; a mistake (a file in the way, no permission) is a
    ``ValueError`` naming ``out``."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out: {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ValueError(f"out: cannot create the folder {out} ({error.strerror})") from None
    return out


#: Seconds to wait for a Ray cluster's head to accept a connection.
RAY_CONNECT_TIMEOUT_S = 5.0


def check_ray_address(address: str, timeout: float | None = None) -> None:
    """Fail fast if nothing listens at a Ray ``address`` (``host:port`` or
    ``ray://host:port``; ``auto`` and ``local`` are left to Ray).

    ``ray.init`` retries a dead address for minutes; one TCP connection with a timeout
    tells at once.
    """
    import socket

    timeout = RAY_CONNECT_TIMEOUT_S if timeout is None else timeout
    text = address.strip()
    if text in ("auto", "local"):
        return
    host, sep, port = text.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"address must be host:port or ray://host:port, got {address!r}")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout) as sock:
            speaks_grpc = _answers_http2(sock, timeout)
    except OSError as error:
        raise ValueError(
            f"address: no Ray cluster answers at {address} within {timeout:g} s "
            f"({error.strerror or error}); start one with `ray start --head` or leave out "
            "--address for a local Ray"
        ) from None
    if not speaks_grpc:
        # Something listens, but not Ray: ray.init would wait on it for minutes.
        raise ValueError(
            f"address: {address} accepts connections but is not a Ray cluster (no gRPC "
            f"answer within {timeout:g} s); give the head's GCS address, e.g. "
            "127.0.0.1:6379"
        )


#: The HTTP/2 connection preface and an empty SETTINGS frame (RFC 9113, 3.4 and 6.5).
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def _answers_http2(sock: Any, timeout: float) -> bool:
    """Whether the peer answers the HTTP/2 preface with a SETTINGS frame, as every gRPC
    server (Ray's GCS and Ray Client) does at once; a bounded wait."""
    import time

    deadline = time.monotonic() + timeout
    sock.sendall(_HTTP2_PREFACE)
    received = b""
    while len(received) < 9:
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        sock.settimeout(left)
        try:
            chunk = sock.recv(9 - len(received))
        except TimeoutError:
            return False
        except OSError:
            return False
        if not chunk:
            return False
        received += chunk
    return received[3] == 0x04  # the frame type of the server's first frame: SETTINGS


#: Most episodes per point and agent: enough for any study (the thesis uses 50) and far
#: from the millions of task records that exhaust memory before a single episode runs.
MAX_EPISODES = 100_000
#: Most episodes of a run in all (points x agents x training seeds x episodes).
MAX_TOTAL_EPISODES = 2_000_000


@contextmanager
def out_lock(out: Path) -> Iterator[None]:
    """Hold ``out/.lock`` for a run: one writer per output folder.

    The lock is an ``fcntl.flock`` on the file, so the kernel drops it when the run ends
    in any way (``kill -9`` included) and no stale lock is ever left. Where ``fcntl`` is
    missing (Windows) there is no lock.

    Raises
    ------
    ValueError
        If another run holds it, with that run's process id.
    """
    try:
        import fcntl
    except ImportError:
        yield
        return
    path = out / ".lock"
    try:
        handle = open(path, "a+")  # noqa: SIM115  (held for the whole run)
    except OSError as error:
        raise output_error(path, error) from None
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            owner = handle.read().strip() or "?"
            raise ValueError(
                f"out: {out} is in use by another run (process {owner}, lock {path}); wait "
                "for it to finish or choose another --out"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        yield
    finally:
        handle.close()  # releases the lock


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
    ray_listen_all: bool = False,
) -> EvaluationResult:
    """Run every agent on the same episodes of a scenario and report.

    Parameters
    ----------
    scenario : str or Scenario
        A name of :data:`~sb3_satgraph.evaluation.scenarios.SCENARIOS` or a scenario.
    agents : list of str, optional
        Agent names (default: the scenario's): ``random``, ``lawnmower``, ``greedy``,
        ``nbv1``, ``nbv3``, ``nbv3-search``, ``GNN:TASK`` (a shipped model, e.g.
        ``hetero:sat``) or the path of a ``.zip``. With ``num_robots`` = R > 1 (a team,
        MODEL.md 11) every agent moves all R robots each step: the baselines plan in robot
        order, a team model (``team_column=True``) moves every robot, and
        ``independent:<learned agent>`` runs a single-robot model on each robot's view.
    episodes : int, optional
        Episodes per point and agent (default: the scenario's, 50).
    seed : int
        Base seed; episode ``i`` of a point gets the same seed for every agent.
    out : path
        Output folder (created with its parents); episodes already there are reused
        when they were run with the same settings (resume), run again otherwise.
    overrides : dict, optional
        Env options replacing the scenario's (``--set key=value``), e.g. ``max_steps``.
    workers : int, optional
        Local worker processes, >= 1 (default: all cores).
    batch_size : int
        Episodes of a learned agent played in lockstep with one batched policy call per
        step (1: one by one); the results do not depend on it.
    backend : str
        ``"local"`` or ``"ray"`` (``address`` joins an existing cluster). A local Ray
        listens on the loopback address only, unless ``ray_listen_all``.
    compare_to : str, optional
        Reference of the paired per-episode comparison (``paired.csv``, ``paired_*``
        columns of ``summary.csv``, a table per point in ``summary.md``); default: the
        first learned agent, none when there is no learned agent.
    ray_listen_all : bool
        Let a local Ray listen on the machine's address (so other machines can join it)
        instead of 127.0.0.1 (docs/security.md).

    Raises
    ------
    ValueError
        For a bad option, an agent named twice, a model file that is not a SATGraph
        model, an ``out`` another run is writing, or an output that cannot be written
        (read-only, disk full), one line each.
    """
    scenario = get_scenario(scenario) if isinstance(scenario, str) else scenario
    agents, skipped = resolve_agents(agents, scenario)
    if compare_to is None and scenario.compare_to in agents:
        compare_to = scenario.compare_to
    reference = reference_agent(agents, compare_to)
    episodes = scenario.episodes if episodes is None else int(episodes)
    if not 1 <= episodes <= MAX_EPISODES:
        raise ValueError(f"episodes must be between 1 and {MAX_EPISODES}, got {episodes}")
    if workers is not None and int(workers) < 1:
        raise ValueError(f"workers must be >= 1 (leave it out for all cores), got {workers}")
    points = scenario.points(overrides)
    # One env per point, before anything runs: a bad option (max_nodes too small for the
    # map, a map file, a bound) fails here, not inside a worker behind the progress bar.
    grid_sizes = {check_point_options(options) for _, options in points}
    description = scenario.describe(overrides, grid_sizes)
    out = prepare_out(out)
    if backend == "ray" and address:
        check_ray_address(address)
    members = {spec: check_agent(spec) for spec in agents}
    total = len(points) * sum(members.values()) * episodes
    if total > MAX_TOTAL_EPISODES:
        raise ValueError(
            f"episodes: {episodes} per point and agent make {total} episodes in all "
            f"({len(points)} points); at most {MAX_TOTAL_EPISODES} per run"
        )
    check_model_files(agents)
    with out_lock(out):
        try:
            return _run_and_report(
                scenario,
                agents,
                skipped,
                reference,
                episodes,
                seed,
                out,
                overrides,
                points,
                description,
                members,
                workers,
                batch_size,
                backend,
                address,
                progress,
                make_plots,
                ray_listen_all,
            )
        except OSError as error:
            raise output_error(out, error) from None


def _run_and_report(
    scenario: Scenario,
    agents: list[str],
    skipped: list[str],
    reference: str | None,
    episodes: int,
    seed: int,
    out: Path,
    overrides: dict[str, Any] | None,
    points: list,
    description: str,
    members: dict[str, int],
    workers: int | None,
    batch_size: int,
    backend: str,
    address: str | None,
    progress: bool,
    make_plots: bool,
    ray_listen_all: bool,
) -> EvaluationResult:
    """The part of :func:`evaluate` that writes into ``out`` (under its lock)."""
    tasks = [
        EpisodeTask(
            spec,
            member,
            label,
            _freeze(options),
            i,
            episode_seed(seed, scenario.seed_label(options, overrides), i),
        )
        for label, options in points
        for spec in agents
        for member in range(members[spec])
        for i in range(episodes)
    ]
    run_tasks(
        tasks,
        out,
        backend=backend,
        workers=workers,
        address=address,
        progress=progress,
        batch_size=batch_size,
        ray_listen_all=ray_listen_all,
    )
    # Written once the episodes are in: a killed run leaves the earlier run.json, which
    # names the model files its tables were played by.
    (out / "run.json").write_text(
        json.dumps(
            {
                "scenario": scenario.name,
                "description": description,
                "agents": agents,
                "episodes": episodes,
                "seed": seed,
                "overrides": overrides or {},
                "points": [label for label, _ in points],
                "skipped_agents": skipped,
                "compare_to": reference,
                # Which model files the learned agents' numbers come from.
                "models": {
                    spec: [
                        {"file": path.name, "sha256": file_hash(path)}
                        for path in learned_model_paths(spec)
                    ]
                    for spec in agents
                    if is_learned(spec)
                },
            },
            indent=2,
            default=str,
        )
    )

    # Only files of this run's keys: a table never mixes in another run's episodes.
    hashes: dict[tuple[str, int], str] = {}
    results = [
        (
            {"agent": t.agent, "member": t.member, "point": t.point, "episode": t.episode},
            load_result(t.file(out), key=episode_key(t, hashes)),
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
        f"# {scenario.name}\n\n{description}. {episodes} episodes per agent and "
        f"point, base seed {seed}.\n\n"
    )
    (out / "summary.md").write_text(header + report.markdown(summary, paired))
    paths = []
    if make_plots:
        for kind in scenario.plots:
            paths += report.plots(kind, steps, table, out / "plots", scenario.name)
    return EvaluationResult(out, steps, table, summary, paths, skipped, paired)
