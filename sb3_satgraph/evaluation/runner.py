"""Run agents on a scenario's episodes, locally in parallel or on Ray, resumably.

Every episode is a pure function of (agent, training seed, env options, episode seed):
same seeds give the same maps, starts and target trajectories for every agent (MODEL.md
3), and the results do not depend on the backend or the number of workers. Finished
episodes are written one file each, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from concurrent.futures import ProcessPoolExecutor, as_completed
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
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in options.items()))


def run_task(task: EpisodeTask) -> EpisodeResult:
    """Run one episode (in whatever process this is)."""
    import torch

    from sb3_satgraph.envs.satgraph_env import SATGraphEnv
    from sb3_satgraph.evaluation.agents import make_agent
    from sb3_satgraph.evaluation.recorder import run_episode

    # One thread: float sums, hence learned agents' actions, do not depend on how many
    # threads a worker happens to get.
    torch.set_num_threads(1)
    if task.env_options not in _ENVS:
        _ENVS[task.env_options] = SATGraphEnv(**dict(task.env_options))
    key = (task.agent, task.member)
    if key not in _AGENTS:
        _AGENTS[key] = make_agent(task.agent, task.member)
    return run_episode(_ENVS[task.env_options], _AGENTS[key], task.seed)


def save_result(result: EpisodeResult, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    scalars = {k: v for k, v in asdict(result).items() if k not in _ARRAYS}
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, meta=json.dumps(scalars), **{k: getattr(result, k) for k in _ARRAYS})
    os.replace(tmp, path)  # atomic: a killed run never leaves half a file


def load_result(path: Path) -> EpisodeResult:
    with np.load(path) as data:
        scalars = json.loads(str(data["meta"]))
        return EpisodeResult(**scalars, **{k: data[k] for k in _ARRAYS})


def episode_seed(base_seed: int, point: str, episode: int) -> int:
    """Seed of an episode: the same for every agent; distinct across points."""
    digest = hashlib.sha256(f"{base_seed}|{point}|{episode}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def _run_local(tasks: list[EpisodeTask], root: Path, workers: int, progress: bool) -> None:
    bar = tqdm(total=len(tasks), desc="episodes", unit="ep", disable=not progress)
    if workers <= 1:
        for task in tasks:
            save_result(run_task(task), task.file(root))
            bar.update()
    else:
        # spawn: safe with torch's thread pools, whatever the parent has done.
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(run_task, t): t for t in tasks}
            for future in as_completed(futures):
                save_result(future.result(), futures[future].file(root))
                bar.update()
    bar.close()


def _run_ray(tasks: list[EpisodeTask], root: Path, address: str | None, progress: bool) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'sb3-satgraph[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(run_task)
    pending = {remote.remote(t): t for t in tasks}
    bar = tqdm(total=len(tasks), desc="episodes (ray)", unit="ep", disable=not progress)
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            save_result(ray.get(ref), pending.pop(ref).file(root))
            bar.update()
    bar.close()


def run_tasks(
    tasks: list[EpisodeTask],
    root: Path,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
) -> list[EpisodeTask]:
    """Run the tasks whose result file does not exist yet; return those that were run."""
    todo = [t for t in tasks if not t.file(root).is_file()]
    if not todo:
        return []
    if backend == "local":
        _run_local(todo, root, workers or os.cpu_count() or 1, progress)
    elif backend == "ray":
        _run_ray(todo, root, address, progress)
    else:
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    return todo
