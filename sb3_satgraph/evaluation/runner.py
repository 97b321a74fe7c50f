"""Run agents on a scenario's episodes, locally in parallel or on Ray, resumably.

Every episode is a pure function of (agent, training seed, env options, episode seed):
same seeds give the same maps, starts and target trajectories for every agent (MODEL.md
3), and the results do not depend on the backend or the number of workers. Finished
episodes are written one file each, so an interrupted run resumes where it stopped.

Each file stores the key of everything that determined it (:func:`episode_key`: the agent,
the content hash of a learned agent's model file, the point, the env options, the episode
and its seed). A rerun into the same folder reuses a file only if its key is the task's;
an episode run with other settings, an older or damaged file is run again and replaced, so
results of two settings never mix.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import threading
import zipfile
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sb3_satgraph.evaluation.recorder import EpisodeResult

_ARRAYS = (
    "search_entropy",
    "track_entropy",
    "n_discovered",
    "target_entropy",
    "reward",
    "candidates",
)


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to run: which agent, where, with which seed."""

    agent: str
    member: int
    point: str
    env_options: tuple  # sorted (key, value) pairs, hashable
    episode: int
    seed: int

    def file(self, root: Path) -> Path:
        slug = re.sub(r"[^A-Za-z0-9_.=-]+", "_", f"{self.agent}")
        point = re.sub(r"[^A-Za-z0-9_.=,-]+", "_", self.point)
        return root / "episodes" / slug / point / f"m{self.member}-e{self.episode:04d}.npz"


# Per-process caches: a worker builds each env and agent once.
_ENVS: dict[tuple, Any] = {}
_AGENTS: dict[tuple, Any] = {}


def _freeze(options: dict[str, Any]) -> tuple:
    return tuple(
        sorted((k, tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in options.items())
    )


def _setup(task: EpisodeTask) -> Any:
    import torch

    from sb3_satgraph.evaluation.agents import make_agent

    # One thread: float sums, hence learned agents' actions, do not depend on how many
    # threads a worker happens to get.
    torch.set_num_threads(1)
    key = (task.agent, task.member)
    if key not in _AGENTS:
        _AGENTS[key] = make_agent(task.agent, task.member)
    return _AGENTS[key]


def run_task(task: EpisodeTask) -> EpisodeResult:
    """Run one episode (in whatever process this is)."""
    from sb3_satgraph.evaluation.recorder import make_env, run_episode

    agent = _setup(task)
    options = _freeze({**dict(task.env_options), **agent.env_options})
    if options not in _ENVS:
        _ENVS[options] = make_env(dict(options))
    return run_episode(_ENVS[options], agent, task.seed)


def run_unit(unit: tuple[EpisodeTask, ...]) -> list[EpisodeResult]:
    """Run a unit of work: one episode, or a batch of one learned agent's episodes.

    A batch (same agent, member and env options) is played in lockstep with one policy
    call per step for all its episodes, which is several times faster than one call per
    episode; its results equal those of :func:`run_task`.
    """
    if len(unit) == 1:
        return [run_task(unit[0])]
    from sb3_satgraph.evaluation.recorder import make_env, run_episodes_batched

    agent = _setup(unit[0])
    options = {**dict(unit[0].env_options), **agent.env_options}
    envs = [make_env(options) for _ in unit]
    return run_episodes_batched(envs, agent.act_batch, [t.seed for t in unit])


def make_units(tasks: list[EpisodeTask], batch_size: int) -> list[tuple[EpisodeTask, ...]]:
    """Group the episodes of learned agents into batches; every other task runs alone."""
    from sb3_satgraph.evaluation.agents import is_learned

    units: list[tuple[EpisodeTask, ...]] = []
    groups: dict[tuple, list[EpisodeTask]] = {}
    for task in tasks:
        if is_learned(task.agent) and batch_size > 1:
            groups.setdefault((task.agent, task.member, task.env_options), []).append(task)
        else:
            units.append((task,))
    for group in groups.values():
        units += [tuple(group[i : i + batch_size]) for i in range(0, len(group), batch_size)]
    # Largest first: the long batches start early and the pool drains evenly.
    return sorted(units, key=len, reverse=True)


def file_hash(path: Path) -> str:
    """SHA-256 of a file's content."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def episode_key(task: EpisodeTask, model_hashes: dict[tuple[str, int], str] | None = None) -> str:
    """A digest of everything that determines ``task``'s episode.

    ``model_hashes`` caches the content hash of learned agents' model files by
    ``(agent, member)``.
    """
    from sb3_satgraph.evaluation.agents import is_learned, learned_model_paths

    model = ""
    if is_learned(task.agent):
        cache = {} if model_hashes is None else model_hashes
        if (task.agent, task.member) not in cache:
            path = learned_model_paths(task.agent)[task.member]
            cache[(task.agent, task.member)] = file_hash(path)
        model = cache[(task.agent, task.member)]
    fields = {**asdict(task), "model_sha256": model}
    text = json.dumps(fields, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def save_result(result: EpisodeResult, path: Path, key: str = "") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    scalars = {k: v for k, v in asdict(result).items() if k not in _ARRAYS}
    tmp = path.with_name(path.name + ".tmp.npz")
    arrays = {k: getattr(result, k) for k in _ARRAYS}
    np.savez(tmp, meta=json.dumps(scalars), key=np.array(key), **arrays)
    os.replace(tmp, path)  # atomic: a killed run never leaves half a file


def stored_key(path: Path) -> str | None:
    """The key saved in an episode file; ``None`` if it is missing, old or unreadable."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as data:
            return str(data["key"]) if "key" in data.files else None
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as error:
        print(f"note: {path} is damaged ({type(error).__name__}); running that episode again")
        return None


def load_result(path: Path) -> EpisodeResult:
    try:
        with np.load(path) as data:
            scalars = json.loads(str(data["meta"]))
            return EpisodeResult(**scalars, **{k: data[k] for k in _ARRAYS})
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as error:
        raise ValueError(f"episode file {path} is unreadable ({error}); delete it") from None


def episode_seed(base_seed: int, point: str, episode: int) -> int:
    """Seed of an episode: the same for every agent; distinct across points."""
    digest = hashlib.sha256(f"{base_seed}|{point}|{episode}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def _save_unit(
    unit: tuple[EpisodeTask, ...], results: list[EpisodeResult], root: Path, keys: dict
) -> None:
    for task, result in zip(unit, results, strict=True):
        save_result(result, task.file(root), keys[task])


def _run_local(units: list[tuple], root: Path, workers: int, progress: bool, keys: dict) -> None:
    total = sum(len(unit) for unit in units)
    bar = tqdm(total=total, desc="episodes", unit="ep", disable=not progress)
    if workers <= 1:
        for unit in units:
            _save_unit(unit, run_unit(unit), root, keys)
            bar.update(len(unit))
    else:
        # spawn: safe with torch's thread pools, whatever the parent has done.
        context = get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=context) as pool:
            with _children_ignore_ctrl_c():
                futures = {pool.submit(run_unit, unit): unit for unit in units}
            try:
                for future in as_completed(futures):
                    _save_unit(futures[future], future.result(), root, keys)
                    bar.update(len(futures[future]))
            except KeyboardInterrupt:
                # The workers ignore Ctrl-C: stop them now, not after their current
                # episodes (the finished ones are saved; a rerun resumes from them).
                for child in context.active_children():
                    child.terminate()
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    bar.close()


@contextmanager
def _children_ignore_ctrl_c() -> Iterator[None]:
    """Start worker processes with SIGINT ignored (they inherit it and Python then leaves
    it ignored), so that Ctrl-C interrupts only this process: no worker prints a
    ``KeyboardInterrupt`` traceback."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_ray(
    units: list[tuple], root: Path, address: str | None, progress: bool, keys: dict
) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'sb3-satgraph[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(run_unit)
    pending = {remote.remote(unit): unit for unit in units}
    total = sum(len(unit) for unit in units)
    bar = tqdm(total=total, desc="episodes (ray)", unit="ep", disable=not progress)
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            unit = pending.pop(ref)
            _save_unit(unit, ray.get(ref), root, keys)
            bar.update(len(unit))
    bar.close()


def run_tasks(
    tasks: list[EpisodeTask],
    root: Path,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    batch_size: int = 50,
) -> list[EpisodeTask]:
    """Run the tasks without a result file of their own key; return those that were run.

    Learned agents' episodes run in lockstep batches of up to ``batch_size`` (1: one
    by one), see :func:`run_unit`.
    """
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1 (None: all cores), got {workers}")
    model_hashes: dict[tuple[str, int], str] = {}
    keys = {t: episode_key(t, model_hashes) for t in tasks}
    todo = [t for t in tasks if stored_key(t.file(root)) != keys[t]]
    if not todo:
        return []
    units = make_units(todo, batch_size)
    if backend == "local":
        _run_local(units, root, workers or os.cpu_count() or 1, progress, keys)
    else:
        _run_ray(units, root, address, progress, keys)
    return todo
